"""The non-ideal arm: the actuator and sensor effects a real Baxter has and the ideal model lacks.

Each effect is switchable by name and drawn from its own seeded generator (never the partner's,
so switching one off changes nothing else). Sources and reasoning: docs/robot_sim.md, "The
non-ideal arm". With no effect on, ``ArmSim`` never builds this and behaves exactly as before.

friction       joint viscous + Coulomb friction (tanh over COULOMB_SPEED_RAD_S), on top of the
               figures' 0.7 Nm s/rad damping
rotor          reflected rotor inertia N^2 J_m per joint (a rotor disc in the URDF, exact)
lag            first-order torque loop (series-elastic actuators) on the motor torque
encoder        14-bit position quantisation and white velocity noise on the published state
delay          1-2 ms state delay and 0-1 ms command delay (1-3 ms in all)
gravity_model  the robot side's gravity compensation from a model whose link masses and COMs
               are perturbed by a few percent
partner        the partner with a body (services/robot_sim/partners.py): a hand impedance on
               an off-axis grasp (disturbance), a reacting sawyer and a guide with a slot
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from typing import Final

import numpy as np

from bioimp.arm import ARM_JOINTS, ModelVariant
from bioimp.arm.figures import LINKS
from bioimp.arm.tools import TOOL_BY_NAME
from schemas.robot import N_JOINTS

EFFECTS: Final = ("friction", "rotor", "lag", "encoder", "delay", "gravity_model", "partner")
ARM_EFFECTS: Final = EFFECTS[:-1]

COULOMB_NM: Final = np.array([1.0, 1.0, 0.6, 0.6, 0.25, 0.25, 0.25])
"""Nm, residual output-side Coulomb friction: ~2 % of the joints' 50 / 15 Nm caps (an SEA's
torque loop rejects most gearbox friction; what is left is of this order)."""
VISCOUS_NM_S: Final = np.array([0.8, 0.8, 0.5, 0.5, 0.2, 0.2, 0.2])
"""Nm s/rad, viscous friction on top of the figures' 0.7."""
FRICTION_SPREAD: Final = 0.25
"""Each joint's friction is x U(1 - 0.25, 1 + 0.25), per seed."""
COULOMB_SPEED_RAD_S: Final = 0.05
"""rad/s over which the Coulomb friction is smoothed (tanh): its slope f_c / 0.05 stays below
a fifth of 2 I / dt on the lightest joint (W2 with its rotor), so the explicit step is stable."""
ROTOR_INERTIA: Final = np.array([0.12, 0.12, 0.06, 0.06, 0.015, 0.015, 0.015])
"""kg m^2, reflected rotor inertia N^2 J_m: a ~1e-5 kg m^2 motor behind ~100:1 gearing on the
shoulder and elbow, ~1.5e-6 on the wrist; x U(0.75, 1.25) per joint and seed."""
ROTOR_SPREAD: Final = 0.25
LAG_S: Final = (0.008, 0.016)
"""s, the torque loop's first-order time constant per joint, U(8, 16) ms: a series-elastic
actuator's torque bandwidth of ~10-20 Hz."""
ENCODER_BITS: Final = 14
"""Position resolution 2 pi / 2^14 = 0.38 mrad."""
VELOCITY_NOISE_RAD_S: Final = 0.02
"""rad/s RMS, white: a 14-bit position differentiated and averaged over ~20 ms gives
0.38 mrad / 20 ms = 0.019 rad/s."""
STATE_DELAY_STEPS: Final = (1, 2)
COMMAND_DELAY_STEPS: Final = (0, 1)
"""Physics steps (1 ms) the published state lags the arm and a command lags its arrival,
each drawn per seed: 1-3 ms in all, on top of lockstep's one period."""
GRAVITY_MASS_SPREAD: Final = 0.04
"""The gravity model's link and tool masses are x U(0.96, 1.04) ..."""
GRAVITY_COM_SPREAD_M: Final = 0.005
"""... and their COMs moved by U(-5, 5) mm per axis."""
NOISE_BLOCK: Final = 4096
"""Velocity-noise samples drawn at once (one vectorised draw every ~4 s of simulated time)."""
SEED_SALT: Final = 0x16
"""Mixed into the seed: the arm's draws never share a stream with the partner's."""


def parse_effects(spec: str | Iterable[str]) -> frozenset[str]:
    """``"all"``, ``"none"``/``""`` or a comma list of EFFECTS (unknown names raise)."""
    names = spec.split(",") if isinstance(spec, str) else list(spec)
    names = [n.strip() for n in names if n.strip()]
    if names == ["all"]:
        return frozenset(EFFECTS)
    if names in ([], ["none"]):
        return frozenset()
    unknown = sorted(set(names) - set(EFFECTS))
    if unknown:
        raise ValueError(f"unknown effect(s) {unknown}; choose from {list(EFFECTS)}, all or none")
    return frozenset(names)


class NonIdeal:
    """The drawn parameters of one run's arm effects, and the per-step pieces that use them."""

    def __init__(self, effects: frozenset[str], seed: int, dt: float, tool: str) -> None:
        self.effects = effects
        rng = np.random.default_rng([seed, SEED_SALT])

        def spread(base: np.ndarray, s: float) -> np.ndarray:
            return base * rng.uniform(1.0 - s, 1.0 + s, N_JOINTS)

        # Every draw happens whatever is switched on, so each effect's values depend on the
        # seed only, not on which other effects run.
        coulomb = spread(COULOMB_NM, FRICTION_SPREAD)
        viscous = spread(VISCOUS_NM_S, FRICTION_SPREAD)
        rotor = spread(ROTOR_INERTIA, ROTOR_SPREAD)
        lag = rng.uniform(*LAG_S, N_JOINTS)
        state_delay = int(rng.integers(STATE_DELAY_STEPS[0], STATE_DELAY_STEPS[1] + 1))
        command_delay = int(rng.integers(COMMAND_DELAY_STEPS[0], COMMAND_DELAY_STEPS[1] + 1))
        names = [link.name for link in LINKS[3:]]
        chosen = TOOL_BY_NAME.get(tool)
        if chosen is not None:
            names.append(chosen.link)
        masses = rng.uniform(1 - GRAVITY_MASS_SPREAD, 1 + GRAVITY_MASS_SPREAD, len(names))
        coms = rng.uniform(-GRAVITY_COM_SPREAD_M, GRAVITY_COM_SPREAD_M, (len(names), 3))
        self._noise_rng = np.random.default_rng([seed, SEED_SALT, 1])

        self.friction = "friction" in effects
        self.coulomb_nm = coulomb if self.friction else np.zeros(N_JOINTS)
        self.viscous_nm_s = viscous if self.friction else np.zeros(N_JOINTS)
        self.rotor_kg_m2 = rotor if "rotor" in effects else np.zeros(N_JOINTS)
        self.lag = "lag" in effects
        self.lag_s = lag if self.lag else np.zeros(N_JOINTS)
        self._lag_gain = 1.0 - np.exp(-dt / lag)
        self.encoder = "encoder" in effects
        self.resolution_rad = 2.0 * math.pi / 2**ENCODER_BITS
        self.state_delay_steps = state_delay if "delay" in effects else 0
        self.command_delay_steps = command_delay if "delay" in effects else 0
        self.gravity_model = "gravity_model" in effects
        self.mass_scale = tuple(zip(names, (float(m) for m in masses), strict=True))
        self.com_offset = tuple(
            (n, (float(c[0]), float(c[1]), float(c[2]))) for n, c in zip(names, coms, strict=True)
        )
        self._torque = np.zeros(N_JOINTS)
        self._states: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = deque(
            maxlen=self.state_delay_steps + 1
        )
        self._commands: deque[np.ndarray] = deque()
        self._noise = np.zeros((0, N_JOINTS))
        self._noise_at = 0

    # --- models -------------------------------------------------------------------------

    def arm_variant(self, point_masses: tuple = ()) -> ModelVariant | None:  # type: ignore[type-arg]
        """The simulated arm's changes to the figures (rotor discs, the partner's hand)."""
        armature = tuple(float(r) for r in self.rotor_kg_m2) if self.rotor_kg_m2.any() else ()
        if not armature and not point_masses:
            return None
        return ModelVariant(armature=armature, point_masses=point_masses)

    def gravity_variant(self) -> ModelVariant:
        """The robot side's own model for its gravity channel (no rotor, no partner hand)."""
        if not self.gravity_model:
            return ModelVariant()
        return ModelVariant(mass_scale=self.mass_scale, com_offset=self.com_offset)

    # --- per physics step ---------------------------------------------------------------

    def friction_torques(self, qd: np.ndarray) -> np.ndarray:
        return -self.viscous_nm_s * qd - self.coulomb_nm * np.tanh(qd / COULOMB_SPEED_RAD_S)

    def motor(self, commanded: np.ndarray) -> np.ndarray:
        """The torque the actuators deliver this step for ``commanded`` (first-order lag)."""
        if not self.lag:
            return commanded
        self._torque = self._torque + self._lag_gain * (commanded - self._torque)
        return self._torque

    def start_motor(self, torque: np.ndarray) -> None:
        """The actuators already deliver ``torque`` at the start (the arm held at rest)."""
        self._torque = np.array(torque, dtype=float)

    def delayed_command(self, command: np.ndarray) -> np.ndarray | None:
        """The command that reaches the joints now, given the one that just arrived: the one
        ``command_delay_steps`` older (None while the line is still filling)."""
        if self.command_delay_steps == 0:
            return command
        self._commands.append(command)
        if len(self._commands) > self.command_delay_steps:
            return self._commands.popleft()
        return None

    def measure(
        self, q: np.ndarray, qd: np.ndarray, effort: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the robot publishes for the arm's true state now: quantised, noisy, delayed."""
        if self.encoder:
            q = np.round(q / self.resolution_rad) * self.resolution_rad
            if self._noise_at >= len(self._noise):
                self._noise = self._noise_rng.normal(
                    0.0, VELOCITY_NOISE_RAD_S, (NOISE_BLOCK, N_JOINTS)
                )
                self._noise_at = 0
            qd = qd + self._noise[self._noise_at]
            self._noise_at += 1
        self._states.append((q, qd, effort))
        return self._states[0]

    def describe(self) -> dict[str, object]:
        """The drawn values, for the log and the run's summary."""
        return {
            "effects": sorted(self.effects),
            "coulomb_nm": [round(float(x), 4) for x in self.coulomb_nm],
            "viscous_nm_s": [round(float(x), 4) for x in self.viscous_nm_s],
            "rotor_kg_m2": [round(float(x), 5) for x in self.rotor_kg_m2],
            "lag_s": [round(float(x), 5) for x in self.lag_s],
            "state_delay_steps": self.state_delay_steps,
            "command_delay_steps": self.command_delay_steps,
            "gravity_model": self.gravity_model,
            "joints": [j.name for j in ARM_JOINTS],
        }
