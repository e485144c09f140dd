"""bioimp's contract: message models, key expressions, presets. Every service imports this."""

from schemas import keys
from schemas.codec import Rejected, decode, encode, encoding_of
from schemas.description import RobotDescription
from schemas.messages import (
    Ack,
    AdaptationState,
    ErrorReply,
    EStop,
    EStopReport,
    Gains,
    JointCommand,
    JointGains,
    JointState,
    LimitsReport,
    Perturbation,
    SafetyLimits,
    ScenarioState,
)
from schemas.presets import PRESETS, preset
from schemas.status import ControllerStatus, RecorderStatus, RobotStatus, Summary, SupervisorStatus

__all__ = [
    "ALL_MODELS",
    "PRESETS",
    "Ack",
    "AdaptationState",
    "ControllerStatus",
    "EStop",
    "EStopReport",
    "ErrorReply",
    "Gains",
    "JointCommand",
    "JointGains",
    "JointState",
    "LimitsReport",
    "Perturbation",
    "RecorderStatus",
    "Rejected",
    "RobotDescription",
    "RobotStatus",
    "SafetyLimits",
    "ScenarioState",
    "Summary",
    "SupervisorStatus",
    "decode",
    "encode",
    "encoding_of",
    "keys",
    "model_for_key",
    "preset",
]

ALL_MODELS = {
    m.__name__: m
    for m in (
        JointState,
        JointCommand,
        AdaptationState,
        Gains,
        JointGains,
        SafetyLimits,
        EStop,
        ScenarioState,
        Perturbation,
        Ack,
        LimitsReport,
        EStopReport,
        ErrorReply,
        ControllerStatus,
        RobotStatus,
        SupervisorStatus,
        RecorderStatus,
        RobotDescription,
    )
}

_STREAMS = {
    "joint_state": JointState,
    "joint_command": JointCommand,
    "adaptation": AdaptationState,
    "estop": EStop,
    "scenario": ScenarioState,
    "scenario/perturb": Perturbation,
    "status/controller": ControllerStatus,
    "status/robot": RobotStatus,
    "status/supervisor": SupervisorStatus,
    "status/recorder": RecorderStatus,
}


def model_for_key(key: str) -> type | None:
    """The model published on a concrete key ``bioimp/{robot}/...``, or None."""
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != keys.PREFIX:
        return None
    return _STREAMS.get(parts[2])
