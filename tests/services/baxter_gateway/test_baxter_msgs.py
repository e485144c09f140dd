"""Baxter's messages as written in the project: published md5sums and ROS 1 wire format."""

from __future__ import annotations

import hashlib
import io
import json
import struct
import subprocess

import pytest

from services.baxter_gateway.baxter_msgs import (
    AssemblyState,
    DeserializationError,
    JointCommand,
)
from tests.support import REPO

PUBLISHED_MD5 = {
    "baxter_core_msgs/JointCommand": "19bfec8434dd568ab3c633d187c36f2e",
    "baxter_core_msgs/AssemblyState": "356d9dd237ce73b2667da9235f541933",
}
ROS_BUILTINS = {
    "bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32",
    "int64", "uint64", "float32", "float64", "string", "time", "duration",
}  # fmt: skip


def genmsg_md5(msg_text: str) -> str:
    """genmsg's compute_md5 for a message of builtin fields: constants first, then fields.

    Comments and extra whitespace go; each constant is ``TYPE NAME=VALUE`` and each field
    ``TYPE NAME``, in file order, joined by newlines without a trailing one.
    """
    constants, fields = [], []
    for raw in msg_text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        type_, rest = line.split(None, 1)
        assert type_.removesuffix("[]") in ROS_BUILTINS, f"{type_}: not a builtin"
        if "=" in rest:
            name, value = (part.strip() for part in rest.split("=", 1))
            constants.append(f"{type_} {name}={value}")
        else:
            fields.append(f"{type_} {rest.strip()}")
    return hashlib.md5("\n".join(constants + fields).encode()).hexdigest()


@pytest.mark.parametrize("cls", [JointCommand, AssemblyState], ids=lambda c: c._type)
def test_md5sum_recomputed_from_the_msg_text_is_the_published_one(cls: type) -> None:
    assert genmsg_md5(cls._full_text) == PUBLISHED_MD5[cls._type]
    assert cls._md5sum == PUBLISHED_MD5[cls._type]


def test_joint_command_wire_layout_for_seven_torques() -> None:
    names = [f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]
    command = [0.5, -1.0, 2.0, -3.5, 0.25, 0.0, -0.125]
    buff = io.BytesIO()
    JointCommand(mode=JointCommand.TORQUE_MODE, command=command, names=names).serialize(buff)
    data = buff.getvalue()

    assert len(data) == 145
    assert struct.unpack_from("<iI", data) == (3, 7)
    assert list(struct.unpack_from("<7d", data, 8)) == command
    assert struct.unpack_from("<II", data, 64) == (7, 7)
    assert data[72:79] == b"left_s0"
    decoded = JointCommand().deserialize(data)
    assert (decoded.mode, decoded.command, decoded.names) == (3, command, names)


def test_assembly_state_round_trip_and_short_buffer() -> None:
    state = AssemblyState(
        ready=False,
        enabled=False,
        stopped=True,
        error=False,
        estop_button=AssemblyState.ESTOP_BUTTON_PRESSED,
        estop_source=AssemblyState.ESTOP_SOURCE_USER,
    )
    buff = io.BytesIO()
    state.serialize(buff)
    assert buff.getvalue() == bytes([0, 0, 1, 0, 1, 1])
    assert AssemblyState().deserialize(buff.getvalue()) == state
    with pytest.raises(DeserializationError):
        JointCommand().deserialize(buff.getvalue())


CROSS_CHECK = """
import io, json, sys
import genmsg, genmsg.gentools, genmsg.msg_loader, genpy.dynamic
from services.baxter_gateway.baxter_msgs import AssemblyState, JointCommand
ctx = genmsg.MsgContext.create_default()
out = {}
for ours, sample in (
    (JointCommand, JointCommand(mode=3, command=[1.5, -2.0], names=["left_s0", "left_w2"])),
    (AssemblyState, AssemblyState(ready=True, enabled=True, estop_button=3, estop_source=4)),
):
    spec = genmsg.msg_loader.load_msg_from_string(ctx, ours._full_text, ours._type)
    theirs = genpy.dynamic.generate_dynamic(ours._type, ours._full_text)[ours._type]
    mine, generated = io.BytesIO(), io.BytesIO()
    sample.serialize(mine)
    theirs(**{f: getattr(sample, f) for f in ours.__slots__}).serialize(generated)
    out[ours._type] = {
        "genmsg_md5": genmsg.gentools.compute_md5(ctx, spec),
        "genpy_md5": theirs._md5sum,
        "same_bytes": mine.getvalue() == generated.getvalue(),
        "is_genpy_message": issubclass(ours, genpy.Message),
    }
print(json.dumps(out))
"""


def test_genmsg_and_genpy_agree_under_the_ros_interpreter(ros_python: str) -> None:
    """ROS's own genmsg/genpy, fed our .msg text, give the same md5 and the same bytes."""
    done = subprocess.run(
        [ros_python, "-c", CROSS_CHECK], capture_output=True, text=True, cwd=REPO, timeout=60
    )
    assert done.returncode == 0, done.stderr
    for type_, result in json.loads(done.stdout).items():
        assert result == {
            "genmsg_md5": PUBLISHED_MD5[type_],
            "genpy_md5": PUBLISHED_MD5[type_],
            "same_bytes": True,
            "is_genpy_message": True,
        }
