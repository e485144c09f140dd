"""A passive third party on the bus: when each state was stamped and its command arrived.

Runs in the benchmark's own process (not the sim's nor the controller's). Its callbacks only
read two integers from the JSON with a regex and append to compact arrays, so observing 2 kHz
of samples costs it a few microseconds each. Status samples (1 Hz) are decoded in full.
"""

from __future__ import annotations

import re
import time
from array import array

import numpy as np
import zenoh

from bioimp.runtime.bus import StatusLog
from bioimp.runtime.rejects import RejectCounter
from schemas import keys
from schemas.status import ControllerStatus, RobotStatus

# pydantic writes fields in declaration order: Message's seq and stamp_ns come first.
_SEQ_STAMP = re.compile(rb'^\{"seq":(\d+),"stamp_ns":(\d+)')
_STATE_SEQ = re.compile(rb'"state_seq":(\d+)')


class Observer:
    def __init__(self, session: zenoh.Session, robot: str, *, streams: bool = True) -> None:
        self.recording = False
        self.state_seq = array("q")
        self.state_stamp = array("q")
        self.state_bytes = array("q")
        self.command_for = array("q")
        self.command_arrival = array("q")
        self.command_bytes = array("q")
        self.commands_seen = 0
        self._rejects = RejectCounter("bench observer")
        self._subs: list[zenoh.Subscriber] = []
        if streams:
            self._subs.append(session.declare_subscriber(keys.joint_state(robot), self._on_state))
            self._subs.append(
                session.declare_subscriber(keys.joint_command(robot), self._on_command)
            )
        self.controller_status = StatusLog(
            session, keys.status(robot, "controller"), ControllerStatus, self._rejects
        )
        self.robot_status = StatusLog(
            session, keys.status(robot, "robot"), RobotStatus, self._rejects
        )

    def _on_state(self, sample: zenoh.Sample) -> None:
        if not self.recording:
            return
        payload = sample.payload.to_bytes()
        match = _SEQ_STAMP.match(payload)
        if match is not None:
            self.state_seq.append(int(match[1]))
            self.state_stamp.append(int(match[2]))
            self.state_bytes.append(len(payload))

    def _on_command(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        self.commands_seen += 1
        if not self.recording:
            return
        payload = sample.payload.to_bytes()
        match = _STATE_SEQ.search(payload)
        if match is not None:
            self.command_for.append(int(match[1]))
            self.command_arrival.append(now)
            self.command_bytes.append(len(payload))

    def statuses(self) -> tuple[list[ControllerStatus], list[RobotStatus]]:
        return self.controller_status.all(), self.robot_status.all()

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.controller_status.undeclare()
        self.robot_status.undeclare()

    def pairs(self) -> dict[str, np.ndarray]:
        """Per observed state (in seq order): stamp, its command's arrival (-1 if none).

        Call after ``recording`` is off: callbacks still in flight may append meanwhile, so
        every array is copied and cut to a common length first.
        """
        n = min(len(self.state_seq), len(self.state_stamp))
        seqs = np.array(self.state_seq[:n], dtype=np.int64)
        stamps = np.array(self.state_stamp[:n], dtype=np.int64)
        order = np.argsort(seqs, kind="stable")
        seqs, stamps = seqs[order], stamps[order]
        arrival = np.full(seqs.size, -1, dtype=np.int64)
        m = min(len(self.command_for), len(self.command_arrival))
        cmd_for = np.array(self.command_for[:m], dtype=np.int64)
        cmd_at = np.array(self.command_arrival[:m], dtype=np.int64)
        if seqs.size and cmd_for.size:
            index = np.searchsorted(seqs, cmd_for)
            hit = (index < seqs.size) & (seqs[np.minimum(index, seqs.size - 1)] == cmd_for)
            # The first command answering a state counts; later duplicates do not.
            first_at = np.full(seqs.size, np.iinfo(np.int64).max, dtype=np.int64)
            np.minimum.at(first_at, index[hit], cmd_at[hit])
            arrival = np.where(first_at == np.iinfo(np.int64).max, -1, first_at)
        return {"seq": seqs, "stamp": stamps, "arrival": arrival}
