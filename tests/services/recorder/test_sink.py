"""The MCAP sink in-process: a full queue, and seqs that arrive late, twice or start over.

Samples are real Zenoh samples (a session of this process, no network); the file is real
MCAP, read back with the mcap reader.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from schemas import JointCommand, keys
from services.recorder.mcap_sink import REORDER_WINDOW, Counts, McapSink
from tests.support import wait_until

ROBOT = "baxter-left"
COMMANDS = keys.joint_command(ROBOT)
BLOB = f"bioimp/{ROBOT}/custom/blob"


@pytest.fixture(scope="module")
def local() -> Iterator[zenoh.Session]:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(config) as session:
        yield session


def samples(session: zenoh.Session, items: list[tuple[str, bytes]]) -> list[zenoh.Sample]:
    """Real Zenoh samples of ``items``, in order (put and received by this session)."""
    got: list[zenoh.Sample] = []
    subscriber = session.declare_subscriber(f"bioimp/{ROBOT}/**", got.append)
    try:
        for key, payload in items:
            session.put(key, payload)
        wait_until(lambda: len(got) == len(items), 10, f"{len(items)} local samples")
    finally:
        subscriber.undeclare()
    return got


def command(seq: int, stamp_ns: int) -> bytes:
    return (
        JointCommand(seq=seq, stamp_ns=stamp_ns, state_seq=seq, effort=[0.0] * 7)
        .model_dump_json()
        .encode()
    )


def read_back(data: bytes) -> tuple[list[tuple[str, bytes]], dict[str, str]]:
    reader = make_reader(io.BytesIO(data))
    messages = [(c.topic, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]
    metadata: dict[str, str] = {}
    for record in reader.iter_metadata():
        metadata.update(record.metadata)
    return messages, metadata


def test_a_full_queue_refuses_counts_and_keeps_what_it_had(
    tmp_path: Path, local: zenoh.Session
) -> None:
    # The writer is held back (not started) while 7 samples arrive for a queue of 4: the
    # writer falling behind, whatever this machine's speed.
    path = tmp_path / "behind.mcap"
    sink = McapSink(path, queue_size=4, start=False)
    sent = [command(seq, 1000 + seq) for seq in range(7)]
    for sample in samples(local, [(COMMANDS, payload) for payload in sent]):
        sink.on_sample(sample)

    behind = sink.counts()
    assert (behind.messages, behind.queue_depth, behind.queue_overflows) == (0, 4, 3), behind
    sink.start()
    wait_until(lambda: sink.counts().messages == 4, 10, "the writer to catch up")
    later = command(9, 1009)  # 7 and 8 lost upstream, never seen here
    sink.on_sample(samples(local, [(COMMANDS, later)])[0])  # room again: taken
    closed = sink.close()

    # The file goes 0 1 2 3 9. 4, 5 and 6 are counted once, as the overflows they were, not
    # again as seq gaps; 7 and 8 are the seq gaps.
    assert closed == Counts(
        messages=5,
        channels=1,
        queue_overflows=3,
        seq_gaps=2,
        publisher_restarts=0,
        queue_depth=0,
        last_seq={COMMANDS: 9},
    )
    assert closed.dropped == 5
    messages, metadata = read_back(path.read_bytes())
    assert [data for _, data in messages] == [*sent[:4], later]
    assert (metadata["messages"], metadata["queue_overflows"]) == ("5", "3")


FAR = REORDER_WINDOW + 36


@pytest.mark.parametrize(
    ("arrivals", "gaps", "restarts", "last"),
    [
        pytest.param([(0, 0), (1, 1), (3, 3), (2, 2), (4, 4)], 0, 0, 4, id="reordered"),
        pytest.param([(0, 0), (4, 4), (2, 2), (5, 5)], 2, 0, 5, id="one-late-two-lost"),
        pytest.param([(0, 0), (1, 1), (1, 1), (2, 2)], 0, 0, 2, id="duplicated"),
        pytest.param([(0, 0), (1, 1), (2, 2), (0, 9), (1, 10)], 0, 1, 1, id="restarted"),
        pytest.param([(0, 0), (1, 1), (1, 7), (2, 8)], 0, 1, 2, id="restarted-at-the-same-seq"),
        pytest.param([(0, 0), (FAR, FAR), (1, 1)], FAR - 1, 1, 1, id="too-late-to-tell"),
    ],
)
def test_late_repeated_and_restarted_seqs_are_told_apart(
    tmp_path: Path,
    local: zenoh.Session,
    arrivals: list[tuple[int, int]],
    gaps: int,
    restarts: int,
    last: int,
) -> None:
    sent = [command(seq, stamp) for seq, stamp in arrivals]
    sink = McapSink(tmp_path / "seqs.mcap")
    for sample in samples(local, [(COMMANDS, payload) for payload in sent]):
        sink.on_sample(sample)

    counts = sink.close()

    assert (counts.seq_gaps, counts.publisher_restarts) == (gaps, restarts), counts
    assert counts.last_seq == {COMMANDS: last}
    assert counts.dropped == gaps
    messages, metadata = read_back((tmp_path / "seqs.mcap").read_bytes())
    assert [data for _, data in messages] == sent  # everything that arrived, as it arrived
    assert (metadata["seq_gaps"], metadata["publisher_restarts"]) == (str(gaps), str(restarts))
