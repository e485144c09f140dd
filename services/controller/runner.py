"""The control runner around the law: lifecycle, input checks, saturation, atomic changes.

``update(item, now_ns) -> Tick`` is one control tick, as ros2_control's ``update(time,
period)``: no I/O and no clock of its own (the caller passes ``now_ns``), so the service drives
it from either clock and tests drive it directly. The lifecycle moves only through the named
transitions ``_activate``, ``_fault`` and ``_deactivate``. What each step does and why (the
lifecycle, the period, smoothing, posture walks, saturation) is in docs/controller.md.

Threads: ``update`` runs on the loop thread only. ``submit_*``, ``withdraw``, ``engage``,
``reset_estop`` and ``count_unseen`` may be called from any thread; they hand requests to the
loop, which applies them at the top of a tick, so a change never lands in the middle of one.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final, Literal, NamedTuple

from pydantic import ValidationError

from bioimp.runtime.rejects import RejectCounter
from schemas.codec import Rejected, describe, violations_of
from schemas.description import RobotDescription
from schemas.messages import ErrorReply, Gains, JointGains, JointState, SafetyLimits, invalid
from schemas.robot import (
    EFFORT_LIMIT,
    EFFORT_RATE_HARD_CAP,
    JOINT_INERTIA_MIN,
    joint_names,
)
from schemas.stability import damping_refusal
from schemas.status import Lifecycle

from .law import PAPER_PERIOD_S, BiomimeticLaw, LawOutput

log = logging.getLogger("bioimp.controller")

POSTURE_JUMP_MAX = 0.1
"""rad: a posture change at most this large on every joint is taken at once."""
POSTURE_RATE = 0.25
"""rad/s per joint: how fast q0 walks to a farther posture (5 s for the 1.25 rad elbow move
between the neutral and the sawing posture)."""
SNAP = 1e-6
"""A filtered gain within SNAP x (1 + |target|) of its target, or q0 within SNAP rad of its
goal, takes it exactly (the filter would only approach it)."""
PERIOD_MAX_TICKS = 10
"""At most this many periods per step of the law: a longer gap (a robot side that paused
within ``state_timeout_s``, a restarted one whose seq jumped) integrates no more than 10
ticks' worth of K and u in one step."""


class Tick(NamedTuple):
    """What one ``update`` produced; the only thing a caller reads of a tick. Immutable; a
    NamedTuple because a frozen dataclass costs ~3x as much to build, every tick."""

    torque: list[float] | None
    """The saturated torque to command; None: command nothing."""
    state_seq: int = -1
    """seq of the state the torque answers (-1 without a torque)."""
    state_stamp_ns: int = 0
    """stamp_ns of that state."""
    output: LawOutput | None = None
    """The law's output for that state (for AdaptationState)."""
    stepped: bool = False
    """The law stepped on this tick (False when it re-answered a repeated state)."""


NOTHING: Final = Tick(None)
"""The tick that commands nothing: one object, so idle ticks allocate none."""


@dataclass(eq=False)
class Change:
    """A gains or limits change on its way from a query thread to the loop."""

    value: Gains | SafetyLimits
    immediate: bool = False
    """Gains: take them at once instead of through the smoothing filter."""
    applied: bool = False
    state_seq: int | None = None
    """seq of the first state the loop handled with this change in force."""
    joint_gains: JointGains | None = None
    """Gains: the law's per-joint gains on that state (where the filter starts)."""
    handled: threading.Event = field(default_factory=threading.Event)


class Runner:
    """Not thread-safe except for the request methods listed in the module docstring."""

    def __init__(
        self,
        gains: Gains,
        limits: SafetyLimits,
        rejects: RejectCounter,
        *,
        fault_after: int = 10,
        reuse_state: bool = False,
        period_s: float = PAPER_PERIOD_S,
        described: bool = False,
    ) -> None:
        """``described``: activate only once a robot description was handed in
        (``submit_description``) and fits the gains (docs/controller.md "The robot's
        description"); False (in-process runs, tests of the law) never asks.
        ``reuse_state``: the internal clock's mode; each tick steps the law with the
        freshest admitted state, reusing it until it is older than ``state_timeout_s``.
        ``period_s``: the nominal period (1 / --rate): the robot side's publishing period
        with the state clock, the timer's with the internal clock."""
        gains = gains.for_joints(gains.n)  # a one-value vector stands for every joint
        self._law = BiomimeticLaw(gains)
        self.period_s = period_s
        self._period_ns = max(1, round(period_s * 1e9))
        self._ticks = 1
        """Periods the next step integrates over (see the module docstring)."""
        self._stepped_ns: int | None = None
        """Internal clock: now_ns of the last step (None: none since activation)."""
        self.gains = gains
        self.limits = limits
        self._rejects = rejects
        self._fault_after = fault_after
        self._reuse = reuse_state
        self.description: RobotDescription | None = None
        """The robot's description the controller checked and runs on (None: none served)."""
        self._unfit: str | None = "waiting for the robot description" if described else None
        """Why the controller must not activate on this robot (None: it may)."""
        self._arm_caps: Sequence[float] = EFFORT_LIMIT
        self._set_limits(limits)

        self.lifecycle: Lifecycle = "inactive"
        self.lifecycle_reason = "no state yet"
        self.estop_engaged = False
        self.estop_reason = ""
        self.estop_source = ""

        self._answered: Tick = NOTHING
        """The last tick that commanded: a repeated state is answered with it again."""
        self.last_state_seq: int | None = None
        """seq of the last JointState received, whatever became of it (for status)."""

        self._n = gains.n
        """The robot's joints: every state must carry this many."""
        self._last_effort = [0.0] * gains.n
        """The torque commanded last: the reference of the rate limit."""
        self._posture_goal: list[float] | None = None
        """Where q0 is walking to (None: q0 is where it should be)."""
        self._posture_filtered = False
        """q0 moves through the smoothing filter (else: a plain walk at POSTURE_RATE)."""
        self._applied: list[list[float]] | None = None
        """Per-joint gains (alpha, beta, eta, k_min, k_max) on their way to the target's
        (None: the target's are in force)."""
        self._law_stepped = False
        """The law stepped since start or the last re-arm (before that a change is immediate)."""
        self.tank_depleted = False
        """The energy tank is at its floor (gains with a tank only)."""
        self.tank_depletions = 0
        """Times the tank reached its floor since start."""
        self._held: JointState | None = None
        self._baseline_seq: int | None = None
        self._bad_in_row = 0

        self._lock = threading.Lock()
        self._requests = False
        self._pending: list[Change] = []
        self._described: list[RobotDescription | str | None] = []
        self._rearm = False
        self._awaiting: list[Change] = []

    # --- the tick --------------------------------------------------------------------------

    def update(self, item: JointState | Rejected | None, now_ns: int) -> Tick:
        """One control tick. ``item``: a state just received, a rejected one, or None (nothing
        new). Returns what to command (``Tick.torque`` None: nothing)."""
        if isinstance(item, JointState):
            self.last_state_seq = item.seq
        engaged = self.estop_engaged  # read before the requests: a reset queues its re-arm first
        if self._requests:
            self._apply_requests()
        if engaged or self.estop_engaged:
            if self.lifecycle != "inactive" or self._held is not None:
                self._deactivate(f"e-stop engaged: {self.estop_reason}")
            if self._awaiting:  # no state is handled until the reset: in force from the re-arm
                self._release_awaiting(None)
            return NOTHING

        if item is not None:
            admitted = self._admit(item, now_ns)
            if admitted == "repeat":
                return self._repeat()
            if admitted == "bad" and not self._reuse:
                return NOTHING
        elif not self._reuse:
            self._age_out(now_ns)
            return NOTHING

        held = self._held
        if self.lifecycle != "active" or held is None:
            return NOTHING
        if now_ns - held.stamp_ns > self._timeout_ns:
            self._age_out(now_ns)
            return NOTHING
        if self._reuse:
            last, self._stepped_ns = self._stepped_ns, now_ns
            ticks = 1 if last is None else round((now_ns - last) / self._period_ns)
            self._ticks = min(max(ticks, 1), PERIOD_MAX_TICKS)
        return self._step(held)

    def _repeat(self) -> Tick:
        """The last command again, without stepping the law (allocates only on a repeat)."""
        last = self._answered
        if last.torque is None:
            return NOTHING
        return Tick(last.torque, last.state_seq, last.state_stamp_ns, last.output, False)

    def _admit(self, item: JointState | Rejected, now_ns: int) -> Literal["good", "bad", "repeat"]:
        if isinstance(item, Rejected):
            self._bad(item.reason, item.detail)
            return "bad"
        if len(item.position) != self._n:  # any state, active or not: the law zips n vectors
            self._bad(
                "wrong_length", f"state seq {item.seq}: {len(item.position)} joints, not {self._n}"
            )
            return "bad"
        age_ns = now_ns - item.stamp_ns
        if age_ns > self._timeout_ns:
            self._bad("stale", f"state seq {item.seq} is {age_ns / 1e6:.1f} ms old")
            return "bad"
        # A baseline exists only while active: leaving active forgets it.
        baseline = self._baseline_seq
        if baseline is not None and item.seq < baseline:
            self._bad("seq_backwards", f"state seq {item.seq} after {baseline}")
            return "bad"
        if item.seq == baseline and not self._reuse:
            # A lockstep robot re-sends a state whose command was lost: answer it again
            # without stepping the law twice for one sample. (The internal clock simply
            # holds the re-sent, fresher copy below.)
            return "repeat"
        if self.lifecycle != "active" and (refusal := self._unfit or self._names(item)):
            self._set_lifecycle(self.lifecycle, refusal)  # stays inactive (or faulted)
            return "bad"
        self._bad_in_row = 0
        self._ticks = 1 if baseline is None else min(item.seq - baseline, PERIOD_MAX_TICKS)
        self._baseline_seq = item.seq
        self._held = item
        if self.lifecycle != "active":
            self._activate(item)
        return "good"

    def _step(self, state: JointState) -> Tick:
        period_s = self.period_s * self._ticks
        if self._posture_goal is not None:
            self._advance_posture(period_s)
        if self._applied is not None:
            self._advance_gains(period_s)
        out = self._law.step(state.position, state.velocity, period_s)
        self._law_stepped = True
        if self._law.tank_depleted != self.tank_depleted:  # a transition: rare, logged
            self.tank_depleted = not self.tank_depleted
            if self.tank_depleted:
                self.tank_depletions += 1
                log.warning("energy tank at its floor: K may not rise, u may not inject")
        torque: list[float] = []
        isfinite = math.isfinite
        for tau, cap, rate, last in zip(
            out.torque, self._caps, self._rates, self._last_effort, strict=True
        ):
            if not isfinite(tau):
                self._rejects.reject("nonfinite_torque", f"law output {out.torque}")
                self._law.reset()  # K, u are no longer meaningful: re-arm when state is good
                self._fault("the law produced a non-finite torque")
                return NOTHING
            hi, lo = last + rate * period_s, last - rate * period_s
            tau = hi if tau > hi else (lo if tau < lo else tau)
            torque.append(cap if tau > cap else (-cap if tau < -cap else tau))
        self._last_effort = torque
        tick = self._answered = Tick(torque, state.seq, state.stamp_ns, out, True)
        if self._awaiting:
            self._release_awaiting(state.seq)
        return tick

    def _release_awaiting(self, state_seq: int | None) -> None:
        for change in self._awaiting:
            change.state_seq = state_seq
            if isinstance(change.value, Gains):
                change.joint_gains = self.applied_gains()
            change.handled.set()
        self._awaiting.clear()

    def _walk_to(self, target: Sequence[float], filtered: bool = False) -> None:
        """Hold q0 as it is now and move it to ``target``: through the smoothing filter if
        ``filtered``, else at once if near and walked if far."""
        current = self._law.q_desired
        assert current is not None
        far = max(abs(t - q) for t, q in zip(target, current, strict=True)) > POSTURE_JUMP_MAX
        if not filtered and not far:
            self._law.latch(target)
            self._posture_goal = None
        else:
            self._posture_goal = [float(t) for t in target]
            self._posture_filtered = filtered
            log.info("posture: moving q0 to %s at <= %g rad/s", self._posture_goal, POSTURE_RATE)

    def _advance_posture(self, period_s: float) -> None:
        """Move q0 towards the goal: the filter's share of the way (all of it for a walk),
        at most POSTURE_RATE x period per joint."""
        goal, current = self._posture_goal, self._law.q_desired
        assert goal is not None and current is not None
        cap = POSTURE_RATE * period_s
        share = -math.expm1(-period_s / self.gains.smoothing_s) if self._posture_filtered else 1.0
        moved = []
        for g, q in zip(goal, current, strict=True):
            d = share * (g - q)
            moved.append(q + (cap if d > cap else (-cap if d < -cap else d)))
        if all(abs(g - q) <= SNAP for g, q in zip(goal, moved, strict=True)):
            self._law.latch(goal)
            self._posture_goal = None
            log.info("posture: q0 reached %s", goal)
        else:
            self._law.latch(moved)

    def _advance_gains(self, period_s: float) -> None:
        """Move the per-joint gains 1 - exp(-T / smoothing_s) of the way to the target's."""
        applied, g = self._applied, self.gains
        assert applied is not None
        share = -math.expm1(-period_s / g.smoothing_s)
        settled = True
        for now, target in zip(applied, (g.alpha, g.beta, g.eta, g.k_min, g.k_max), strict=True):
            for i, t in enumerate(target):
                p = now[i] + share * (t - now[i])
                if abs(t - p) > SNAP * (1.0 + abs(t)):
                    settled = False
                now[i] = p
        if settled:
            self._applied = None
            self._law.set_joint_gains(g.alpha, g.beta, g.eta, g.k_min, g.k_max)
            log.info("gains revision %d: applied values reached the target", g.revision)
        else:
            self._law.set_joint_gains(*applied)

    @property
    def tank_level_j(self) -> float | None:
        """The energy tank's level, J (None: the gains have no tank)."""
        return self._law.tank_level_j

    @property
    def settling(self) -> bool:
        """The applied gains or q0 are still on their way to the target."""
        return self._applied is not None or self._posture_goal is not None

    def applied_gains(self) -> JointGains:
        """The per-joint gains and q0 the law uses now (for status and acks)."""
        alpha, beta, eta, k_min, k_max = self._law.joint_gains()
        return JointGains.model_construct(
            alpha=alpha, beta=beta, eta=eta, k_min=k_min, k_max=k_max, q_desired=self._law.q_desired
        )

    def target_gains(self) -> JointGains:
        """The per-joint gains and q0 of the revision in force."""
        g = self.gains
        goal = self._posture_goal or g.q_desired or self._law.q_desired
        return JointGains.model_construct(
            alpha=list(g.alpha),
            beta=list(g.beta),
            eta=list(g.eta),
            k_min=list(g.k_min),
            k_max=list(g.k_max),
            q_desired=None if goal is None else list(goal),
        )

    def _names(self, state: JointState) -> str | None:
        """Why ``state``'s joints are not the description's, in order (None: they are)."""
        d = self.description
        if d is None:  # only the contract's arm runs undescribed, known by its joint names
            if tuple(state.name) in BAXTER_NAMES:
                return None
            return f"no robot description answered: joints {state.name[:3]}... are not Baxter's"
        if state.name == d.joint_names:
            return None
        return f"state joints {state.name} are not robot {d.model}'s {d.joint_names}"

    def _bad(self, reason: str, detail: str) -> None:
        self._rejects.reject(reason, detail)
        if self._unfit is not None and self.lifecycle != "active":
            self._set_lifecycle(self.lifecycle, self._unfit)  # the cause, not its symptoms
            return
        self._bad_in_row += 1
        if self._bad_in_row >= self._fault_after and self.lifecycle != "faulted":
            self._fault(f"{self._bad_in_row} bad states in a row (last: {reason})")

    def _age_out(self, now_ns: int) -> None:
        held = self._held
        if held is not None and now_ns - held.stamp_ns > self._timeout_ns:
            if self.lifecycle == "active":
                silent_ms = (now_ns - held.stamp_ns) / 1e6
                self._fault(
                    f"robot side silent: no fresh state since seq {held.seq} ({silent_ms:.0f} ms)"
                )
            else:
                self._held = None

    # --- lifecycle transitions (docs/controller.md "Lifecycle") ------------------------------

    def _activate(self, state: JointState) -> None:
        """inactive or faulted -> active, on a good state: hold where the arm stands and walk
        q0 to the target from there (a posture is never jumped to)."""
        target = self._posture_goal or self._law.q_desired
        self._law.latch(state.position)
        if target is not None:
            self._walk_to(target)
        self._set_lifecycle("active", f"fresh state from seq {state.seq}")

    def _fault(self, reason: str) -> None:
        """-> faulted: the robot side went silent or sent bad input; K and u are kept."""
        self._stand_down("faulted", reason)

    def _deactivate(self, reason: str) -> None:
        """-> inactive: the e-stop; the reset re-arms from K0, u0."""
        self._stand_down("inactive", reason)

    def _stand_down(self, lifecycle: Lifecycle, reason: str) -> None:
        """Forget the held state and the seq baseline: the next good state activates."""
        self._held = None
        self._baseline_seq = None
        self._stepped_ns = None
        self._answered = NOTHING
        self._set_lifecycle(lifecycle, reason)

    def _set_lifecycle(self, lifecycle: Lifecycle, reason: str) -> None:
        if lifecycle != self.lifecycle:
            log.info("lifecycle %s -> %s: %s", self.lifecycle, lifecycle, reason)
        self.lifecycle = lifecycle
        self.lifecycle_reason = reason

    # --- changes between ticks -------------------------------------------------------------

    def _apply_requests(self) -> None:
        with self._lock:
            changes, self._pending = self._pending, []
            rearm, self._rearm = self._rearm, False
            described, self._described = self._described, []
            self._requests = False
            for change in changes:
                change.applied = True
        if described:
            self._describe(described[-1])
        if rearm:
            self._law.reset()
            if self._applied is not None:  # a re-arm is a fresh start: the gains' own values
                self._law.configure(self.gains, q_desired=self._law.q_desired)
                self._applied = None
            self._last_effort = [0.0] * self.gains.n
            self._law_stepped = False
            log.info("re-armed from K0 = 0, u0 = 0")
        for change in changes:
            if isinstance(change.value, Gains):
                # Keep holding what the law holds; a new q_desired is moved to. (With no
                # posture held yet, configure takes the gains' q_desired as it is.)
                value = change.value
                immediate = change.immediate or not self._law_stepped
                held = self._law.q_desired
                if immediate:
                    self._applied = None
                    self._law.configure(value, q_desired=held)
                else:
                    applied = [list(v) for v in self._law.joint_gains()]
                    self._law.configure(value, q_desired=held, joint_gains=applied)
                    self._applied = applied
                self.gains = value
                target = value.q_desired
                if target is None:
                    self._posture_goal = None  # keep holding the posture as it is
                elif held is not None:
                    self._walk_to(target, filtered=not immediate)
            else:
                self._set_limits(change.value)
            self._awaiting.append(change)

    def _describe(self, found: RobotDescription | str | None) -> None:
        """Check what the robot side says it is (docs/controller.md "The robot's description").

        The first description that fits is the one this controller runs on: another one (its
        URDF's sha256 differs) faults an active controller and keeps it from activating, as
        does one that stops fitting or stops being valid; ``None`` (no robot side answers the
        key: one predating it) keeps the contract's 7 joints. The first one sizes the gains'
        one-value vectors to its n and, while no limits were set (revision 0), puts the arm's
        own limits in force, as the robot side does at its start."""
        d = self.description
        if isinstance(found, RobotDescription):
            n = self.gains.n
            if d is not None and found.urdf_sha256 != d.urdf_sha256:
                unfit: str | None = (
                    f"robot description changed from {d.model} (sha256 {d.urdf_sha256[:12]}) "
                    f"to {found.model} ({found.urdf_sha256[:12]}): restart the controller to "
                    "run the new arm"
                )
            elif d is not None:
                unfit = None
            elif n not in (1, found.n):
                unfit = f"robot {found.model} has n={found.n} joints; the gains are for {n}"
            else:
                unfit = self._adopt(found)
        elif isinstance(found, str):
            unfit = f"robot description invalid: {found}"[:200]
        elif d is not None:  # no answer: one query lost (not a change)
            unfit = self._unfit
        elif self._n != len(self._arm_caps):  # only the contract's 7-joint arm runs undescribed
            unfit = f"no robot description answered: gains for {self._n} joints need one"
        else:  # no answer: a robot side predating the key (or its first query lost)
            unfit = None
        if unfit is not None and unfit != self._unfit:
            log.warning("%s", unfit)
        self._unfit = unfit
        if unfit is not None and self.lifecycle == "active":
            self._fault(unfit)
        elif unfit is not None:
            self._set_lifecycle(self.lifecycle, unfit)

    def _adopt(self, found: RobotDescription) -> str | None:
        """Run on ``found`` (the first description that answers): why not, or None."""
        gains = found.fit_gains(self.gains)
        if isinstance(gains, ValidationError):
            return f"the gains do not fit robot {found.model}: {describe(gains)}"[:200]
        if (unstable := self.unstable(gains, description=found)) is not None:
            return f"the gains would be unstable on robot {found.model}: {unstable[1]}"[:200]
        limits = self.limits
        if limits.revision == 0:  # never set: the arm's own, as the robot side starts with
            limits = found.limits(
                command_timeout_s=limits.command_timeout_s,
                state_timeout_s=limits.state_timeout_s,
            )
        elif (refused := found.check_limits(limits)) is not None:
            return f"the limits do not fit robot {found.model}: {describe(refused)}"[:200]
        self.description = found
        self._arm_caps = found.effort_max
        if gains is not self.gains:
            self.gains = gains
            self._law.configure(gains, q_desired=self._law.q_desired)
            self._n = gains.n
            self._last_effort = [0.0] * gains.n
        self._set_limits(limits)
        log.info("robot description: %s, %d joints", found.model, found.n)
        return None

    def unstable(
        self,
        gains: Gains,
        start: tuple[Sequence[float], Sequence[float]] | None = None,
        description: RobotDescription | None = None,
    ) -> tuple[str, str] | None:
        """The stability guard (schemas.stability) at this period with the arm's inertias:
        the description's, else Baxter's figures for 7 joints; an arm of another n without a
        description waits for it (``_adopt`` checks then)."""
        d = description or self.description
        if d is not None and d.inertia_min is not None:
            return damping_refusal(
                gains.eta, gains.k_max, self.period_s, start, d.inertia_min, d.joint_names
            )
        if gains.n == len(JOINT_INERTIA_MIN):
            return damping_refusal(gains.eta, gains.k_max, self.period_s, start)
        return None

    def limits_refusal(self, limits: SafetyLimits) -> ValidationError | None:
        """Why ``limits`` cannot run on this robot: its description's caps and range, or
        before it answers the gains' joint count. Any thread."""
        d = self.description
        if d is not None:
            return d.check_limits(limits)
        # Before the description: the gains' n only. The caps are checked when it comes (limits
        # beyond the arm keep the controller from activating), and until then torque is
        # clamped to the contract's arm's caps (_set_limits) in case it predates the key.
        if limits.n != self._n:
            return invalid("SafetyLimits", ("effort_max",), limits.effort_max,
                           f"{limits.n} values per limit, the gains are for {self._n} joints")  # fmt: skip
        return None

    def _set_limits(self, limits: SafetyLimits) -> None:
        self.limits = limits
        # Every side refuses limits above the arm's caps (RobotDescription.check_limits);
        # min() keeps that true here even for a model built without validation.
        self._caps = tuple(
            min(m, arm) for m, arm in zip(limits.effort_max, self._arm_caps, strict=True)
        )
        self._rates = tuple(min(m, EFFORT_RATE_HARD_CAP) for m in limits.effort_rate_max)
        self._timeout_ns = int(limits.state_timeout_s * 1e9)

    def submit_gains(self, gains: Gains) -> Change | ErrorReply:
        """Queue new gains for the next tick (revision = current + 1), or refuse them: a stale
        ``expected_revision``, or damping that would be unstable at this period.

        Gains sets are served one at a time, so the revision checked here cannot move before
        the loop applies or the caller withdraws the change.
        """
        current = self.gains.revision
        if gains.expected_revision is not None and gains.expected_revision != current:
            detail = (
                f"expected_revision {gains.expected_revision} but the current revision is {current}"
            )
            self._rejects.reject("revision_conflict", detail)
            return ErrorReply(error="revision_conflict", detail=detail, side="controller")
        d = self.description
        fitted = d.fit_gains(gains) if d is not None else _for_joints(gains, self.gains.n)
        if isinstance(fitted, ValidationError):
            self._rejects.reject("validation", describe(fitted))
            return ErrorReply(
                error="validation",
                detail=describe(fitted),
                side="controller",
                violations=list(violations_of(fitted)),
            )
        gains = fitted
        # A smoothed change moves eta and K_max from the values in force: check that path.
        smoothed = not gains.immediate and self._law_stepped
        _, _, eta, _, k_max = self._law.joint_gains()
        refusal = self.unstable(gains, (eta, k_max) if smoothed else None)
        if refusal is not None:
            field, detail = refusal
            self._rejects.reject("unstable", detail)
            return ErrorReply(error="unstable", detail=detail, side="controller", field=field)
        value = gains.model_copy(
            update={"revision": current + 1, "expected_revision": None, "immediate": False}
        )
        return self._submit(Change(value, immediate=gains.immediate))

    def submit_description(self, found: RobotDescription | str | None) -> None:
        """Hand the loop what the robot's description key answered: the description, why it
        was refused (a string), or None (nothing answered). Any thread."""
        with self._lock:
            self._described[:] = [found]  # only the newest answer matters
            self._requests = True

    def submit_limits(self, limits: SafetyLimits) -> Change | ErrorReply:
        """Queue new limits for the next tick (the revision is the one proposed in them), or
        refuse limits this robot cannot run (``limits_refusal``)."""
        refused = self.limits_refusal(limits)
        if refused is not None:
            self._rejects.reject("validation", describe(refused))
            return ErrorReply(
                error="validation",
                detail=describe(refused),
                side="controller",
                violations=list(violations_of(refused)),
            )
        return self._submit(Change(limits))

    def _submit(self, change: Change) -> Change:
        with self._lock:
            self._pending.append(change)
            self._requests = True
        return change

    def withdraw(self, change: Change) -> bool:
        """Take back a change the loop has not applied yet; False if it already applied it."""
        with self._lock:
            if change.applied:
                return False
            self._pending.remove(change)
            return True

    def count_unseen(self, item: JointState | Rejected, now_ns: int) -> None:
        """Count a bad input the loop never took (a newer one replaced it in the mailbox) by
        its reason, as the loop would have: rejected by the decoder, or stale. It does not
        count towards ``fault_after`` (only the loop sees inputs in order). Any thread."""
        if isinstance(item, Rejected):
            self._rejects.reject(item.reason, item.detail)
        elif now_ns - item.stamp_ns > self._timeout_ns:
            age_ms = (now_ns - item.stamp_ns) / 1e6
            self._rejects.reject("stale", f"state seq {item.seq} is {age_ms:.1f} ms old (unseen)")

    def engage(self, reason: str, source: str) -> None:
        """Latch the e-stop: from now on no tick commands (checked again before publishing)."""
        with self._lock:
            self.estop_reason, self.estop_source = reason, source
            self.estop_engaged = True

    def reset_estop(self, reason: str, source: str) -> bool:
        """Release a latched e-stop and re-arm from K⁰, u⁰; a reset when not engaged is a
        no-op (False), so a periodic 'not engaged' sample never wipes what the law learned."""
        with self._lock:
            if not self.estop_engaged:
                return False
            self._rearm = True
            self._requests = True
            self.estop_reason, self.estop_source = reason, source
            self.estop_engaged = False  # last: the loop reads this flag before the requests
        return True


BAXTER_NAMES: Final = (joint_names("left"), joint_names("right"))
"""The joints of the contract's arm: a robot side predating the description key is one."""


def _for_joints(gains: Gains, n: int) -> Gains | ValidationError:
    try:
        return gains.for_joints(n)
    except ValidationError as exc:
        return exc
