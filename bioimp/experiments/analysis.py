"""What the claims and figures measure on a recording: windows, cycles, per-run figures."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bioimp.experiments.recording import BAXTER_JOINTS, Recording

JOINTS = BAXTER_JOINTS
PROXIMAL = (0, 1, 2, 3)
WRIST = (4, 5, 6)
WRIST_JOINTS = 3
"""Any arm: its last three joints are the wrist, the others proximal (Baxter's S0-E1 and
W0-W2, the Panda's 1-4 and 5-7, the UR5's shoulder and elbow and wrist 1-3)."""


def proximal(rec: Recording) -> tuple[int, ...]:
    return tuple(range(len(rec.joints) - WRIST_JOINTS))


def wrist(rec: Recording) -> tuple[int, ...]:
    n = len(rec.joints)
    return tuple(range(n - WRIST_JOINTS, n))


def span(rec: Recording, joints: tuple[int, ...]) -> str:
    """Joints ``joints`` as text: Baxter's proximal ones are S0-E1."""
    return f"{rec.joints[joints[0]]}-{rec.joints[joints[-1]]}"


SAWING_JOINTS = (1, 3, 5)
"""S1, E1, W1: the pitch joints the cut line is laid along (paper, Fig. 5)."""
SAWING_OTHERS = (0, 2, 4, 6)

FORCE_ON_N = 0.5
"""A partner force above this counts as contact: well under a person's lightest touch
(a few N) and well above the solver's numerical noise."""


@dataclass(frozen=True)
class Window:
    start: float
    end: float

    @property
    def length(self) -> float:
        return self.end - self.start


@dataclass(frozen=True)
class Cycle:
    start: float
    release: float
    """Start of the partner's relax phase."""
    end: float


def contact_window(rec: Recording) -> Window | None:
    """From the first to the last instant the partner's force exceeds FORCE_ON_N."""
    on = np.linalg.norm(rec.force, axis=1) > FORCE_ON_N
    if not on.any():
        return None
    idx = np.flatnonzero(on)
    return Window(float(rec.scenario_t[idx[0]]), float(rec.scenario_t[idx[-1]]))


def sawing_cycles(rec: Recording) -> list[Cycle]:
    """Complete pull+relax cycles from the scenario's phase sequence."""
    starts: list[float] = []
    releases: list[float] = []
    previous = ""
    for time, phase in zip(rec.scenario_t, rec.phase, strict=True):
        if phase == "pull" and previous != "pull":
            starts.append(float(time))
        elif phase == "relax" and previous == "pull":
            releases.append(float(time))
        previous = phase
    cycles = []
    for i, start in enumerate(starts[:-1]):
        release = next((r for r in releases if start < r < starts[i + 1]), None)
        if release is not None:
            cycles.append(Cycle(start, release, starts[i + 1]))
    return cycles


def between(t: np.ndarray, start: float, end: float) -> np.ndarray:
    return (t >= start) & (t < end)


def error_norm(rec: Recording) -> np.ndarray:
    """(N,) Euclidean norm of the joints' posture error, rad."""
    return np.linalg.norm(rec.error, axis=1)


def dominant_frequency(t: np.ndarray, x: np.ndarray, lo: float, hi: float) -> float:
    """Frequency (Hz) of the largest spectral peak of x(t) within [lo, hi].

    Resampled onto a uniform grid, mean removed, Hann-windowed and zero-padded 8x so the peak
    is located to a small fraction of the 1/T bin; a flat signal returns 0.
    """
    if len(t) < 16 or np.ptp(x) < 1e-12:
        return 0.0
    dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1], dt)
    y = np.interp(grid, t, x)
    y = (y - y.mean()) * np.hanning(len(y))
    n = 8 * len(y)
    spectrum = np.abs(np.fft.rfft(y, n))
    freqs = np.fft.rfftfreq(n, dt)
    band = (freqs >= lo) & (freqs <= hi)
    if not band.any():
        return 0.0
    return float(freqs[band][np.argmax(spectrum[band])])


@dataclass(frozen=True)
class Performance:
    """One row of the ablation table; every figure is over the whole run."""

    rms_error: float
    """sqrt(mean_t |e(t)|^2), |.| the norm over the seven joints, rad."""
    peak_error: float
    """max_t |e(t)|, rad."""
    mean_stiffness: float
    """Mean over time and joints of K, Nm/rad."""
    mean_abs_torque: float
    """Mean over time and joints of |tau| (commanded, after saturation), Nm."""

    def as_dict(self) -> dict[str, float]:
        return {
            "rms_error_rad": self.rms_error,
            "peak_error_rad": self.peak_error,
            "mean_stiffness_nm_per_rad": self.mean_stiffness,
            "mean_abs_torque_nm": self.mean_abs_torque,
        }


def performance(rec: Recording) -> Performance:
    norm = error_norm(rec)
    return Performance(
        rms_error=float(np.sqrt(np.mean(norm**2))),
        peak_error=float(norm.max()),
        mean_stiffness=float(rec.stiffness.mean()),
        mean_abs_torque=float(np.abs(rec.torque).mean()),
    )


def median_stroke(rec: Recording) -> float:
    """Median over complete cycles of the saw's travel (max - min displacement), m; NaN if none."""
    strokes = [
        float(np.ptp(rec.saw_position[between(rec.scenario_t, c.start, c.end)]))
        for c in sawing_cycles(rec)
    ]
    strokes = [s for s in strokes if np.isfinite(s)]
    return float(np.median(strokes)) if strokes else float("nan")
