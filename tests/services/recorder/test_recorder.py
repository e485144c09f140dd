"""The recorder as a subprocess over a real router: what was published is what the file holds."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import zenoh
from mcap.reader import make_reader

from bioimp.runtime.bus import Publisher, QoS, alive, subscribe
from bioimp.runtime.rejects import RejectCounter
from schemas import AdaptationState, JointCommand, JointState, keys
from schemas.robot import NEUTRAL_POSE, joint_names
from schemas.status import RecorderStatus
from tests.support import REPO, Proc, wait_until

ROBOT = "baxter-left"
# BLOCK: the test publishes in a burst faster than 1 kHz; nothing may be dropped on the way,
# so any loss the file shows is the recorder's.
LOSSLESS = QoS(zenoh.Priority.REAL_TIME, zenoh.CongestionControl.BLOCK, express=True)
N = 4000
Q = list(NEUTRAL_POSE)
ZERO = [0.0] * 7


def start_recorder(
    procs: Callable[..., Proc], router: str, out: Path, session: zenoh.Session
) -> Proc:
    proc = procs("record", "--out", str(out), "--connect", router, name="recorder")
    proc.wait_output("recorder ready")
    wait_until(
        lambda: alive(session, keys.health(ROBOT, "recorder")), 10, "the recorder's health token"
    )
    return proc


def watch_status(session: zenoh.Session) -> tuple[list[RecorderStatus], zenoh.Subscriber]:
    seen: list[RecorderStatus] = []
    sub = subscribe(
        session,
        keys.status(ROBOT, "recorder"),
        RecorderStatus,
        lambda msg, _s: seen.append(msg),
        RejectCounter("test"),
    )
    return seen, sub


def read_back(path: Path) -> tuple[dict[str, list[bytes]], dict[str, str], dict[str, str]]:
    payloads: dict[str, list[bytes]] = defaultdict(list)
    schema_of: dict[str, str] = {}
    metadata: dict[str, str] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            payloads[channel.topic].append(message.data)
            schema_of[channel.topic] = schema.name if schema is not None else ""
        for record in reader.iter_metadata():
            metadata.update(record.metadata)
    return payloads, schema_of, metadata


def info(path: Path) -> str:
    result = subprocess.run(
        [sys.executable, "-m", "bioimp.cli", "record", "--info", str(path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_every_message_of_a_lockstep_burst_is_in_the_file(
    procs: Callable[..., Proc], router: str, session: zenoh.Session, tmp_path: Path
) -> None:
    out = tmp_path / "run.mcap"
    recorder = start_recorder(procs, router, out, session)
    statuses, status_sub = watch_status(session)
    state = Publisher(session, keys.joint_state(ROBOT), JointState, LOSSLESS)
    command = Publisher(session, keys.joint_command(ROBOT), JointCommand, LOSSLESS)
    adaptation = Publisher(session, keys.adaptation(ROBOT), AdaptationState, LOSSLESS)
    names = list(joint_names())
    sent: dict[str, list[bytes]] = defaultdict(list)

    def send(pub: Publisher, msg: object) -> None:
        payload = msg.model_dump_json().encode()  # type: ignore[attr-defined]
        sent[pub.key].append(payload)
        pub.put_raw(payload)

    for n in range(N):  # state n, then its command and adaptation: the lockstep pattern
        stamp = 1_700_000_000_000_000_000 + n * 1_000_000
        send(
            state,
            JointState(
                seq=state.next_seq(),
                stamp_ns=stamp,
                name=names,
                position=Q,
                velocity=ZERO,
                effort=ZERO,
                sim_time=n / 1000,
            ),
        )
        send(
            command, JointCommand(seq=command.next_seq(), stamp_ns=stamp, state_seq=n, effort=ZERO)
        )
        send(
            adaptation,
            AdaptationState(
                seq=adaptation.next_seq(),
                stamp_ns=stamp,
                state_seq=n,
                error=ZERO,
                error_rate=ZERO,
                sliding_error=ZERO,
                gamma=ZERO,
                feedforward=ZERO,
                stiffness=[5.0 + n % 7] * 7,
                damping=ZERO,
                torque=ZERO,
                q_desired=Q,
            ),
        )

    def caught_up() -> bool:
        last = statuses[-1].last_seq if statuses else {}
        return all(last.get(key) == N - 1 for key in sent)

    wait_until(caught_up, 60, "the recorder status to show every last seq")
    assert statuses[-1].dropped == 0 and statuses[-1].queue_overflows == 0
    status_sub.undeclare()
    recorder.signal(signal.SIGINT)
    wait_until(lambda: not recorder.alive(), 30, "the recorder to exit")
    assert recorder.reap() == 0, recorder.output

    payloads, schema_of, metadata = read_back(out)
    for key, expected in sent.items():
        assert payloads[key] == expected, f"{key}: payloads differ from what was published"
    assert schema_of[keys.joint_state(ROBOT)] == "JointState"
    assert schema_of[keys.adaptation(ROBOT)] == "AdaptationState"
    assert metadata["seq_gaps"] == "0" and metadata["queue_overflows"] == "0"

    rows = {
        line.split()[0]: line.split()
        for line in info(out).splitlines()
        if line.startswith("  bioimp/")
    }
    for key in sent:
        assert rows[key][2] == str(N), rows[key]
    assert "seq gaps 0" in info(out)


def test_gaps_restarts_and_unknown_keys_are_accounted(
    procs: Callable[..., Proc], router: str, session: zenoh.Session, tmp_path: Path
) -> None:
    out = tmp_path / "gaps.mcap"
    recorder = start_recorder(procs, router, out, session)
    statuses, status_sub = watch_status(session)
    command = session.declare_publisher(
        keys.joint_command(ROBOT), congestion_control=LOSSLESS.congestion
    )
    custom = session.declare_publisher(
        f"bioimp/{ROBOT}/custom/note", congestion_control=LOSSLESS.congestion
    )
    custom.put(b"plain text, not JSON")
    custom.put(json.dumps({"hello": "world"}))
    seqs = [0, 1, 2, 5, 6, 0, 1]  # 3 and 4 lost; then the publisher restarts
    for seq in seqs:
        command.put(
            JointCommand(seq=seq, stamp_ns=seq, state_seq=seq, effort=ZERO).model_dump_json()
        )

    def restarted_and_caught_up() -> RecorderStatus | None:
        last = statuses[-1] if statuses else None
        if last and last.publisher_restarts and last.last_seq.get(keys.joint_command(ROBOT)) == 1:
            return last
        return None

    last = wait_until(restarted_and_caught_up, 30, "the recorder to write every sample")
    assert last.seq_gaps == 2 and last.publisher_restarts == 1 and last.dropped == 2
    status_sub.undeclare()
    assert recorder.stop() == 0, recorder.output

    payloads, schema_of, metadata = read_back(out)
    assert len(payloads[keys.joint_command(ROBOT)]) == len(seqs)
    assert payloads[f"bioimp/{ROBOT}/custom/note"] == [
        b"plain text, not JSON",
        b'{"hello": "world"}',
    ]
    assert schema_of[f"bioimp/{ROBOT}/custom/note"] == ""
    assert json.loads(metadata["seq_gaps_by_key"]) == {keys.joint_command(ROBOT): 2}
    text = info(out)
    assert f"{keys.joint_command(ROBOT)}: 2 missing" in text
    assert "publisher restarts 1" in text


def test_a_killed_recorder_leaves_a_readable_file(
    procs: Callable[..., Proc], router: str, session: zenoh.Session, tmp_path: Path
) -> None:
    out = tmp_path / "killed.mcap"
    recorder = start_recorder(procs, router, out, session)
    statuses, status_sub = watch_status(session)
    adaptation = Publisher(session, keys.adaptation(ROBOT), AdaptationState, LOSSLESS)
    sent = 3000  # ~3.5 MB of JSON: several 1 MiB chunks reach the disk before the kill
    for n in range(sent):
        adaptation.put(
            AdaptationState(
                seq=adaptation.next_seq(),
                stamp_ns=n,
                state_seq=n,
                error=ZERO,
                error_rate=ZERO,
                sliding_error=ZERO,
                gamma=ZERO,
                feedforward=ZERO,
                stiffness=[float(n)] * 7,
                damping=ZERO,
                torque=ZERO,
                q_desired=Q,
            )
        )
    wait_until(
        lambda: statuses and statuses[-1].last_seq.get(keys.adaptation(ROBOT)) == sent - 1,
        30,
        "the recorder to write the burst",
    )
    status_sub.undeclare()
    recorder.kill()
    text = info(out)
    assert "no summary" in text
    rows = {
        line.split()[0]: line.split() for line in text.splitlines() if line.startswith("  bioimp/")
    }
    assert 0 < int(rows[keys.adaptation(ROBOT)][2]) < sent  # what the finished chunks hold
