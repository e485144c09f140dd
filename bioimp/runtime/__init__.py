"""What a service may import: the bus, settings, real-time and timing helpers, the e-stop keys,
reject counting and the service entry (logging, signals). Nothing here imports ops,
experiments or services."""
