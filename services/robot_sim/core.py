"""The simulated robot side, without any transport: physics, partner, Baxter's own rules.

``ArmSim.step(command)`` advances the simulation by one control period (1 ms at the default
``rate_hz`` 1000). ``command`` is n joint torques (Nm; Baxter's seven S0..W2) for this period,
or None when no fresh command arrived. The physics steps at most 1 ms at a time: a longer period (a control
rate below 1 kHz) is several physics steps with the command held, as a motor driver holds it,
while steps 2-5 below (the robot's own channels, the partner) run on every physics step. Per
control period:

1. Mode. A fresh command puts the sim in ``torque`` mode (unless the e-stop is latched). No
   fresh command for ``command_timeout_s`` (counted in periods: the timeout-th consecutive
   period without one) trips the watchdog into ``safe`` mode; until then the last command is held,
   as Baxter holds its last torque command. The e-stop latches ``estop`` mode at once.
2. Command channel. ``torque``: the command. ``safe``/``estop``: a hold of the posture
   latched on entry, tau = Kp (q_hold - q) - Kd q_dot, Kd critically damping each joint's
   inertia at q_hold (plus the gravity torque when the gravity channel is off, as Baxter's
   position hold does). Then joint-limit handling: past position_min/max the part of the
   command pushing further out is dropped and a spring-damper (the hold gains) pushes back;
   above velocity_max a brake -Kv (|q_dot| - v_max) acts. Then the rate limit: the channel's
   torque changes by at most SafetyLimits.effort_rate_max x dt per physics step, whatever the
   mode (so a mode switch does not step the motors either). Then saturation to
   SafetyLimits.effort_max (never above the model's effort caps: Baxter 50 Nm S0-E1, 15 Nm W0-W2).
3. Gravity channel (on by default, like Baxter's built-in compensation): the model's holding
   torque g(q) at the measured q, added after the saturation. It is not capped by
   effort_max: on the real arm this channel is the robot's own (KDL gravity model plus the
   S1 gravity-offload spring, whose load the 50 Nm S1 motor limit does not see), and g at S1
   reaches ~50 Nm at the neutral pose, ~57 Nm arm straight out, so capping it would drop
   the arm. The controller can never reach it: its torques go through step 2's cap.
4. Applied motor torque = command channel + gravity channel. This is ``effort``, the measured
   torque reported in JointState. Not included: the joints' own viscous damping (0.7 Nm
   s/rad, the figures' value, applied too), the hard joint-stop reactions, the partner's and
   perturbations' forces.
5. Partner and perturbation forces, then one ``stepSimulation``.

``effects`` (services/robot_sim/nonideal.py) makes the arm non-ideal: friction, rotor inertia,
a torque-loop lag on the motor torque (command + gravity channels), encoder quantisation and
velocity noise and a delay on what is published (``measured``), a command delay, a perturbed
gravity model, and the partner with a body. None (the default) is the ideal arm, unchanged.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
import pybullet as pb

from bioimp.arm import DT, ArmHandle, connect
from bioimp.arm.bullet import load_model
from bioimp.arm.models import ArmModel, figures_model
from bioimp.arm.models import model as arm_model
from schemas.messages import SafetyLimits, ScenarioName
from schemas.robot import EFFORT_RATE_HARD_CAP, JOINT_SUFFIXES
from services.robot_sim.nonideal import NonIdeal
from services.robot_sim.scenarios import Disturbance, PartnerSample, Scenario, make_scenario

Mode = Literal["torque", "safe", "estop"]

HOLD_STIFFNESS: Final = np.array([1000.0, 1000.0, 800.0, 800.0, 250.0, 250.0, 15.0])
"""Nm/rad, safe-mode hold and joint-limit wall stiffness: a position hold that keeps the arm
within 0.05 rad of where it was when the controller went silent, against a sawing partner
still pulling 85 N mid-stroke (E1 and W1 need ~10 Nm each to hold the saw) and while stopping
a stroke's ~1 rad/s, inside the torque caps. With 150 / 40 Nm/rad on E1 / W1 the same kill
let them drift 0.10 / 0.08 rad, with 400 / 150 up to 0.046 rad, with these 0.021-0.031 rad
(the arm keeps moving at up to ~1 rad/s through the 20 ms timeout before the hold starts).
Critically damped; at 1 kHz even the wrist's omega dt stays under 0.07. Baxter's arms only:
other arms get ``hold_stiffness``'s rule."""
HOLD_ERROR_RAD: Final = 0.05
"""Other arms: the hold spring reaches the joint's effort cap 0.05 rad from the hold..."""
HOLD_OMEGA_DT_MAX: Final = 0.07
"""...unless that makes sqrt(K / M_ii) dt exceed 0.07 (Baxter's wrist's) at the default posture."""
HOLD_DAMPING_RATIO: Final = 1.0
BRAKE_TIME_S: Final = 0.01
"""Overspeed brake: Kv = M_ii / BRAKE_TIME_S removes an overspeed in about 10 ms."""
RATE_MIN_HZ: Final = 50.0
RATE_MAX_HZ: Final = 5000.0


@dataclass(frozen=True, slots=True)
class Perturbing:
    link: str
    force: np.ndarray
    torque: np.ndarray
    until_step: int


def is_baxter(model: ArmModel) -> bool:
    """Baxter arms: joints {left,right}_s0..w2, seven per arm."""
    return model.n % 7 == 0 and all(
        name.split("_", 1)[0] in ("left", "right") and name.endswith("_" + JOINT_SUFFIXES[i % 7])
        for i, name in enumerate(model.joints)
    )


def hold_stiffness(model: ArmModel, inertia: np.ndarray, dt: float) -> np.ndarray:
    """Nm/rad per joint, the safe-mode hold and joint-limit wall: Baxter's table per arm, for
    other arms effort_max / HOLD_ERROR_RAD capped at M_ii (HOLD_OMEGA_DT_MAX / dt)^2."""
    if is_baxter(model):
        return np.tile(HOLD_STIFFNESS, model.n // 7)
    return np.minimum(
        np.array(model.effort_max) / HOLD_ERROR_RAD, inertia * (HOLD_OMEGA_DT_MAX / dt) ** 2
    )


class ArmSim:
    """One simulated arm with its partner: Baxter's left (the figures, the default) or any
    ``bioimp.arm.models`` model. Not thread-safe: callers serialise.

    A model other than ``baxter-left`` runs the ``none`` or ``disturbance`` scenario (the
    partner gripping the link the last joint moves) on the ideal arm. ``limits`` default to
    the model's own (``RobotDescription.limits``); whatever they say, no torque passes the
    model's effort caps and no joint range is wider than the model's."""

    def __init__(
        self,
        scenario: ScenarioName | Scenario = "none",
        *,
        seed: int = 0,
        gravity_compensation: bool = True,
        limits: SafetyLimits | None = None,
        saw_frequency_hz: float = 0.5,
        start: Sequence[float] | None = None,
        gui: bool = False,
        rate_hz: float = 1000.0,
        effects: frozenset[str] = frozenset(),
        model: str | ArmModel = "baxter-left",
        client: int | None = None,
    ) -> None:
        if not RATE_MIN_HZ <= rate_hz <= RATE_MAX_HZ:
            raise ValueError(f"rate {rate_hz} Hz must be within {RATE_MIN_HZ}-{RATE_MAX_HZ} Hz")
        self.period_s = 1.0 / rate_hz
        """s, one control period: one state published, one command taken."""
        self.substeps = max(1, math.ceil(self.period_s / DT - 1e-9))
        self.dt = self.period_s / self.substeps
        """s, one physics step (at most 1 ms)."""
        self.effects = frozenset(effects)
        self.scenario = (
            scenario
            if isinstance(scenario, Scenario)
            else make_scenario(
                scenario, seed, saw_frequency_hz, self.dt, body="partner" in self.effects
            )
        )
        if self.scenario.dt != self.dt:
            raise ValueError(f"the scenario steps {self.scenario.dt} s, the physics {self.dt} s")
        self.nonideal = (
            NonIdeal(self.effects, seed, self.dt, self.scenario.tool) if effects else None
        )
        point_masses = getattr(self.scenario, "point_masses", ())
        variant = None if self.nonideal is None else self.nonideal.arm_variant(point_masses)
        self._figures = model == "baxter-left"
        """Baxter left from the project's figures: the paper's arm, with scenarios and limits."""
        if self._figures:
            self.model = figures_model(self.scenario.tool, variant)
            start = self.scenario.start_pose if start is None else start
        else:
            self.model = arm_model(model) if isinstance(model, str) else model
            if self.scenario.name == "sawing" or self.nonideal is not None:
                raise ValueError(
                    f"model {self.model.name}: the sawing scenario and the effects are built "
                    "on Baxter left's geometry (model baxter-left); other arms run scenario "
                    "none or disturbance, no effects"
                )
            start = self.model.default_posture if start is None else start
        self.n = self.model.n
        self._owns_client = client is None
        """False when the arm is one of several in a world (``Arms``), which steps it."""
        self.client = connect(gui=gui, dt=self.dt) if client is None else client
        self.arm: ArmHandle = load_model(self.client, self.model, start)
        self._model_client: int | None = None
        self._model = self.arm
        """The robot side's own model for its gravity channel (the plant's own when ideal)."""
        if self.nonideal is not None:
            self._model_client = connect(dt=self.dt)
            self._model = load_model(
                self._model_client,
                figures_model(self.scenario.tool, self.nonideal.gravity_variant()),
                start,
            )
        if isinstance(self.scenario, Disturbance) and not self._figures:
            gripped = next(name for name, i in self.arm.links.items() if i == self.arm.joints[-1])
            self.scenario.grip(gripped, mirrored=self.model.joints[-1].startswith("right_"))
        self.scenario.setup(self.arm)
        self.gravity_compensation = gravity_compensation
        inertia = np.diag(self.arm.mass_matrix(start))
        self._hold_stiffness = hold_stiffness(self.model, inertia, self.dt)
        self.set_limits(limits or self.model.description(gravity_compensation).limits())
        self.steps = 0
        """Control periods simulated (the published states' seq)."""
        self.physics_steps = 0
        self.mode: Mode = "safe"
        self.estop_reason = ""
        self.estop_source = ""
        self.missed_commands = 0
        self.watchdog_trips = 0
        self.limit_ticks = {"position": 0, "velocity": 0}
        self.perturbation: Perturbing | None = None
        self.partner = PartnerSample("idle", np.zeros(3), np.zeros(3), "")
        self._since_command = 0
        self._last_command = np.zeros(self.n)
        self._channel = np.zeros(self.n)
        """The command channel's torque on the last physics step: the rate limit's reference."""
        self._brake_gain = inertia / BRAKE_TIME_S
        self.q, self.qd = self.arm.state()
        self._hold(self.q)
        self.effort = self._gravity(self.q)
        if self.nonideal is not None:
            self.nonideal.start_motor(self.effort)
        self.measured = self._measure()
        """(q, q_dot, effort) as the robot publishes them: the true state when ideal."""

    # --- inputs -------------------------------------------------------------------------

    @property
    def sim_time(self) -> float:
        return self.steps * self.period_s

    @property
    def estop_engaged(self) -> bool:
        return self.mode == "estop"

    @property
    def timeout_ticks(self) -> int:
        return max(1, math.ceil(self.limits.command_timeout_s / self.period_s - 1e-9))

    def set_limits(self, limits: SafetyLimits) -> None:
        """Put ``limits`` (n values each: the robot side checked them against the model's
        description) in force; min/max with the model's own caps keeps a model built without
        validation safe too."""
        m = self.model
        if limits.n != self.n:
            raise ValueError(f"limits for {limits.n} joints, model {m.name} has {self.n}")
        self.limits = limits
        self._position_min = np.maximum(np.array(limits.position_min), m.position_min)
        self._position_max = np.minimum(np.array(limits.position_max), m.position_max)
        self._velocity_max = np.minimum(np.array(limits.velocity_max), m.velocity_max)
        self._effort_cap = np.minimum(np.array(limits.effort_max), m.effort_max)
        self._effort_step = (
            np.minimum(np.array(limits.effort_rate_max), EFFORT_RATE_HARD_CAP) * self.dt
        )

    def engage_estop(self, reason: str = "", source: str = "") -> None:
        if self.mode != "estop":
            if self.mode == "torque":
                self._hold(self.q)
            self.mode = "estop"
        self.estop_reason, self.estop_source = reason, source

    def reset_estop(self) -> None:
        """Unlatch: the arm stays in safe hold until fresh commands arrive."""
        if self.mode == "estop":
            self.mode = "safe"
            self._since_command = 0
        self.estop_reason = self.estop_source = ""

    def perturb(
        self, link: str, force: Sequence[float], torque: Sequence[float], duration_s: float
    ) -> bool:
        """A world-frame wrench at ``link``'s origin for ``duration_s`` of sim time."""
        if link not in self.arm.links or self.arm.links[link] < 0:
            return False
        steps = max(1, round(duration_s / self.dt))
        self.perturbation = Perturbing(
            link, np.asarray(force, float), np.asarray(torque, float), self.physics_steps + steps
        )
        return True

    @property
    def perturbation_active(self) -> bool:
        p = self.perturbation
        return p is not None and self.physics_steps < p.until_step

    # --- the tick -----------------------------------------------------------------------

    def step(self, command: Sequence[float] | np.ndarray | None) -> None:
        self.take(command)
        for _ in range(self.substeps):
            self.push()
            pb.stepSimulation(physicsClientId=self.client)
            self.pull()
        self.finish()

    # One control period in four parts, so that ``Arms`` steps several arms' world once.

    def take(self, command: Sequence[float] | np.ndarray | None) -> None:
        """The period's command (None: none arrived) and so its mode."""
        self._take(self._accept(command))

    def push(self) -> None:
        """Before one physics step: this arm's torques, the partner's and perturbations' forces."""
        applied = self._command_channel() + self._gravity(self.q)
        passive = self.arm.passive_torques(self.qd)
        real = self.nonideal
        if real is not None:
            applied = real.motor(applied)
            passive = passive + real.friction_torques(self.qd)
        self.arm.apply_torques(applied + passive)
        self.partner = self.scenario.apply(self.physics_steps, self.arm)
        self._apply_perturbation()
        self.effort = applied

    def pull(self) -> None:
        """After one physics step: the new joint state."""
        self.physics_steps += 1
        self.q, self.qd = self.arm.state()

    def finish(self) -> None:
        """The period's end: one more step, the published measurement."""
        self.steps += 1
        self.measured = self._measure()

    def _measure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.nonideal is None:
            return self.q, self.qd, self.effort
        return self.nonideal.measure(self.q, self.qd, self.effort)

    def _accept(self, command: Sequence[float] | np.ndarray | None) -> np.ndarray | None:
        """The command as an array, or None if missing (malformed ones count as missing)."""
        if command is None:
            return None
        array = np.asarray(command, dtype=float)
        if array.shape != (self.n,) or not np.all(np.isfinite(array)):
            return None
        return array

    def _take(self, command: np.ndarray | None) -> None:
        """The mode for this period: a fresh command, or one more period without one."""
        if command is not None:
            self._since_command = 0
            if self.nonideal is not None:  # the command line's delay: an older one arrives now
                delayed = self.nonideal.delayed_command(command)
                command = self._last_command if delayed is None else delayed
            self._last_command = command
            if self.mode == "safe":
                self.mode = "torque"
        else:
            self.missed_commands += 1
            self._since_command += 1
            if self.mode == "torque" and self._since_command >= self.timeout_ticks:
                self.watchdog_trips += 1
                self.mode = "safe"
                self._hold(self.q)

    def _command_channel(self) -> np.ndarray:
        """This physics step's command-channel torque, limits handled and saturated."""
        if self.mode == "torque":
            tau = self._last_command.copy()
        else:
            tau = self._hold_stiffness * (self._q_hold - self.q) - self._hold_damping * self.qd
            if not self.gravity_compensation:
                tau += self._model.gravity_torques(self.q)
        tau = self._joint_limits(tau)
        last = self._channel
        tau = np.clip(tau, last - self._effort_step, last + self._effort_step)
        self._channel = np.clip(tau, -self._effort_cap, self._effort_cap)
        return self._channel

    def _hold(self, q: np.ndarray) -> None:
        self._q_hold = np.clip(q, self._position_min, self._position_max)
        inertia = np.diag(self.arm.mass_matrix(self._q_hold))
        self._hold_damping = 2.0 * HOLD_DAMPING_RATIO * np.sqrt(self._hold_stiffness * inertia)

    def _joint_limits(self, tau: np.ndarray) -> np.ndarray:
        low = self.q < self._position_min
        high = self.q > self._position_max
        if low.any() or high.any():
            self.limit_ticks["position"] += 1
            tau = np.where(low, np.maximum(tau, 0.0), tau)
            tau = np.where(high, np.minimum(tau, 0.0), tau)
            target = np.clip(self.q, self._position_min, self._position_max)
            wall = self._hold_stiffness * (target - self.q) - self._hold_damping * self.qd
            tau = np.where(low | high, tau + wall, tau)
        over = np.abs(self.qd) - self._velocity_max
        if (over > 0).any():
            self.limit_ticks["velocity"] += 1
            tau = tau - np.where(over > 0, self._brake_gain * over * np.sign(self.qd), 0.0)
        return tau

    def _gravity(self, q: np.ndarray) -> np.ndarray:
        if not self.gravity_compensation:
            return np.zeros(self.n)
        return self._model.gravity_torques(q)

    def _apply_perturbation(self) -> None:
        p = self.perturbation
        if p is None:
            return
        if self.physics_steps >= p.until_step:
            self.perturbation = None
            return
        position, _ = self.arm.link_pose(p.link)
        self.arm.apply_force(p.link, p.force, position)
        if np.any(p.torque):
            self.arm.apply_torque(p.link, p.torque)

    def close(self) -> None:
        for client in (self.client if self._owns_client else None, self._model_client):
            if client is not None:
                with contextlib.suppress(pb.error):
                    pb.disconnect(physicsClientId=client)


class Arms:
    """Several arms in one pybullet world (one client), each an ``ArmSim`` of its own (mode,
    watchdog, limits, e-stop, partner), one physics step per period for all: Baxter's two
    arms under two robot ids. Both URDFs hang from the same torso, which is fixed, and the
    arms have no collision shapes, so one arm's motion does not load the other, as on Baxter.
    The sawing scenario and the effects need one baxter-left (``ArmSim``)."""

    def __init__(
        self,
        models: Sequence[str],
        scenario: ScenarioName = "none",
        *,
        seed: int = 0,
        gravity_compensation: bool = True,
        gui: bool = False,
        rate_hz: float = 1000.0,
    ) -> None:
        if not models or len(set(models)) != len(models):
            raise ValueError(f"arms {list(models)}: one or more, each once")
        if scenario == "sawing":
            raise ValueError("several arms run scenario none or disturbance (sawing: one arm)")

        def arm(name: str, client: int | None) -> ArmSim:
            return ArmSim(
                scenario, seed=seed, gravity_compensation=gravity_compensation, gui=gui,
                rate_hz=rate_hz, model=name, client=client,
            )  # fmt: skip

        first = arm(models[0], None)
        self.sims: tuple[ArmSim, ...] = (first,)
        try:
            for name in models[1:]:
                self.sims += (arm(name, first.client),)
        except Exception:
            first.close()
            raise
        self.client = first.client
        self.substeps = first.substeps
        self.period_s = first.period_s

    def step(self, commands: Sequence[Sequence[float] | np.ndarray | None]) -> None:
        """One control period: ``commands[i]`` is arm i's (None: none arrived)."""
        sims = self.sims
        for sim, command in zip(sims, commands, strict=True):
            sim.take(command)
        for _ in range(self.substeps):
            for sim in sims:
                sim.push()
            pb.stepSimulation(physicsClientId=self.client)
            for sim in sims:
                sim.pull()
        for sim in sims:
            sim.finish()

    def close(self) -> None:
        for sim in reversed(self.sims):  # the first owns the world
            sim.close()
