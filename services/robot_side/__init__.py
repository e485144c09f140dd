"""The robot-side shell both robot sides share (the simulator and the Baxter gateway).

``RobotShell`` is what must behave the same on both sides of the sim/hardware swap: the
limits and e-stop queryables, published e-stops and the startup latch, command decoding and
refusal counting, the command watchdog rule, the 1 Hz RobotStatus and the liveliness token,
all declared on one ``bioimp.runtime.bus.Node``. A ``Backend`` is what only one side knows.
"""

from services.robot_side.shell import Backend, CommandWatchdog, RobotShell, command_label

__all__ = ["Backend", "CommandWatchdog", "RobotShell", "command_label"]
