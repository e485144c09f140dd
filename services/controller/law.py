"""The biomimetic impedance-adaptation law of the paper (Algorithm 1, eqs. 2-18), per tick.

A pure object: no I/O, no clock, no transport. The runner owns timing and the safe fallback.
Per joint i and tick t, in the algorithm's order:

    e = q0 - q,  e_dot = qd0 - q_dot                       (4)
    eps = pi (e + delta e_dot)                              (8)
    gamma = a / (1 + b |eps|)                               (16)
    u <- u + alpha eps - exp(-|eps|) u                      (15)
    K <- clamp(K + beta |eps| - gamma, K_min, K_max)        (17, 18)
    D = eta sqrt(K)
    tau = u + K e + D e_dot                                 (2, 3)

with K^0 = 0 and u^0 = 0. The first tick therefore already clamps K into [K_min, K_max].

The paper's increments are per 1 ms tick (``PAPER_PERIOD_S``); ``step`` takes the tick's period
T and keeps the law's continuous-time behaviour at any rate (r = T / 1 ms, docs/controller.md
"The law at any rate"): K's increment scales with r, and (15), which is the exact 1 ms step of
du/dt = -lambda u + lambda u* with c = 1 - exp(-|eps|) = exp(-lambda 1 ms) and u* =
alpha eps / (1 - c), is stepped exactly over T:

    u <- c^r u + alpha eps (1 - c^r) / (1 - c)
    K <- clamp(K + r (beta |eps| - gamma), K_min, K_max)

At r == 1 the literal (15) and (17) run, so the paper's period is bit-identical to Algorithm 1.

With an energy tank in the gains (``Gains.tank``, off in the presets) the step also keeps the
tank's account (docs/controller.md "Energy tank"): into it the damping's dissipation
T sum D_prev e_dot^2 (the damping in force over the period that just ended), stiffness
released 1/2 sum max(-dK, 0) e^2 and feedforward power taken T sum max(-u q_dot, 0); out of
it stiffening 1/2 sum max(dK, 0) e^2 and feedforward power injected T sum max(u q_dot, 0).
When paying would take it below its floor, the rises of K (beyond K_min, which is always
reached) and the injecting joints' u are scaled by one factor s in [0, 1) so that it ends at
the floor exactly: K rises only as far as the tank pays, decreases are always taken. The
tank-off path is the loop above, untouched.

Seven joints are too few for numpy to pay off (each ufunc call costs more than the whole
scalar loop), so the step is a single pass over plain floats; ``bioimp bench law`` measures it
against a literal transcription.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

from schemas.messages import AdaptationState, Gains, Tank

PAPER_PERIOD_S: Final = 0.001
"""s, the period the paper's gains are defined at (its 1 kHz tick)."""


@dataclass(slots=True)
class LawOutput:
    """Everything AdaptationState carries for one tick (lists of seven floats). Treat it as
    read-only: not frozen, which would cost ~1 us a tick (docs/controller.md "One tick")."""

    error: list[float]
    error_rate: list[float]
    sliding_error: list[float]
    gamma: list[float]
    feedforward: list[float]
    stiffness: list[float]
    damping: list[float]
    torque: list[float]
    q_desired: list[float]
    period_s: float
    tank_level_j: float | None = None
    tank_inflow_j: float | None = None
    tank_outflow_j: float | None = None

    def message(
        self, *, seq: int, stamp_ns: int, state_seq: int, torque: list[float]
    ) -> AdaptationState:
        """This tick as an AdaptationState, with the torque actually commanded (saturated)."""
        return AdaptationState(
            seq=seq,
            stamp_ns=stamp_ns,
            state_seq=state_seq,
            error=self.error,
            error_rate=self.error_rate,
            sliding_error=self.sliding_error,
            gamma=self.gamma,
            feedforward=self.feedforward,
            stiffness=self.stiffness,
            damping=self.damping,
            torque=torque,
            q_desired=self.q_desired,
            period_s=self.period_s,
            tank_level_j=self.tank_level_j,
            tank_inflow_j=self.tank_inflow_j,
            tank_outflow_j=self.tank_outflow_j,
        )


class BiomimeticLaw:
    """Algorithm 1 with swappable gains. Not thread-safe: the runner serialises calls."""

    __slots__ = (
        "_gains",
        "_params",
        "_scalars",
        "_q0",
        "_stiffness",
        "_feedforward",
        "_tank",
        "_level",
        "_damping",
        "limited",
    )

    def __init__(self, gains: Gains, q_desired: Sequence[float] | None = None) -> None:
        self._stiffness: list[float] = []  # sized to the gains' n by configure
        self._feedforward: list[float] = []
        self._q0: list[float] | None = None
        self._tank: Tank | None = None
        self._level = 0.0
        self._damping: list[float] = []
        """The damping of the last step (the tank's inflow is what it dissipated)."""
        self.limited = False
        """The last step's tank could not pay in full: K's rise or u's injection was cut."""
        self.configure(gains, q_desired)

    @property
    def gains(self) -> Gains:
        return self._gains

    @property
    def q_desired(self) -> list[float] | None:
        """The posture held; None until latched when the gains leave it unset."""
        return None if self._q0 is None else list(self._q0)

    @property
    def stiffness(self) -> list[float]:
        return list(self._stiffness)

    @property
    def feedforward(self) -> list[float]:
        return list(self._feedforward)

    @property
    def tank_level_j(self) -> float | None:
        """The energy tank's level, J; None without a tank."""
        return None if self._tank is None else self._level

    @property
    def tank_depleted(self) -> bool:
        """The tank is at its floor (or could not pay the last step in full)."""
        tank = self._tank
        return tank is not None and (self.limited or self._level <= tank.floor_j)

    def configure(
        self,
        gains: Gains,
        q_desired: Sequence[float] | None = None,
        joint_gains: Sequence[Sequence[float]] | None = None,
    ) -> None:
        """Swap gains between two steps, keeping K and u (K clamped into the new range).

        ``q_desired`` overrides ``gains.q_desired``; if both are None the posture latched
        earlier (or at the next ``latch``) is kept. ``joint_gains`` (alpha, beta, eta, k_min,
        k_max) replaces the gains' own per-joint values (where the runner's smoothing filter
        starts from); K then stays as it is until the next step clamps it.
        """
        gains = gains.for_joints(gains.n)  # a one-value vector stands for every joint
        if len(self._stiffness) != gains.n:  # a new arm (before the first step): K0 = u0 = 0
            self._stiffness = [0.0] * gains.n
            self._feedforward = [0.0] * gains.n
            self._damping = [0.0] * gains.n
        target = q_desired if q_desired is not None else gains.q_desired
        self._gains = gains
        if joint_gains is None:
            self.set_joint_gains(gains.alpha, gains.beta, gains.eta, gains.k_min, gains.k_max)
        else:
            self.set_joint_gains(*joint_gains)
        self._scalars = (gains.pi, gains.delta, gains.a, gains.b)
        if target is not None:
            self._q0 = [float(x) for x in target]
        tank, self._tank = self._tank, gains.tank
        if gains.tank is not None and tank != gains.tank:
            # A tank switched on starts full (initial_j); a resized one keeps what fits.
            self._level = (
                gains.tank.initial_j
                if tank is None
                else min(max(self._level, 0.0), gains.tank.capacity_j)
            )
            self._damping = [
                eta * math.sqrt(k) for eta, k in zip(gains.eta, self._stiffness, strict=True)
            ]
        if joint_gains is None and any(k != 0.0 for k in self._stiffness):
            self._stiffness = [
                min(max(k, lo), hi)
                for k, lo, hi in zip(self._stiffness, gains.k_min, gains.k_max, strict=True)
            ]

    def set_joint_gains(
        self,
        alpha: Sequence[float],
        beta: Sequence[float],
        eta: Sequence[float],
        k_min: Sequence[float],
        k_max: Sequence[float],
    ) -> None:
        """Replace the per-joint gains alone, between two steps (the runner's smoothing filter
        moves them a little each tick). K is clamped into [k_min, k_max] at the next step."""
        self._params = tuple(
            zip(self._gains.qd_desired, alpha, beta, k_min, k_max, eta, strict=True)
        )

    def joint_gains(self) -> tuple[list[float], list[float], list[float], list[float], list[float]]:
        """The per-joint gains in force: (alpha, beta, eta, k_min, k_max)."""
        _, alpha, beta, k_min, k_max, eta = (list(v) for v in zip(*self._params, strict=True))
        return alpha, beta, eta, k_min, k_max

    def latch(self, posture: Sequence[float]) -> None:
        """Hold ``posture`` as q0 (used when the gains leave q_desired unset)."""
        self._q0 = [float(x) for x in posture]

    def reset(self) -> None:
        """Back to K^0 = 0, u^0 = 0; a posture latched from the robot is forgotten."""
        n = len(self._stiffness)
        self._stiffness = [0.0] * n
        self._feedforward = [0.0] * n
        self._damping = [0.0] * n
        self.limited = False
        if self._tank is not None:
            self._level = self._tank.initial_j
        if self._gains.q_desired is None:
            self._q0 = None

    def step(
        self,
        position: Sequence[float],
        velocity: Sequence[float],
        period_s: float = PAPER_PERIOD_S,
    ) -> LawOutput:
        """One control tick of ``period_s`` from the measured (q, q_dot). Raises if no posture
        is set. ``period_s`` must be > 0 (the runner clamps it)."""
        q0 = self._q0
        if q0 is None:
            raise RuntimeError("no desired posture: set gains.q_desired or call latch() first")
        if self._tank is not None:
            return self._step_tank(q0, position, velocity, period_s, self._tank)
        pi, delta, a, b = self._scalars
        r = period_s / PAPER_PERIOD_S
        paper = r == 1.0
        exp = math.exp
        expm1 = math.expm1
        log1p = math.log1p
        sqrt = math.sqrt
        error: list[float] = []
        error_rate: list[float] = []
        sliding: list[float] = []
        gamma_out: list[float] = []
        damping: list[float] = []
        torque: list[float] = []
        # Fresh lists replace the state instead of indexed writes: zip beats indexing.
        stiffness: list[float] = []
        feedforward: list[float] = []
        for (qd0, alpha, beta, k_min, k_max, eta), q0_i, q, qd, u, k in zip(
            self._params, q0, position, velocity, self._feedforward, self._stiffness, strict=True
        ):
            e = q0_i - q
            e_dot = qd0 - qd
            eps = pi * (e + delta * e_dot)
            abs_eps = eps if eps >= 0.0 else -eps
            gamma = a / (1.0 + b * abs_eps)
            if paper:
                u = u + alpha * eps - exp(-abs_eps) * u
                k = k + beta * abs_eps - gamma
            else:
                x = exp(-abs_eps)  # 1 - c: what one paper tick forgets
                if x == 1.0:  # c == 0: eps is 0 to double precision, u is forgotten at once
                    u = alpha * eps
                elif x == 0.0:  # c == 1 (|eps| > 745): nothing forgotten, r ticks of learning
                    u = u + r * alpha * eps
                else:
                    rl = r * log1p(-x)  # r ln c, accurate when c is near 0 or 1
                    u = exp(rl) * u - alpha * eps * expm1(rl) / x
                k = k + r * (beta * abs_eps - gamma)
            k = k_max if k > k_max else (k_min if k < k_min else k)
            d = eta * sqrt(k)
            feedforward.append(u)
            stiffness.append(k)
            error.append(e)
            error_rate.append(e_dot)
            sliding.append(eps)
            gamma_out.append(gamma)
            damping.append(d)
            torque.append(u + k * e + d * e_dot)
        self._feedforward = feedforward
        self._stiffness = stiffness
        return LawOutput(
            error=error,
            error_rate=error_rate,
            sliding_error=sliding,
            gamma=gamma_out,
            feedforward=list(feedforward),
            stiffness=list(stiffness),
            damping=damping,
            torque=torque,
            q_desired=list(q0),
            period_s=period_s,
        )

    def _step_tank(
        self,
        q0: list[float],
        position: Sequence[float],
        velocity: Sequence[float],
        period_s: float,
        tank: Tank,
    ) -> LawOutput:
        """``step`` with the energy tank: the same law per joint with the tank's account in
        the same pass; only if the tank cannot pay, a second pass cuts K's rises and u's
        injection and redoes D, tau and the account from the final values. A copy of step's
        loop rather than a flag in it: without a tank, step stays exactly Algorithm 1's
        operations (bit-identical to the oracle) and pays nothing for the tank."""
        pi, delta, a, b = self._scalars
        r = period_s / PAPER_PERIOD_S
        paper = r == 1.0
        exp, expm1, log1p, sqrt = math.exp, math.expm1, math.log1p, math.sqrt
        error: list[float] = []
        error_rate: list[float] = []
        sliding: list[float] = []
        gamma_out: list[float] = []
        feedforward: list[float] = []
        stiffness: list[float] = []
        damping: list[float] = []
        torque: list[float] = []
        inflow = 0.0  # passive: dissipation, released stiffness, feedforward power taken
        forced = 0.0  # stiffening up to K_min: always paid
        active = 0.0  # stiffening beyond K_min and feedforward injection: paid if it can
        for (qd0, alpha, beta, k_min, k_max, eta), q0_i, q, qd, u, k_old, d_old in zip(
            self._params,
            q0,
            position,
            velocity,
            self._feedforward,
            self._stiffness,
            self._damping,
            strict=True,
        ):
            e = q0_i - q
            e_dot = qd0 - qd
            eps = pi * (e + delta * e_dot)
            abs_eps = eps if eps >= 0.0 else -eps
            gamma = a / (1.0 + b * abs_eps)
            if paper:
                u = u + alpha * eps - exp(-abs_eps) * u
                k = k_old + beta * abs_eps - gamma
            else:
                x = exp(-abs_eps)
                if x == 1.0:
                    u = alpha * eps
                elif x == 0.0:
                    u = u + r * alpha * eps
                else:
                    rl = r * log1p(-x)
                    u = exp(rl) * u - alpha * eps * expm1(rl) / x
                k = k_old + r * (beta * abs_eps - gamma)
            k = k_max if k > k_max else (k_min if k < k_min else k)
            half_ee = 0.5 * e * e
            inflow += d_old * e_dot * e_dot * period_s
            if k <= k_old:
                inflow += (k_old - k) * half_ee
            elif k_old < k_min:
                forced += (k_min - k_old) * half_ee
                active += (k - k_min) * half_ee
            else:
                active += (k - k_old) * half_ee
            power = u * qd * period_s
            if power > 0.0:
                active += power
            else:
                inflow -= power
            d = eta * sqrt(k)
            error.append(e)
            error_rate.append(e_dot)
            sliding.append(eps)
            gamma_out.append(gamma)
            feedforward.append(u)
            stiffness.append(k)
            damping.append(d)
            torque.append(u + k * e + d * e_dot)
        outflow = forced + active
        self.limited = active > self._level + inflow - forced - tank.floor_j
        if self.limited:
            outflow = self._cut(
                tank, error, error_rate, feedforward, stiffness, damping, torque, velocity,
                period_s, inflow, forced, active,
            )  # fmt: skip
        level = self._level + inflow - outflow
        self._level = (
            tank.capacity_j if level > tank.capacity_j else (0.0 if level < 0.0 else level)
        )
        self._feedforward = feedforward
        self._stiffness = stiffness
        self._damping = damping
        return LawOutput(
            error=error,
            error_rate=error_rate,
            sliding_error=sliding,
            gamma=gamma_out,
            feedforward=list(feedforward),
            stiffness=list(stiffness),
            damping=damping,
            torque=torque,
            q_desired=list(q0),
            period_s=period_s,
            tank_level_j=self._level,
            tank_inflow_j=inflow,
            tank_outflow_j=outflow,
        )

    def _cut(
        self,
        tank: Tank,
        error: list[float],
        error_rate: list[float],
        feedforward: list[float],
        stiffness: list[float],
        damping: list[float],
        torque: list[float],
        velocity: Sequence[float],
        period_s: float,
        inflow: float,
        forced: float,
        active: float,
    ) -> float:
        """The tank cannot pay ``active`` in full: scale the rises of K beyond max(K_old,
        K_min) and the injecting joints' u by the share it can pay (in place), redo D and tau;
        returns the outflow. (The passive inflow is unchanged by the cut.)"""
        available = self._level + inflow - forced - tank.floor_j
        share = available / active if available > 0.0 else 0.0
        outflow = 0.0
        for i, (p, k_old) in enumerate(zip(self._params, self._stiffness, strict=True)):
            k, u, e = stiffness[i], feedforward[i], error[i]
            base = k_old if k_old > p[3] else p[3]
            if k > base:
                k = stiffness[i] = base + share * (k - base)
            if u * velocity[i] > 0.0:
                u = feedforward[i] = u * share
            if k > k_old:
                outflow += (k - k_old) * 0.5 * e * e
            power = u * velocity[i] * period_s
            if power > 0.0:
                outflow += power
            d = damping[i] = p[5] * math.sqrt(k)
            torque[i] = u + k * e + d * error_rate[i]
        return outflow
