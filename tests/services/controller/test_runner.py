"""The runner in-process: lifecycle, input checks, saturation, atomic changes, e-stop.

The runner is pure (the caller passes ``now_ns``), so these tests drive it tick by tick with
a synthetic clock; the law itself is checked in test_law.py and, end to end against an
independent Algorithm 1, in test_service.py.
"""

from __future__ import annotations

import math
import threading

import pytest

from bioimp.runtime.rejects import RejectCounter
from schemas.codec import Rejected
from schemas.messages import ErrorReply, Gains, JointState, SafetyLimits
from schemas.presets import preset
from schemas.robot import NEUTRAL_POSE, joint_names
from services.controller.law import BiomimeticLaw
from services.controller.runner import PERIOD_MAX_TICKS, POSTURE_RATE, Change, Runner

MS = 1_000_000
T0 = 1_700_000_000 * 10**9
NAMES = list(joint_names())
OFFSET = [0.02, -0.01, 0.03, -0.02, 0.01, 0.02, -0.03]
POSTURE_STEP = POSTURE_RATE * 0.001
"""rad per 1 ms tick (the runner's default period)."""


def state(seq: int, stamp_ns: int, position: list[float] | None = None) -> JointState:
    return JointState(
        seq=seq,
        stamp_ns=stamp_ns,
        name=NAMES,
        position=position or [q + d for q, d in zip(NEUTRAL_POSE, OFFSET, strict=True)],
        velocity=[0.1] * 7,
        effort=[0.0] * 7,
    )


def make(fault_after: int = 3, reuse: bool = False, gains: Gains | None = None) -> Runner:
    return Runner(
        gains or preset("disturbance"),
        SafetyLimits(),
        RejectCounter("test"),
        fault_after=fault_after,
        reuse_state=reuse,
    )


def law_torques(gains: Gains, states: list[JointState], caps: list[float]) -> list[list[float]]:
    law = BiomimeticLaw(gains)
    out = []
    for s in states:
        tau = law.step(s.position, s.velocity).torque
        out.append([max(-c, min(c, t)) for t, c in zip(tau, caps, strict=True)])
    return out


def test_fresh_state_activates_and_every_state_is_answered() -> None:
    runner = make()
    assert runner.lifecycle == "inactive"
    states = [state(n, T0 + n * MS) for n in range(5)]
    ticks = [runner.update(s, s.stamp_ns + MS // 2) for s in states]
    assert runner.lifecycle == "active"
    caps = list(SafetyLimits().effort_max)
    assert [t.torque for t in ticks] == law_torques(runner.gains, states, caps)
    assert [(t.state_seq, t.state_stamp_ns, t.stepped) for t in ticks] == [
        (s.seq, s.stamp_ns, True) for s in states
    ]
    assert runner.update(None, states[-1].stamp_ns + MS).torque is None  # nothing new: idle


def test_stale_backwards_and_rejected_states_command_nothing_then_fault_and_recover() -> None:
    runner = make(fault_after=3)
    runner.update(state(5, T0), T0)
    timeout_ns = int(runner.limits.state_timeout_s * 1e9)
    assert runner.update(state(6, T0), T0 + timeout_ns + 1).torque is None  # stale on arrival
    assert runner.update(state(3, T0 + MS), T0 + MS).torque is None  # seq backwards
    assert runner.lifecycle == "active"
    assert runner.update(Rejected("validation", "position.0: NaN"), T0 + MS).torque is None
    assert runner.lifecycle == "faulted"
    assert runner.update(state(7, T0 + 2 * MS), T0 + 2 * MS).torque is not None
    assert runner.lifecycle == "active"
    assert runner._rejects.snapshot() == {"stale": 1, "seq_backwards": 1, "validation": 1}


def test_bad_inputs_the_loop_never_took_are_still_counted_by_reason() -> None:
    runner = make(fault_after=1)
    runner.update(state(0, T0), T0)
    timeout_ns = int(runner.limits.state_timeout_s * 1e9)
    runner.count_unseen(Rejected("validation", "position.0: NaN"), T0)
    runner.count_unseen(Rejected("malformed", "x"), T0)
    runner.count_unseen(state(1, T0), T0 + timeout_ns + 1)  # stale by the time it was replaced
    runner.count_unseen(state(2, T0), T0 + timeout_ns)  # fresh, merely superseded: no rejection
    assert runner._rejects.snapshot() == {"validation": 1, "malformed": 1, "stale": 1}
    assert runner.lifecycle == "active"  # only inputs the loop takes count towards a fault


def test_a_good_state_resets_the_bad_run() -> None:
    runner = make(fault_after=2)
    runner.update(state(0, T0), T0)
    for n in range(1, 6):
        assert runner.update(Rejected("malformed", "x"), T0).torque is None
        assert runner.update(state(n, T0 + n * MS), T0 + n * MS).torque is not None
    assert runner.lifecycle == "active"


def test_a_restarted_robot_is_accepted_after_the_fault() -> None:
    runner = make(fault_after=2)
    runner.update(state(500, T0), T0)
    assert runner.update(state(0, T0 + MS), T0 + MS).torque is None
    assert runner.update(state(1, T0 + 2 * MS), T0 + 2 * MS).torque is None
    assert runner.lifecycle == "faulted"
    assert runner.update(state(2, T0 + 3 * MS), T0 + 3 * MS).torque is not None


def test_a_repeated_state_is_answered_again_without_stepping_the_law() -> None:
    runner = make()
    s = state(7, T0)
    first = runner.update(s, T0)
    assert first.stepped and first.output is not None and first.torque is not None
    again = runner.update(s, T0 + MS)
    assert again.torque == first.torque and again.state_seq == first.state_seq == 7
    assert not again.stepped
    assert again.output is first.output  # the law's state was not touched


def test_no_state_for_the_timeout_faults_it_and_a_fresh_state_resumes() -> None:
    runner = make()
    runner.update(state(0, T0), T0)
    runner.update(None, T0 + 10 * MS)
    assert runner.lifecycle == "active"
    silent = T0 + int(runner.limits.state_timeout_s * 1e9) + 1
    assert runner.update(None, silent).torque is None
    assert runner.lifecycle == "faulted"
    assert "robot side silent" in runner.lifecycle_reason
    # A restarted robot side starts its seq at 0 again: accepted, the loop resumes.
    assert runner.update(state(0, silent + MS), silent + MS).torque is not None
    assert runner.lifecycle == "active"


def test_internal_clock_reuses_the_freshest_state_until_it_is_too_old() -> None:
    runner = make(reuse=True)
    assert runner.update(None, T0).torque is None  # nothing admitted yet
    s = state(3, T0)
    ticks = [runner.update(s if i == 0 else None, T0 + i * MS) for i in range(10)]
    assert all(t.torque is not None and t.stepped for t in ticks)
    assert len({tuple(t.torque) for t in ticks if t.torque}) == 10  # the law steps every tick
    assert {t.state_seq for t in ticks} == {3}
    # A bad sample does not stop the ticks from the held state ...
    assert runner.update(Rejected("validation", "x"), T0 + 10 * MS).torque is not None
    # ... but the held state ageing out does.
    assert runner.update(None, T0 + int(runner.limits.state_timeout_s * 1e9) + 1).torque is None
    assert runner.lifecycle == "faulted"


def test_latched_posture_when_q_desired_is_null() -> None:
    gains = preset("disturbance")
    gains.q_desired = None
    runner = make(gains=gains)
    here = [0.1, -0.2, 0.3, 0.4, -0.5, 0.6, 0.7]
    tick = runner.update(state(0, T0, here), T0)
    assert tick.output is not None
    assert tick.output.q_desired == here
    assert tick.output.error == [0.0] * 7


def test_torque_is_saturated_to_the_active_limits() -> None:
    runner = make()
    # Caps above some joints' torque and below others', on both signs: each joint must come
    # out as the law's torque clipped to its own cap, not zeros, not the caps everywhere.
    caps = [0.5, 0.5, 0.1, 0.05, 0.5, 0.1, 0.2]
    change = runner.submit_limits(SafetyLimits(effort_max=caps, revision=4))
    s = state(0, T0)
    raw = BiomimeticLaw(runner.gains).step(s.position, s.velocity).torque

    torque = runner.update(s, T0).torque

    assert torque == [-0.5, raw[1], -0.1, 0.05, raw[4], -0.1, 0.2], (raw, torque)
    assert abs(raw[1]) < 0.5 and abs(raw[4]) < 0.5  # these two pass unclipped
    assert change.applied and change.state_seq == 0
    assert runner.limits.revision == 4


def test_non_finite_torque_faults_and_rearms() -> None:
    runner = make()
    racing = state(0, T0).model_copy(update={"velocity": [1e308] * 7})
    assert runner.update(racing, T0).torque is None
    assert runner.lifecycle == "faulted"
    assert runner._rejects.snapshot() == {"nonfinite_torque": 1}
    assert runner.update(state(1, T0 + MS), T0 + MS).torque is not None


def test_gains_apply_between_ticks_with_the_first_state_that_uses_them() -> None:
    runner = make()
    old = runner.gains
    new = preset("sawing").model_copy(update={"q_desired": list(NEUTRAL_POSE), "immediate": True})
    states = [state(n, T0 + n * MS) for n in range(6)]
    for s in states[:3]:
        runner.update(s, s.stamp_ns)
    change = runner.submit_gains(new.model_copy(update={"expected_revision": 0}))
    assert isinstance(change, Change) and not change.applied
    assert runner.gains.revision == 0  # nothing changes until the loop applies it
    torques = [runner.update(s, s.stamp_ns).torque for s in states[3:]]
    assert change.handled.is_set() and change.state_seq == 3
    assert runner.gains.revision == 1 and runner.gains.expected_revision is None
    law = BiomimeticLaw(old)
    for s in states[:3]:
        law.step(s.position, s.velocity)
    law.configure(new)
    assert torques == [law.step(s.position, s.velocity).torque for s in states[3:]]


def test_stale_expected_revision_is_refused() -> None:
    runner = make()
    reply = runner.submit_gains(preset("sawing").model_copy(update={"expected_revision": 5}))
    assert isinstance(reply, ErrorReply) and reply.error == "revision_conflict"
    assert "current revision is 0" in reply.detail


def test_a_change_not_yet_applied_can_be_withdrawn() -> None:
    runner = make()
    change = runner.submit_gains(preset("sawing"))
    assert isinstance(change, Change)
    assert runner.withdraw(change)
    runner.update(state(0, T0), T0)
    assert runner.gains.revision == 0
    applied = runner.submit_gains(preset("sawing"))
    assert isinstance(applied, Change)
    runner.update(state(1, T0 + MS), T0 + MS)
    assert not runner.withdraw(applied)
    assert runner.gains.revision == 1


def test_estop_stops_at_once_and_reset_rearms_from_zero() -> None:
    runner = make()
    for n in range(20):
        tick = runner.update(state(n, T0 + n * MS), T0 + n * MS)
    assert tick.output is not None and any(k > 0 for k in tick.output.stiffness)
    runner.engage("test", "pytest")
    assert runner.update(state(20, T0 + 20 * MS), T0 + 20 * MS).torque is None
    assert runner.lifecycle == "inactive"
    assert runner.reset_estop("done", "pytest")
    assert not runner.reset_estop("again", "pytest")  # not engaged: no second re-arm
    s = state(21, T0 + 21 * MS)
    assert (
        runner.update(s, s.stamp_ns).torque
        == law_torques(runner.gains, [s], [50.0] * 4 + [15.0] * 3)[0]
    )


@pytest.mark.parametrize("reuse", [False, True])
def test_requests_from_other_threads_land_between_ticks(reuse: bool) -> None:
    runner = make(reuse=reuse)
    changes: list[Change] = []

    def submitter() -> None:
        for revision in range(1, 21):
            change = runner.submit_limits(SafetyLimits(revision=revision))
            changes.append(change)
            change.handled.wait(5)

    thread = threading.Thread(target=submitter)
    thread.start()
    n = 0
    while thread.is_alive() and n < 1_000_000:
        runner.update(state(n, T0 + n * MS), T0 + n * MS)
        n += 1
    thread.join()
    seqs = [c.state_seq for c in changes if c.state_seq is not None]
    assert all(c.applied for c in changes) and len(seqs) == 20
    assert seqs == sorted(seqs) and runner.limits.revision == 20


def test_a_far_posture_in_new_gains_is_walked_to_not_jumped_to() -> None:
    runner = make()
    for n in range(5):
        runner.update(state(n, T0 + n * MS), T0 + n * MS)
    # q_desired: the sawing posture, 1.25 rad from neutral on E1; immediate: no filter, the walk
    sawing = preset("sawing").model_copy(update={"immediate": True})
    change = runner.submit_gains(sawing)
    assert isinstance(change, Change)
    seen = []
    for n in range(5, 5 + 6000):
        tick = runner.update(state(n, T0 + n * MS), T0 + n * MS)
        assert tick.output is not None
        seen.append(tick.output.q_desired)
    steps = [
        max(abs(b - a) for a, b in zip(p, q, strict=True))
        for p, q in zip(seen[:-1], seen[1:], strict=True)
    ]
    assert max(steps) <= POSTURE_STEP + 1e-12, "q0 moves at most POSTURE_RATE per joint"
    assert seen[0] != sawing.q_desired and seen[-1] == sawing.q_desired
    first_at_goal = seen.index(sawing.q_desired)
    distance = max(abs(a - b) for a, b in zip(NEUTRAL_POSE, sawing.q_desired or [], strict=True))
    assert first_at_goal == pytest.approx(distance / POSTURE_STEP, abs=2)


def test_a_near_posture_is_taken_at_once_and_activation_far_away_walks_from_the_arm() -> None:
    runner = make()
    runner.update(state(0, T0), T0)
    near = preset("disturbance").model_copy(
        update={"q_desired": [q + 0.05 for q in NEUTRAL_POSE], "immediate": True}
    )
    runner.submit_gains(near)
    tick = runner.update(state(1, T0 + MS), T0 + MS)
    assert tick.output is not None and tick.output.q_desired == near.q_desired

    # A controller started with the sawing preset next to an arm standing at neutral: it
    # holds where the arm stands and walks q0 to the preset's posture.
    runner = make(gains=preset("sawing"))
    standing = list(NEUTRAL_POSE)
    tick = runner.update(state(0, T0, standing), T0)
    assert tick.output is not None
    assert max(abs(a - b) for a, b in zip(tick.output.q_desired, standing, strict=True)) <= (
        POSTURE_STEP + 1e-12
    )


def test_gains_set_while_latched_are_acked_at_once_and_in_force_from_the_rearm() -> None:
    runner = make()
    for n in range(20):
        runner.update(state(n, T0 + n * MS), T0 + n * MS)
    runner.engage("test", "pytest")
    runner.update(state(20, T0 + 20 * MS), T0 + 20 * MS)
    new = preset("sawing").model_copy(update={"q_desired": list(NEUTRAL_POSE), "a": 0.01})
    change = runner.submit_gains(new)
    assert isinstance(change, Change)

    assert runner.update(state(21, T0 + 21 * MS), T0 + 21 * MS).torque is None  # still latched
    assert change.handled.is_set() and change.state_seq is None  # acked: no state handled
    assert runner.gains.revision == 1

    runner.reset_estop("done", "pytest")
    s = state(22, T0 + 22 * MS)
    # The new gains from K0 = 0, u0 = 0, exactly as a law started with them.
    assert (
        runner.update(s, s.stamp_ns).torque
        == law_torques(new, [s], list(SafetyLimits().effort_max))[0]
    )


def test_estop_during_a_posture_walk_rearms_like_a_fresh_start_not_from_the_stale_walk() -> None:
    """Engaged half way along a walk to the sawing posture, reset with the arm elsewhere: the
    runner re-arms from K0, u0 and walks from where the arm stands to the gains' posture,
    tick for tick what a runner started afresh with those gains would do (docs/controller.md,
    "Posture moves"); nothing of the interrupted walk (its q0, K, u) carries over."""
    runner = make()
    for n in range(5):
        runner.update(state(n, T0 + n * MS), T0 + n * MS)
    assert isinstance(runner.submit_gains(preset("sawing")), Change)
    for n in range(5, 2005):  # 2 s: a good part of the ~5 s walk
        tick = runner.update(state(n, T0 + n * MS), T0 + n * MS)
    assert tick.output is not None
    stale_q0 = tick.output.q_desired
    assert stale_q0 not in (preset("sawing").q_desired, list(NEUTRAL_POSE)), "mid-walk"

    runner.engage("mid-walk", "pytest")
    for n in range(2005, 2055):
        assert runner.update(state(n, T0 + n * MS), T0 + n * MS).torque is None
    assert runner.reset_estop("done", "pytest")

    # The arm stands somewhere else after the stop (it was pushed, or sagged).
    elsewhere = [q - 0.3 for q in NEUTRAL_POSE]
    after = [state(n, T0 + n * MS, elsewhere) for n in range(2055, 2355)]
    fresh = make(gains=runner.gains)
    for s in after:
        tick, fresh_tick = runner.update(s, s.stamp_ns), fresh.update(s, s.stamp_ns)
        assert tick.torque == fresh_tick.torque, f"state {s.seq}"
        assert tick.output is not None and fresh_tick.output is not None
        assert tick.output.q_desired == fresh_tick.output.q_desired
        assert tick.output.stiffness == fresh_tick.output.stiffness
    assert tick.output is not None
    q0 = tick.output.q_desired
    assert max(abs(a - b) for a, b in zip(q0, stale_q0, strict=True)) > 0.2, "not the stale q0"
    walked = max(abs(a - b) for a, b in zip(q0, elsewhere, strict=True))
    assert walked == pytest.approx(300 * POSTURE_STEP, abs=2 * POSTURE_STEP), "walks from the arm"


def test_the_law_steps_over_the_robot_periods_elapsed_since_the_last_state() -> None:
    runner = Runner(preset("disturbance"), SafetyLimits(), RejectCounter("test"), period_s=0.002)
    periods = []
    for seq in (0, 1, 3, 4, 200):  # state 2 lost; then a jump past PERIOD_MAX_TICKS
        tick = runner.update(state(seq, T0 + seq * MS), T0 + seq * MS)
        assert tick.output is not None
        periods.append(tick.output.period_s)
    assert periods == [0.002, 0.002, 0.004, 0.002, 0.002 * PERIOD_MAX_TICKS]
    runner.engage("test", "pytest")  # after standing down the first step is one period again
    runner.update(state(201, T0 + 201 * MS), T0 + 201 * MS)
    runner.reset_estop("done", "pytest")
    tick = runner.update(state(202, T0 + 202 * MS), T0 + 202 * MS)
    assert tick.output is not None and tick.output.period_s == 0.002


def test_the_internal_clock_steps_over_the_timer_periods_elapsed() -> None:
    runner = make(reuse=True)
    s = state(0, T0)
    periods = []
    for now in (0, 1, 2, 4, 5, 5.3):  # ms: a skipped deadline at 3; a tick 0.3 ms late
        tick = runner.update(s if now == 0 else None, T0 + int(now * MS))
        assert tick.output is not None
        periods.append(tick.output.period_s)
    assert periods == [0.001, 0.001, 0.001, 0.002, 0.001, 0.001]


def test_the_posture_walks_at_the_same_speed_at_any_rate() -> None:
    for period_s in (0.0005, 0.002):
        runner = Runner(preset("sawing"), SafetyLimits(), RejectCounter("test"), period_s=period_s)
        standing = list(NEUTRAL_POSE)
        seen = []
        for n in range(round(1.0 / period_s) + 1):  # one second
            tick = runner.update(state(n, T0 + n * MS, standing), T0 + n * MS)
            assert tick.output is not None
            seen.append(tick.output.q_desired[3])
        assert seen[-1] - seen[0] == pytest.approx(POSTURE_RATE * 1.0, rel=1e-9)


def test_torque_changes_by_at_most_effort_rate_max_per_period_and_caps_apply_at_once() -> None:
    runner = Runner(preset("disturbance"), SafetyLimits(), RejectCounter("test"), period_s=0.0005)
    step = 1000.0 * 0.0005  # Nm per tick at 2 kHz

    def moving(n: int) -> JointState:  # e_dot = 2 rad/s: D e_dot ~ 8 Nm on S0 from the start
        return state(n, T0 + n * MS).model_copy(update={"velocity": [-2.0] * 7})

    ticks = [runner.update(moving(n), T0 + n * MS) for n in range(20)]
    torques = [t.torque for t in ticks]
    assert ticks[-1].output is not None and max(ticks[-1].output.torque) > 6.0
    assert all(abs(t) <= step + 1e-12 for t in torques[0] or [])  # from 0
    for a, b in zip(torques, torques[1:], strict=False):
        assert a is not None and b is not None
        assert max(abs(x - y) for x, y in zip(a, b, strict=True)) <= step + 1e-12
    runner.submit_limits(SafetyLimits(effort_max=[0.5] * 7, revision=1))
    capped = runner.update(moving(21), T0 + 21 * MS).torque
    assert capped is not None and max(abs(t) for t in capped) <= 0.5  # at once
    runner.engage("test", "pytest")
    runner.update(moving(22), T0 + 22 * MS)
    runner.reset_estop("done", "pytest")
    runner.submit_limits(SafetyLimits(revision=2))
    rearmed = runner.update(moving(23), T0 + 23 * MS).torque
    assert rearmed is not None and max(abs(t) for t in rearmed) <= step + 1e-12  # from 0 again


def test_a_gains_change_reaches_its_target_through_the_first_order_filter() -> None:
    runner = make()
    for n in range(5):  # the law has stepped: a change is smoothed from now on
        runner.update(state(n, T0 + n * MS), T0 + n * MS)
    old = runner.gains
    near = [q + 0.05 for q in NEUTRAL_POSE]
    new = old.model_copy(
        update={"k_min": [50.0] * 7, "beta": [0.0] * 7, "q_desired": near, "smoothing_s": 0.2}
    )
    change = runner.submit_gains(new)
    assert isinstance(change, Change)
    stiffness, seen = [], []
    for n in range(5, 5 + 200):  # 0.2 s: one time constant
        tick = runner.update(state(n, T0 + n * MS), T0 + n * MS)
        assert tick.output is not None
        stiffness.append(tick.output.stiffness[0])
        seen.append(runner.applied_gains())
    assert runner.settling and change.joint_gains == seen[0]
    decay = math.exp(-1.0)  # (1 - share)^n = exp(-n T / smoothing_s)
    assert seen[-1].k_min == pytest.approx([50.0 - 45.0 * decay] * 7, rel=1e-9)
    assert seen[-1].beta == pytest.approx([b * decay for b in old.beta], rel=1e-9)
    assert seen[-1].q_desired == pytest.approx(
        [q + 0.05 * (1 - decay) for q in NEUTRAL_POSE], rel=1e-9
    )
    # K follows the rising bound: no step bigger than the filter's first one (45 * 0.005).
    steps = [b - a for a, b in zip(stiffness, stiffness[1:], strict=False)]
    assert max(abs(s) for s in steps) <= 45.0 * -math.expm1(-0.001 / 0.2) + 1e-9
    target = runner.target_gains()
    assert target.k_min == [50.0] * 7 and target.q_desired == near
    for n in range(205, 205 + 4000):  # 20 time constants: within SNAP, then exact
        runner.update(state(n, T0 + n * MS), T0 + n * MS)
    assert not runner.settling
    applied = runner.applied_gains()
    assert applied.k_min == [50.0] * 7 and applied.beta == [0.0] * 7 and applied.q_desired == near


def test_a_change_before_the_law_first_steps_and_an_immediate_one_take_effect_at_once() -> None:
    runner = make()
    stiff = preset("disturbance").model_copy(update={"k_min": [50.0] * 7})
    runner.submit_gains(stiff)  # K^0 = 0: nothing learned yet, nothing to jump from
    tick = runner.update(state(0, T0), T0)
    assert tick.output is not None and tick.output.stiffness == [50.0] * 7
    assert not runner.settling
    runner.submit_gains(stiff.model_copy(update={"k_min": [5.0] * 7, "immediate": True}))
    runner.update(state(1, T0 + MS), T0 + MS)
    assert runner.applied_gains().k_min == [5.0] * 7 and not runner.gains.immediate


def test_a_six_joint_arm_runs_on_its_description_and_never_without_one() -> None:
    """A UR5 (6 joints): no description answered keeps it inactive (only the contract's
    7-joint arm runs undescribed); its description sizes caps and limits, and the wrong n of
    a state is refused (counted) while active, never zipped into the law."""
    from bioimp.arm.models import model

    ur5 = model("ur5").description(gravity_compensated=True)
    runner = Runner(preset("ur5"), SafetyLimits(), RejectCounter("t"), described=True)
    six = JointState(seq=1, stamp_ns=1_000_000, name=list(ur5.joint_names),
                     position=list(ur5.default_posture), velocity=[0.0] * 6, effort=[0.0] * 6)  # fmt: skip
    runner.submit_description(None)  # the first query lost under load, say
    assert runner.update(six, 1_000_000).torque is None
    assert runner.lifecycle == "inactive" and "need one" in runner.lifecycle_reason
    runner.submit_description(ur5)
    tick = runner.update(six.model_copy(update={"seq": 2, "stamp_ns": 2_000_000}), 2_000_000)
    assert runner.lifecycle == "active" and tick.torque is not None and len(tick.torque) == 6
    assert runner.limits == ur5.limits() and len(runner.gains.qd_desired) == 6
    seven = state(3, 3_000_000)
    assert runner.update(seven, 3_000_000).torque is None
    assert runner.lifecycle == "active", "one bad state does not fault"
