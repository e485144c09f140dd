"""Baxter's own ROS 1 messages (baxter_core_msgs, SDK 1.2.0), written in the project from the spec.

These are genpy-style classes: ``_type``, ``_md5sum``, ``_full_text``, ``__slots__``,
``serialize(buff)`` and ``deserialize(data)`` in ROS 1 wire format (little-endian; arrays and
strings prefixed by a uint32 length). Under Debian's Python they derive from
``genpy.Message``, which rospy requires of a ``data_class``; without genpy (the project's
.venv) they derive from a stand-in with the same surface, so the md5sums and the wire format
are testable without ROS. Nothing here imports rospy.

``_md5sum`` is the published value; tests recompute it with genmsg's algorithm from the
``.msg`` text below, so a typo in a field name or constant cannot go unnoticed.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any, BinaryIO

try:
    from genpy import DeserializationError as _DeserializationError
    from genpy import Message as _MessageBase
except ImportError:  # the project .venv: no ROS, same surface for tests and tools

    class _DeserializationError(Exception):  # type: ignore[no-redef]
        """Raised when a buffer does not hold a whole message."""

    class _MessageBase:  # type: ignore[no-redef]
        __slots__ = ("_connection_header",)
        _slot_types: list[str] = []

        def __init__(self, **fields: Any) -> None:
            for name, value in fields.items():
                if name not in self.__slots__:
                    raise AttributeError(f"{type(self).__name__} has no field {name!r}")
                setattr(self, name, value)

        def __eq__(self, other: object) -> bool:
            return type(other) is type(self) and all(
                getattr(self, f) == getattr(other, f) for f in self.__slots__
            )

        def __repr__(self) -> str:
            fields = ", ".join(f"{f}={getattr(self, f)!r}" for f in self.__slots__)
            return f"{type(self).__name__}({fields})"


DeserializationError = _DeserializationError

_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_ASSEMBLY = struct.Struct("<4?2B")


def _write_float64s(buff: BinaryIO, values: Sequence[float]) -> None:
    buff.write(_U32.pack(len(values)))
    buff.write(struct.pack(f"<{len(values)}d", *values))


def _write_strings(buff: BinaryIO, values: Sequence[str]) -> None:
    buff.write(_U32.pack(len(values)))
    for value in values:
        encoded = value.encode("utf-8")
        buff.write(_U32.pack(len(encoded)))
        buff.write(encoded)


class _Reader:
    """Reads ROS 1 fields from a buffer; running short raises DeserializationError."""

    def __init__(self, data: bytes | memoryview) -> None:
        self.data = memoryview(data)
        self.at = 0

    def take(self, n: int) -> memoryview:
        if self.at + n > len(self.data):
            raise DeserializationError(
                f"buffer too short: need {self.at + n} bytes, have {len(self.data)}"
            )
        chunk = self.data[self.at : self.at + n]
        self.at += n
        return chunk

    def unpack(self, fmt: struct.Struct) -> tuple[Any, ...]:
        return fmt.unpack(self.take(fmt.size))

    def float64s(self) -> list[float]:
        (n,) = self.unpack(_U32)
        return list(struct.unpack(f"<{n}d", self.take(8 * n)))

    def strings(self) -> list[str]:
        (n,) = self.unpack(_U32)
        out = []
        for _ in range(n):
            (length,) = self.unpack(_U32)
            out.append(bytes(self.take(length)).decode("utf-8", errors="replace"))
        return out


JOINT_COMMAND_MSG = """\
# Command one arm's joints; names[i] and command[i] go together.
int32 mode
float64[] command
string[]  names

int32 POSITION_MODE=1
int32 VELOCITY_MODE=2
int32 TORQUE_MODE=3
int32 RAW_POSITION_MODE=4
"""


class JointCommand(_MessageBase):
    """baxter_core_msgs/JointCommand: ``mode`` and parallel ``command``/``names`` arrays.

    Units follow the mode: rad (POSITION, RAW_POSITION), rad/s (VELOCITY), Nm (TORQUE).
    """

    _type = "baxter_core_msgs/JointCommand"
    _md5sum = "19bfec8434dd568ab3c633d187c36f2e"
    _has_header = False
    _full_text = JOINT_COMMAND_MSG
    POSITION_MODE = 1
    VELOCITY_MODE = 2
    TORQUE_MODE = 3
    RAW_POSITION_MODE = 4
    __slots__ = ["mode", "command", "names"]
    _slot_types = ["int32", "float64[]", "string[]"]

    def __init__(
        self,
        mode: int = 0,
        command: Sequence[float] | None = None,
        names: Sequence[str] | None = None,
    ) -> None:
        super().__init__(
            mode=mode,
            command=list(command) if command is not None else [],
            names=list(names) if names is not None else [],
        )

    def _get_types(self) -> list[str]:
        return self._slot_types

    def serialize(self, buff: BinaryIO) -> None:
        buff.write(_I32.pack(self.mode))
        _write_float64s(buff, self.command)
        _write_strings(buff, self.names)

    def deserialize(self, data: bytes) -> JointCommand:
        reader = _Reader(data)
        (self.mode,) = reader.unpack(_I32)
        self.command = reader.float64s()
        self.names = reader.strings()
        return self


ASSEMBLY_STATE_MSG = """\
# State of the whole robot assembly (published on /robot/state).
bool ready    # enabled and ready to move (not homing, say)
bool enabled  # motors enabled
bool stopped  # an e-stop is asserted
bool error    # some component reports an error (may be non-fatal: enabled can stay true)

uint8 estop_button  # the red button, one of:
uint8 ESTOP_BUTTON_UNPRESSED=0  # not pressed, robot not stopped by it
uint8 ESTOP_BUTTON_PRESSED=1
uint8 ESTOP_BUTTON_UNKNOWN=2    # the stop came from somewhere else
uint8 ESTOP_BUTTON_RELEASED=3   # released, but the robot is still stopped until a reset

uint8 estop_source  # when stopped, who stopped it, one of:
uint8 ESTOP_SOURCE_NONE=0
uint8 ESTOP_SOURCE_USER=1     # the red button
uint8 ESTOP_SOURCE_UNKNOWN=2
uint8 ESTOP_SOURCE_FAULT=3    # a motor controller saw a joint fault
uint8 ESTOP_SOURCE_BRAIN=4    # the brain's heartbeat lapsed
"""


class AssemblyState(_MessageBase):
    """baxter_core_msgs/AssemblyState: enabled/stopped/error flags and the e-stop's cause."""

    _type = "baxter_core_msgs/AssemblyState"
    _md5sum = "356d9dd237ce73b2667da9235f541933"
    _has_header = False
    _full_text = ASSEMBLY_STATE_MSG
    ESTOP_BUTTON_UNPRESSED = 0
    ESTOP_BUTTON_PRESSED = 1
    ESTOP_BUTTON_UNKNOWN = 2
    ESTOP_BUTTON_RELEASED = 3
    ESTOP_SOURCE_NONE = 0
    ESTOP_SOURCE_USER = 1
    ESTOP_SOURCE_UNKNOWN = 2
    ESTOP_SOURCE_FAULT = 3
    ESTOP_SOURCE_BRAIN = 4
    __slots__ = ["ready", "enabled", "stopped", "error", "estop_button", "estop_source"]
    _slot_types = ["bool", "bool", "bool", "bool", "uint8", "uint8"]

    def __init__(
        self,
        ready: bool = False,
        enabled: bool = False,
        stopped: bool = False,
        error: bool = False,
        estop_button: int = 0,
        estop_source: int = 0,
    ) -> None:
        super().__init__(
            ready=ready,
            enabled=enabled,
            stopped=stopped,
            error=error,
            estop_button=estop_button,
            estop_source=estop_source,
        )

    def _get_types(self) -> list[str]:
        return self._slot_types

    def serialize(self, buff: BinaryIO) -> None:
        buff.write(
            _ASSEMBLY.pack(
                bool(self.ready),
                bool(self.enabled),
                bool(self.stopped),
                bool(self.error),
                self.estop_button,
                self.estop_source,
            )
        )

    def deserialize(self, data: bytes) -> AssemblyState:
        (
            self.ready,
            self.enabled,
            self.stopped,
            self.error,
            self.estop_button,
            self.estop_source,
        ) = _Reader(data).unpack(_ASSEMBLY)
        return self


ESTOP_BUTTON_NAMES = {0: "unpressed", 1: "pressed", 2: "unknown", 3: "released"}
ESTOP_SOURCE_NAMES = {
    0: "none",
    1: "user (red button)",
    2: "unknown",
    3: "joint fault",
    4: "brain heartbeat lapse",
}
