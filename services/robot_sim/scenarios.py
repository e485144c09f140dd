"""The simulated human partner: seeded, deterministic scenario plugins.

Each plugin applies its forces to the arm once per physics step (pybullet clears external
forces after every step) and returns what it did, for ScenarioState. Forces depend only on
the seed, the physics step number (of ``dt`` s each, 1 ms by default) and the simulated state,
never on wall-clock time.

disturbance (Fig. 3 of the paper)
    From 2 s to 16 s the partner grips the wrist and shakes the arm: per world axis a sum of
    12 sinusoids with seeded frequencies in 0.2-1.5 Hz and phases (smooth, band-limited,
    direction-changing), 10 N RMS per axis, magnitude limited to 40 N (a firm one-handed
    shake), faded in and out over 0.5 s with a raised cosine. Zero before and after. Another
    arm is gripped at the link its last joint moves (Baxter's wrist, the Panda's link7, the
    UR5's wrist_3_link); Baxter's right arm, the left's mirror image, gets the mirrored force.
sawing (Figs. 4-5)
    The arm starts in the sawing posture (schemas.robot.SAWING_POSE, the sawing preset's q0:
    elbow bent, forearm forward). The saw on the hand sits in a guide block on a table whose
    slot runs along the blade as it lies at that pose: 8 degrees below horizontal, along the
    arm's reach, so sawing moves the arm in its pitch plane (S1, E1, W1). The guide is a stiff
    spring-damper on three blade points (two on the blade's line, held laterally and
    vertically; one on its back, held laterally), which leaves the saw one free direction: its
    cut line. The cut resists sliding with viscous plus smoothed Coulomb friction (70 N s/m,
    8 N: a blade cutting wood). From 1 s on the partner, holding the far handle, pulls along
    the line during the first half of every cycle (a half-sine of 85 N +-15 %, seeded per
    cycle) and is compliant (no force) during the second half, so the robot has to pull the
    saw back itself.
none
    No partner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import pybullet as pb

from bioimp.arm import DT, ArmHandle
from bioimp.arm.tools import SAW_BLADE_LENGTH, SAW_BLADE_START, SAW_BLADE_WIDTH
from schemas.messages import SCENARIOS, ScenarioName
from schemas.robot import NEUTRAL_POSE, SAWING_POSE

ZERO3: Final = np.zeros(3)


@dataclass(frozen=True, slots=True)
class PartnerSample:
    """What the partner did during one step (world frame)."""

    phase: str
    force: np.ndarray
    point: np.ndarray
    link: str
    saw_position: float | None = None
    cycle: int | None = None


class Scenario:
    name = "none"
    tool = "gripper"
    start_pose: tuple[float, ...] = NEUTRAL_POSE
    """rad, where the arm starts (and what the scenario's preset holds as q0)."""

    def __init__(self, dt: float = DT) -> None:
        self.dt = dt
        """s, the physics step ``apply``'s step numbers count."""

    def setup(self, arm: ArmHandle) -> None:
        """Build the scene once the arm stands at its start pose."""

    def apply(self, step: int, arm: ArmHandle) -> PartnerSample:
        """Apply this step's forces to the arm; ``step`` counts from 0 at sim time 0."""
        return PartnerSample("idle", ZERO3, ZERO3, "")


class Disturbance(Scenario):
    name = "disturbance"
    link = "left_wrist"
    """Where the partner grips: Baxter left's wrist; other arms: ``grip``."""
    signs = np.ones(3)
    """Per world axis, the force's sign (the mirrored arm is pushed with the mirrored force)."""
    start_s, stop_s, fade_s = 2.0, 16.0, 0.5
    rms_per_axis_n, max_n = 10.0, 40.0
    components = 12

    def __init__(self, seed: int, dt: float = DT) -> None:
        super().__init__(dt)
        rng = np.random.default_rng(seed)
        self.freq = rng.uniform(0.2, 1.5, size=(3, self.components)) * 2.0 * math.pi
        self.phase = rng.uniform(0.0, 2.0 * math.pi, size=(3, self.components))
        # A sum of n unit sinusoids has RMS sqrt(n/2).
        self.gain = self.rms_per_axis_n / math.sqrt(self.components / 2.0)

    def grip(self, link: str, mirrored: bool) -> None:
        """Shake another arm at ``link``; ``mirrored``: it is the left arm's mirror image through
        the world's x-z plane (Baxter's right arm), so the force's y is the left's negated."""
        self.link = link
        self.signs = np.array([1.0, -1.0, 1.0]) if mirrored else np.ones(3)

    def envelope(self, t: float) -> float:
        if t <= self.start_s or t >= self.stop_s:
            return 0.0
        edge = min(t - self.start_s, self.stop_s - t)
        if edge >= self.fade_s:
            return 1.0
        return 0.5 - 0.5 * math.cos(math.pi * edge / self.fade_s)

    def force_at(self, t: float) -> np.ndarray:
        scale = self.envelope(t)
        if scale == 0.0:
            return ZERO3
        force = self.gain * np.sin(self.freq * t + self.phase).sum(axis=1)
        magnitude = float(np.linalg.norm(force))
        if magnitude > self.max_n:
            force = force * (self.max_n / magnitude)
        return scale * self.signs * force

    def apply(self, step: int, arm: ArmHandle) -> PartnerSample:
        t = step * self.dt
        force = self.force_at(t)
        point, _ = arm.link_pose(self.link)
        if force is not ZERO3:
            arm.apply_force(self.link, force, point)
        phase = "idle" if t <= self.start_s else "shaking" if t < self.stop_s else "released"
        return PartnerSample(phase, force, point, self.link)


class Sawing(Scenario):
    name = "sawing"
    tool = "saw"
    start_pose = SAWING_POSE
    link = "saw"
    start_s = 1.0
    pull_n, pull_spread = 85.0, 0.15
    """N: with 75 N the wrist's K (beta 0.24) swings by under 5 Nm/rad in some cycles."""
    guide_stiffness = 50000.0
    """N/m per blade point: the slot holds the blade within ~1 mm against the arm's pushes."""
    guide_damping = 250.0
    """N s/m per blade point."""
    cut_viscous = 70.0
    """N s/m along the cut: it also keeps the pull below the elbow's 1.5 rad/s limit."""
    cut_coulomb, coulomb_speed = 8.0, 0.01
    """N, and the speed (m/s) over which the Coulomb friction is smoothed (tanh)."""

    # Blade points in the saw frame (+X along the blade, +Z its width, origin at the handle):
    # two on the blade's line (guided laterally and vertically), one on its back (guided
    # laterally), where the cut's friction acts, and the partner's handle at the far end.
    points = np.array(
        [
            [SAW_BLADE_START + 0.2 * SAW_BLADE_LENGTH, 0.0, 0.0],
            [SAW_BLADE_START + 0.7 * SAW_BLADE_LENGTH, 0.0, 0.0],
            [SAW_BLADE_START + 0.45 * SAW_BLADE_LENGTH, 0.0, 0.4 * SAW_BLADE_WIDTH],
            [SAW_BLADE_START + 0.45 * SAW_BLADE_LENGTH, 0.0, 0.0],
            [SAW_BLADE_START + SAW_BLADE_LENGTH, 0.0, 0.0],
        ]
    )
    line_points, cut_point, handle_point = points[:2], points[3], points[4]

    def __init__(self, seed: int, frequency_hz: float = 0.5, dt: float = DT) -> None:
        if not 0.05 <= frequency_hz <= 5.0:
            raise ValueError(f"saw frequency {frequency_hz} Hz must be within 0.05-5 Hz")
        super().__init__(dt)
        self.rng = np.random.default_rng(seed)
        self.period_steps = max(2, round(1.0 / (frequency_hz * dt)))
        self.amplitudes: list[float] = []
        self.origin = ZERO3
        self.direction = np.array([1.0, 0.0, 0.0])
        self.lateral = np.array([0.0, 1.0, 0.0])

    @property
    def frequency_hz(self) -> float:
        return 1.0 / (self.period_steps * self.dt)

    def setup(self, arm: ArmHandle) -> None:
        position, rotation = arm.link_pose(self.link)
        self.direction = rotation[:, 0].copy()
        self.lateral = rotation[:, 1].copy()
        self.origin = position + rotation @ self.cut_point
        self._across = np.eye(3) - np.outer(self.direction, self.direction)
        """Projects a vector off the cut line (what the slot resists on the blade's line)."""
        self._sideways = np.outer(self.lateral, self.lateral)
        """Projects a vector on the lateral axis (what the slot resists on the blade's back)."""
        self._scene(arm.client)

    def _scene(self, client: int) -> None:
        """Visual-only guide block and table (the guide's physics is in ``apply``)."""
        yaw = math.atan2(self.direction[1], self.direction[0])
        orientation = pb.getQuaternionFromEuler((0.0, 0.0, yaw))
        block_half, table_half = (0.08, 0.06, 0.06), (0.4, 0.4, 0.02)
        block_top = self.origin[2] - 0.02
        block = (self.origin[0], self.origin[1], block_top - block_half[2])
        table = (block[0], block[1], block_top - 2 * block_half[2] - table_half[2])
        for half, centre, colour in (
            (block_half, block, (0.6, 0.42, 0.2, 1.0)),
            (table_half, table, (0.35, 0.25, 0.15, 1.0)),
        ):
            shape = pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=half, rgbaColor=colour, physicsClientId=client
            )
            pb.createMultiBody(
                baseMass=0.0,
                baseVisualShapeIndex=shape,
                basePosition=centre,
                baseOrientation=orientation,
                physicsClientId=client,
            )

    def amplitude(self, cycle: int) -> float:
        while len(self.amplitudes) <= cycle:
            spread = self.rng.uniform(-self.pull_spread, self.pull_spread)
            self.amplitudes.append(self.pull_n * (1.0 + spread))
        return self.amplitudes[cycle]

    def partner_force(self, step: int) -> tuple[str, float, int]:
        """(phase, pull along the cut line in N, completed cycles) at ``step``."""
        start = round(self.start_s / self.dt)
        if step < start:
            return "idle", 0.0, 0
        cycle, within = divmod(step - start, self.period_steps)
        half = self.period_steps / 2.0
        if within < half:
            return "pull", self.amplitude(cycle) * math.sin(math.pi * within / half), cycle
        return "relax", 0.0, cycle

    def apply(self, step: int, arm: ArmHandle) -> PartnerSample:
        # It runs every step, so a few whole-array operations, not one small one per point.
        position, rotation, v, omega = arm.link_state(self.link)
        arms = self.points @ rotation.T
        points = position + arms
        wx, wy, wz = omega
        # omega x arm for every arm: arms @ skew(omega).T
        velocities = v + arms @ np.array(((0.0, wz, -wy), (-wz, 0.0, wx), (wy, -wx, 0.0)))
        guided = (
            -self.guide_stiffness * (points[:3] - self.origin) - self.guide_damping * velocities[:3]
        )
        forces = np.empty((5, 3))
        forces[:2] = guided[:2] @ self._across
        forces[2] = guided[2] @ self._sideways
        speed = float(velocities[3] @ self.direction)
        friction = self.cut_viscous * speed + self.cut_coulomb * math.tanh(
            speed / self.coulomb_speed
        )
        forces[3] = -friction * self.direction
        phase, pull, cycle = self.partner_force(step)
        forces[4] = pull * self.direction
        # One net force at the frame origin plus its moment: the same wrench in two calls.
        # sum(arm x force) from m = sum(force arm^T): its antisymmetric part.
        m = forces.T @ arms
        moment = (m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1])
        arm.apply_force(self.link, forces.sum(axis=0), position)
        arm.apply_torque(self.link, moment)
        saw_position = float((points[3] - self.origin) @ self.direction)
        return PartnerSample(phase, forces[4], points[4], self.link, saw_position, cycle)


def make_scenario(
    name: ScenarioName, seed: int, saw_frequency_hz: float = 0.5, dt: float = DT, body: bool = False
) -> Scenario:
    """``body``: the partner with a body (services/robot_sim/partners.py) instead of the ideal
    force source on a clock."""
    if name == "none":
        return Scenario(dt)
    if body and name in ("disturbance", "sawing"):
        from services.robot_sim.partners import HandDisturbance, ReactingSawing

        return HandDisturbance(seed, dt) if name == "disturbance" else ReactingSawing(seed, dt=dt)
    if name == "disturbance":
        return Disturbance(seed, dt)
    if name == "sawing":
        return Sawing(seed, saw_frequency_hz, dt)
    raise ValueError(f"unknown scenario {name!r}; choose one of {SCENARIOS}")
