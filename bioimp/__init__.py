"""bioimp: online bio-inspired impedance adaptation, deployed as Zenoh services."""

__version__ = "0.1.0"
