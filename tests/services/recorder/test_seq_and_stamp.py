"""The writer reads seq/stamp_ns off the front of a payload without parsing it all."""

from __future__ import annotations

from schemas import EStop, JointCommand
from services.recorder.mcap_sink import seq_and_stamp


def test_fast_path_reads_the_fields_every_message_dumps_first() -> None:
    payload = JointCommand(seq=41, stamp_ns=1_700_000_000_123, state_seq=41, effort=[0.0] * 7)
    assert seq_and_stamp(payload.model_dump_json().encode()) == (41, 1_700_000_000_123)
    estop = EStop(seq=3, stamp_ns=9, engaged=True)
    assert seq_and_stamp(estop.model_dump_json().encode()) == (3, 9)


def test_other_payloads_fall_back_or_have_none() -> None:
    assert seq_and_stamp(b'{"stamp_ns": 5, "seq": 2}') == (2, 5)
    assert seq_and_stamp(b'{"seq": -1}') == (None, None)
    assert seq_and_stamp(b'{"seq":x,') == (None, None)
    assert seq_and_stamp(b"[1, 2]") == (None, None)
    assert seq_and_stamp(b"not json") == (None, None)
