"""The partner with a body (the ``partner`` effect): a human hand, not an ideal force source.

Sources and reasoning for every number: docs/robot_sim.md, "The partner with a body". Each
draws from its own seeded generator; forces depend on the seed, the physics step and the
simulated state only.

disturbance
    The partner's hand grips the wrist link off W2's axis (GRASP_POINT, on the link's surface)
    for the whole run. The hand is a mass (lumped into the link: the arm carries it; its
    weight is the person's, so an equal upward force relieves it), a spring and a damper in
    the ranges reported for the human arm's endpoint impedance, drawn per seed, plus a
    rotational spring-damper (the grip transmits a moment). From 2 s to 16 s the hand's
    reference moves: per axis a sum of 12 sinusoids in 0.2-1.5 Hz (translation and rotation),
    faded in and out over 0.5 s. Before and after, the hand rests on the arm relaxed (10 % of
    its stiffness, its reference at the grasp's start pose).
sawing
    The saw in a guide whose slot leaves the blade +-1 mm laterally and vertically (a dead
    band, then the stiff walls). The partner holds the far handle (their hand's mass lumped
    there, its weight relieved, its damping always on) and reacts: pulls with a force that
    falls with speed (a muscle's force-velocity relation) until the stroke's end or until the
    saw stalls against them, keeps pulling for a reaction time, relaxes (force fades with a
    muscle's relaxation time); waits until the robot has brought the saw back (or it stops
    coming back, or 2 s pass), and after a reaction time pulls again. The pull direction
    wanders laterally and vertically (band-limited noise) into the guide.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from bioimp.arm import DT, ArmHandle
from bioimp.arm.bullet import cross
from services.robot_sim.scenarios import ZERO3, Disturbance, PartnerSample, Sawing

GRAVITY: Final = np.array([0.0, 0.0, -9.81])
SALT: Final = 0x3

# --- the hand -------------------------------------------------------------------------
HAND_MASS_KG: Final = (1.0, 2.0)
"""Effective endpoint mass of the human arm (hand + forearm share), drawn per seed."""
HAND_STIFFNESS_N_M: Final = (200.0, 600.0)
"""Endpoint stiffness of a holding (not co-contracting) arm."""
HAND_DAMPING_N_S_M: Final = (8.0, 25.0)
HAND_ROT_STIFFNESS_NM_RAD: Final = (1.0, 4.0)
"""The grip's rotational stiffness (the wrist and forearm of a person holding on)."""
HAND_ROT_DAMPING_NM_S_RAD: Final = (0.02, 0.08)
BLOCK_STEPS: Final = 1024
"""Physics steps of a partner's reference computed at once."""
RELAXED_FRACTION: Final = 0.1
"""Of the hand's stiffness while the partner is not shaking (a hand resting on the arm)."""


class HandDisturbance(Disturbance):
    """The disturbance with the partner's hand gripping the wrist off-axis (see module doc)."""

    link = "left_wrist"
    grasp = (0.06, 0.0, 0.03)
    """m in the wrist link's frame (its z is W2's axis): on the link's 0.06 m surface, 3 cm
    along it, so the hand's force has a lever on W2 as well as on W0 and W1."""
    reference_rms_m, reference_max_m = 0.04, 0.12
    """Per axis RMS and norm limit of the hand's reference displacement (a firm shake)."""
    rotation_rms_rad, rotation_max_rad = 0.1, 0.3

    def __init__(self, seed: int, dt: float = DT) -> None:
        super().__init__(seed, dt)
        rng = np.random.default_rng([seed, SALT])
        self.mass_kg = float(rng.uniform(*HAND_MASS_KG))
        self.stiffness_n_m = float(rng.uniform(*HAND_STIFFNESS_N_M))
        self.damping_n_s_m = float(rng.uniform(*HAND_DAMPING_N_S_M))
        self.rot_stiffness = float(rng.uniform(*HAND_ROT_STIFFNESS_NM_RAD))
        self.rot_damping = float(rng.uniform(*HAND_ROT_DAMPING_NM_S_RAD))
        # Six reference channels (x y z translation, x y z rotation), 12 sinusoids each.
        self.ref_freq = rng.uniform(0.2, 1.5, size=(6, self.components)) * 2.0 * math.pi
        self.ref_phase = rng.uniform(0.0, 2.0 * math.pi, size=(6, self.components))
        unit = 1.0 / math.sqrt(self.components / 2.0)
        self.ref_gain = np.array([self.reference_rms_m] * 3 + [self.rotation_rms_rad] * 3) * unit
        self.point_masses = ((self.link, self.mass_kg, self.grasp),)
        self._origin = ZERO3
        self._rotation0 = np.eye(3)
        self._grasp = np.array(self.grasp)
        self._block = -1
        self._table: tuple[np.ndarray, np.ndarray, np.ndarray] = (np.zeros(0),) * 3

    def setup(self, arm: ArmHandle) -> None:
        position, rotation = arm.link_pose(self.link)
        self._rotation0 = rotation
        self._origin = position + rotation @ self._grasp

    def reference(self, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(envelope (n,), reference offset (n, 6), its rate (n, 6)) at physics ``steps``."""
        t = steps * self.dt
        scale = np.array([self.envelope(float(x)) for x in t])
        angle = self.ref_freq[None] * t[:, None, None] + self.ref_phase[None]
        offset = self.ref_gain * np.sin(angle).sum(axis=2)
        rate = self.ref_gain * (self.ref_freq[None] * np.cos(angle)).sum(axis=2)
        for part, limit in (
            (slice(0, 3), self.reference_max_m),
            (slice(3, 6), self.rotation_max_rad),
        ):
            norm = np.linalg.norm(offset[:, part], axis=1, keepdims=True)
            shrink = np.minimum(1.0, limit / np.maximum(norm, 1e-12))
            offset[:, part] *= shrink
            rate[:, part] *= shrink
        return scale, scale[:, None] * offset, scale[:, None] * rate

    def _at(self, step: int) -> tuple[float, np.ndarray, np.ndarray]:
        """The reference at ``step``, from a table computed a block at a time (vectorised)."""
        block, i = divmod(step, BLOCK_STEPS)
        if block != self._block:
            self._table = self.reference(np.arange(block * BLOCK_STEPS, (block + 1) * BLOCK_STEPS))
            self._block = block
        scale, offset, rate = self._table
        return float(scale[i]), offset[i], rate[i]

    def apply(self, step: int, arm: ArmHandle) -> PartnerSample:
        t = step * self.dt
        scale, offset, rate = self._at(step)
        position, rotation, v, omega = arm.link_state(self.link)
        arm_vec = rotation @ self._grasp
        point = position + arm_vec
        point_v = v + cross(omega, arm_vec)
        stiffness = self.stiffness_n_m * (RELAXED_FRACTION + (1.0 - RELAXED_FRACTION) * scale)
        force = stiffness * (self._origin + offset[:3] - point) + self.damping_n_s_m * (
            rate[:3] - point_v
        )
        # Small-angle rotation of the link from its start, as a vector (world frame).
        r = rotation @ self._rotation0.T
        turned = 0.5 * np.array((r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]))
        rot_k = self.rot_stiffness * (RELAXED_FRACTION + (1.0 - RELAXED_FRACTION) * scale)
        moment = rot_k * (offset[3:] - turned) + self.rot_damping * (rate[3:] - omega)
        # The hand's own weight is the person's: relieve the mass lumped into the link.
        arm.apply_force(self.link, force - self.mass_kg * GRAVITY, point)
        arm.apply_torque(self.link, moment)
        phase = "idle" if t <= self.start_s else "shaking" if t < self.stop_s else "released"
        return PartnerSample(phase, force, point, self.link)


# --- the sawyer -----------------------------------------------------------------------
PULL_N: Final = (60.0, 100.0)
"""N, the partner's pulling force at rest, drawn per cycle."""
PULL_SPEED_M_S: Final = (0.5, 0.8)
"""m/s at which their pull has faded to 0 (force-velocity: F = F0 (1 - v / v0)), per seed."""
STROKE_M: Final = (0.12, 0.20)
"""m, the stroke the partner means to make, per cycle (a person's stroke is 0.1-0.3 m)."""
REACTION_S: Final = (0.15, 0.25)
"""s, a person's reaction to a felt event (stroke end, stall, the saw back), per cycle."""
RISE_S, RELAX_S = 0.1, 0.08
"""s, first-order rise of the pull and relaxation of the muscles."""
STALL_SPEED_M_S, STALL_S = 0.02, 0.1
"""Below this speed for this long (after 0.2 s of pulling) the partner feels the saw stalled."""
BACK_M, RETURN_STOP_S, RELAX_MAX_S = 0.02, 0.15, 2.0
"""The partner pulls again when the saw is back within 2 cm of where the stroke began, or it
has stopped coming back for 0.15 s (after 0.3 s of relax), or after 2 s of relax."""
DIRECTION_NOISE_RAD: Final = 0.08
"""RMS of the pull direction's lateral and vertical wander (0.3-3 Hz)."""
SLOT_CLEARANCE_M: Final = 0.001
"""Half the slot's play around the blade, laterally and vertically (a 1.5 mm blade in a
3.5 mm guide slot)."""
CUT_VISCOUS_N_S_M, CUT_COULOMB_N = 20.0, 10.0
"""The cut's resistance to sliding: a light cut in softwood, tens of N at sawing speeds."""


class ReactingSawing(Sawing):
    """The sawing partner with a body, reacting to the saw (see module doc)."""

    cut_viscous = CUT_VISCOUS_N_S_M
    cut_coulomb = CUT_COULOMB_N

    def __init__(self, seed: int, frequency_hz: float = 0.5, dt: float = DT) -> None:
        super().__init__(seed, frequency_hz, dt)
        rng = np.random.default_rng([seed, SALT])
        self.mass_kg = float(rng.uniform(*HAND_MASS_KG))
        self.damping_n_s_m = float(rng.uniform(*HAND_DAMPING_N_S_M))
        self.pull_speed = float(rng.uniform(*PULL_SPEED_M_S))
        self._cycle_rng = np.random.default_rng([seed, SALT, 1])
        self.noise_freq = rng.uniform(0.3, 3.0, size=(2, 6)) * 2.0 * math.pi
        self.noise_phase = rng.uniform(0.0, 2.0 * math.pi, size=(2, 6))
        self.noise_gain = DIRECTION_NOISE_RAD / math.sqrt(6 / 2.0)
        self.point_masses = (("saw", self.mass_kg, tuple(float(x) for x in self.handle_point)),)
        self._block = -1
        self._wander = np.zeros((0, 2))
        self.up = np.array([0.0, 0.0, 1.0])
        # The partner's state machine.
        self.state = "idle"
        self.since = 0
        """Physics steps in the current state."""
        self.slow = 0
        """Consecutive steps the saw has been (nearly) still / not coming back."""
        self.force_n = 0.0
        self.cycle = -1
        self.cycle_start_m = 0.0
        self._target = (0.0, 0.0, 0.0)
        """This cycle's (pull N, stroke m, reaction s)."""

    def setup(self, arm: ArmHandle) -> None:
        super().setup(arm)
        self.up = np.cross(self.direction, self.lateral)

    def _new_cycle(self, saw: float) -> None:
        self.cycle += 1
        self.cycle_start_m = saw
        r = self._cycle_rng
        self._target = (
            float(r.uniform(*PULL_N)),
            float(r.uniform(*STROKE_M)),
            float(r.uniform(*REACTION_S)),
        )

    def _react(self, step: int, saw: float, speed: float) -> None:
        """Advance the partner's state machine one physics step."""
        dt = self.dt
        self.since += 1
        held = self.since * dt
        pull, stroke, reaction = self._target
        if self.state == "idle":
            if step * dt >= self.start_s:
                self._new_cycle(saw)
                self.state, self.since, self.slow = "pull", 0, 0
        elif self.state == "pull":
            self.slow = self.slow + 1 if speed < STALL_SPEED_M_S and held > 0.2 else 0
            if saw - self.cycle_start_m >= stroke or self.slow * dt >= STALL_S:
                self.state, self.since = "holding", 0
        elif self.state == "holding":  # still pulling: the reaction time
            if held >= reaction:
                self.state, self.since, self.slow = "relax", 0, 0
        elif self.state == "relax":
            self.slow = self.slow + 1 if -speed < STALL_SPEED_M_S and held > 0.3 else 0
            if (
                saw - self.cycle_start_m <= BACK_M
                or self.slow * dt >= RETURN_STOP_S
                or held >= RELAX_MAX_S
            ):
                self.state, self.since = "waiting", 0
        elif self.state == "waiting" and held >= reaction:  # relaxed: the reaction time
            self._new_cycle(saw)
            self.state, self.since, self.slow = "pull", 0, 0
        # The muscles: the pull rises while pulling or holding, relaxes otherwise.
        if self.state in ("pull", "holding"):
            self.force_n += (dt / RISE_S) * (pull - self.force_n)
        else:
            self.force_n -= (dt / RELAX_S) * self.force_n

    def partner_force(self, step: int) -> tuple[str, float, int]:  # the ideal partner's clock
        raise NotImplementedError("the reacting partner has no clock: see apply")

    def apply(self, step: int, arm: ArmHandle) -> PartnerSample:
        position, rotation, v, omega = arm.link_state(self.link)
        arms = self.points @ rotation.T
        points = position + arms
        wx, wy, wz = omega
        velocities = v + arms @ np.array(((0.0, wz, -wy), (-wz, 0.0, wx), (wy, -wx, 0.0)))
        # The slot: a dead band of +-clearance around the line, then the stiff walls.
        d = self.direction
        off = points[:3] - self.origin
        across = off @ self._across
        across[2] = off[2] @ self._sideways
        over = np.sqrt((across * across).sum(axis=1)) - SLOT_CLEARANCE_M
        forces = np.zeros((5, 3))
        if over.max() > 0.0:  # touching a wall somewhere: spring beyond the play, damper
            touching = over > 0.0
            spring = np.where(
                touching, -self.guide_stiffness * over / (over + SLOT_CLEARANCE_M), 0.0
            )
            rates = velocities[:3] @ self._across
            rates[2] = velocities[2] @ self._sideways
            forces[:3] = spring[:, None] * across - (self.guide_damping * touching)[:, None] * rates
        speed = float(velocities[3] @ d)
        friction = self.cut_viscous * speed + self.cut_coulomb * math.tanh(
            speed / self.coulomb_speed
        )
        forces[3] = -friction * self.direction
        saw = float((points[3] - self.origin) @ self.direction)
        handle_speed = float(velocities[4] @ self.direction)
        self._react(step, saw, handle_speed)
        block, i = divmod(step, BLOCK_STEPS)
        if block != self._block:
            t = np.arange(block * BLOCK_STEPS, (block + 1) * BLOCK_STEPS) * self.dt
            angle = self.noise_freq[None] * t[:, None, None] + self.noise_phase[None]
            self._wander = self.noise_gain * np.sin(angle).sum(axis=2)
            self._block = block
        wander = self._wander[i]
        pull_dir = self.direction + wander[0] * self.lateral + wander[1] * self.up
        pull_dir /= math.sqrt(float(pull_dir @ pull_dir))
        drive = self.force_n * max(0.0, 1.0 - max(handle_speed, 0.0) / self.pull_speed)
        partner = drive * pull_dir - self.damping_n_s_m * velocities[4]
        forces[4] = partner - self.mass_kg * GRAVITY
        m = forces.T @ arms
        moment = (m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1])
        arm.apply_force(self.link, forces.sum(axis=0), position)
        arm.apply_torque(self.link, moment)
        phase = (
            "idle"
            if self.state == "idle"
            else "pull"
            if self.state in ("pull", "holding")
            else "relax"
        )
        return PartnerSample(phase, partner, points[4], self.link, saw, max(self.cycle, 0))
