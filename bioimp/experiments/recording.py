"""An experiment's MCAP file as time-aligned arrays: one row per control tick.

The time axis is the simulator's ``sim_time`` of each JointState; the AdaptationState of the
tick that answered it (``state_seq``) supplies q0, K, u and tau for that row, so every column
of a row describes the same instant even when messages arrived out of order.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import NonSeekingReader, make_reader

BAXTER_JOINTS = ("S0", "S1", "E0", "E1", "W0", "W1", "W2")
"""How the figures and claims name Baxter's joints (left_s0 or right_s0 is S0)."""

_SUFFIXES = (
    "joint_state",
    "joint_command",
    "adaptation",
    "scenario",
)


@dataclass(frozen=True)
class Recording:
    t: np.ndarray
    """(N,) simulated time of each tick, s."""
    received: np.ndarray
    """(N,) when the recorder received each JointState (MCAP log time), s since the first."""
    position: np.ndarray
    """(N, n) joint angle q, rad (n = len(joints), 7 for Baxter)."""
    effort: np.ndarray
    """(N, n) measured joint torque, Nm."""
    q_desired: np.ndarray
    """(N, n) posture q0 the law held, rad."""
    stiffness: np.ndarray
    """(N, n) learned stiffness K, Nm/rad."""
    torque: np.ndarray
    """(N, n) commanded torque tau after saturation, Nm."""
    feedforward: np.ndarray
    """(N, n) learned feedforward u, Nm."""
    sliding_error: np.ndarray
    """(N, n) the law's sliding error eps = pi (e + delta e_dot), rad."""
    scenario_t: np.ndarray
    """(M,) simulated time of each ScenarioState, s."""
    phase: list[str]
    force: np.ndarray
    """(M, 3) partner force, N, world frame."""
    saw_position: np.ndarray
    """(M,) saw displacement along the cut line, m (NaN when the scenario has no saw)."""
    cycle: np.ndarray
    """(M,) completed sawing cycles (-1 when not given)."""
    counts: dict[str, int] = field(default_factory=dict)
    """Messages per stream: joint_state, joint_command, adaptation, scenario, unmatched."""
    seq_gaps: dict[str, int] = field(default_factory=dict)
    """Messages missing from each stream's seq sequence, as seen in the file."""
    joints: tuple[str, ...] = BAXTER_JOINTS
    """The joints' labels, one per column (``joint_labels`` of the states' names)."""

    @property
    def error(self) -> np.ndarray:
        """(N, n) posture error q0 - q, rad."""
        return self.q_desired - self.position

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def real_time_factor(self) -> float:
        """Simulated over wall time between the first and the last state received."""
        wall = float(self.received[-1]) if len(self.received) > 1 else 0.0
        return self.duration / wall if wall > 0 else 0.0


def joint_labels(names: list[str]) -> tuple[str, ...]:
    """Baxter's S0..W2 for either arm's joint names, any other arm's names as they are."""
    suffixes = tuple(name.split("_", 1)[-1].upper() for name in names)
    baxter = suffixes == BAXTER_JOINTS and all(n.split("_")[0] in ("left", "right") for n in names)
    return BAXTER_JOINTS if baxter else tuple(names)


def _stream(topic: str) -> str | None:
    for suffix in _SUFFIXES:
        if topic.endswith("/" + suffix) and topic.count("/") == 2:
            return suffix
    return None


def _iter(path: Path):  # type: ignore[no-untyped-def]
    """Messages in file order; a file the recorder could not close is scanned linearly."""
    with path.open("rb") as stream:
        try:
            reader = make_reader(stream)
            if reader.get_summary() is not None:
                yield from reader.iter_messages(log_time_order=False)
                return
        except Exception:  # noqa: S110 - no footer: fall through to a linear scan
            pass
        stream.seek(0)
        try:
            yield from NonSeekingReader(stream).iter_messages(log_time_order=False)
        except Exception:  # noqa: S110 - a killed writer leaves a torn last record
            return


def _gaps(seqs: list[int]) -> int:
    if len(seqs) < 2:
        return 0
    ordered = np.sort(np.asarray(seqs))
    steps = np.diff(ordered)
    return int(np.sum(steps[steps > 1] - 1))


def load(path: Path, robot: str = "baxter-left") -> Recording:
    states: dict[int, tuple[float | None, int, list[float], list[float], int]] = {}
    names: list[str] = []
    adaptation: dict[int, dict[str, list[float]]] = {}
    scenario: list[dict] = []  # type: ignore[type-arg]
    command_seqs: list[int] = []
    adaptation_seqs: list[int] = []
    prefix = f"bioimp/{robot}/"
    for _schema, channel, message in _iter(path):
        if not channel.topic.startswith(prefix):
            continue
        kind = _stream(channel.topic)
        if kind is None:
            continue
        msg = json.loads(message.data)
        if kind == "joint_state":
            names = names or msg.get("name", [])
            states[msg["seq"]] = (
                msg.get("sim_time"),
                msg["stamp_ns"],
                msg["position"],
                msg["effort"],
                message.log_time,
            )
        elif kind == "adaptation":
            adaptation_seqs.append(msg["seq"])
            adaptation[msg["state_seq"]] = msg
        elif kind == "joint_command":
            command_seqs.append(msg["seq"])
        else:
            scenario.append(msg)
    if not states or not adaptation:
        raise ValueError(
            f"{path}: no joint_state/adaptation pairs for robot {robot!r} "
            f"({len(states)} states, {len(adaptation)} adaptation messages)"
        )
    seqs = sorted(s for s in states if s in adaptation)
    first_stamp = states[seqs[0]][1]
    t = np.array(
        [
            states[s][0] if states[s][0] is not None else (states[s][1] - first_stamp) / 1e9
            for s in seqs
        ]
    )

    def column(name: str) -> np.ndarray:
        return np.array([adaptation[s][name] for s in seqs], dtype=float)

    received = np.array([states[s][4] for s in seqs], dtype=np.int64)
    scenario.sort(key=lambda m: m["sim_time"])
    return Recording(
        t=t,
        received=(received - received[0]) / 1e9,
        position=np.array([states[s][2] for s in seqs], dtype=float),
        effort=np.array([states[s][3] for s in seqs], dtype=float),
        q_desired=column("q_desired"),
        stiffness=column("stiffness"),
        torque=column("torque"),
        feedforward=column("feedforward"),
        sliding_error=column("sliding_error"),
        scenario_t=np.array([m["sim_time"] for m in scenario], dtype=float),
        phase=[m["phase"] for m in scenario],
        force=np.array(
            [[m["force"]["x"], m["force"]["y"], m["force"]["z"]] for m in scenario], dtype=float
        ).reshape(-1, 3),
        saw_position=np.array(
            [np.nan if m.get("saw_position") is None else m["saw_position"] for m in scenario],
            dtype=float,
        ),
        cycle=np.array([-1 if m.get("cycle") is None else m["cycle"] for m in scenario], dtype=int),
        counts={
            "joint_state": len(states),
            "joint_command": len(command_seqs),
            "adaptation": len(adaptation_seqs),
            "scenario": len(scenario),
            "ticks": len(seqs),
        },
        seq_gaps={
            "joint_state": _gaps(list(states)),
            "joint_command": _gaps(command_seqs),
            "adaptation": _gaps(adaptation_seqs),
            "scenario": _gaps([m["seq"] for m in scenario]),
        },
        joints=joint_labels(names) if names else BAXTER_JOINTS,
    )
