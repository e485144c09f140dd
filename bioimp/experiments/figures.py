"""The paper's figures from a recording (matplotlib, Agg: no display needed).

Fig. 3 (disturbance): one panel per joint (Baxter's S0..W2; another arm's own), each with joint angle (and q0), measured
torque and learned stiffness against time, the shaking shaded. Fig. 5 (sawing): the involved
joints S1 E1 W1, then the others together, then the saw's displacement and the partner's
force, the pull half of every cycle shaded.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402

from bioimp.experiments.analysis import (  # noqa: E402
    JOINTS,
    SAWING_JOINTS,
    SAWING_OTHERS,
    Cycle,
    Window,
    error_norm,
)
from bioimp.experiments.recording import Recording  # noqa: E402

MAX_POINTS = 6000
"""Points drawn per trace: a 1 kHz run is decimated to this (the figure is ~1200 px wide)."""
SHADE_DISTURBANCE = "#f6c28b"
SHADE_PULL = "#b7d3f2"
COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")


def _stride(n: int) -> int:
    return max(1, n // MAX_POINTS)


def _shade(ax: Axes, window: Window | None, cycles: Sequence[Cycle]) -> None:
    if window is not None:
        ax.axvspan(window.start, window.end, color=SHADE_DISTURBANCE, alpha=0.35, lw=0)
    for c in cycles:
        ax.axvspan(c.start, c.release, color=SHADE_PULL, alpha=0.35, lw=0)


def _joint_row(
    axes: Sequence[Axes],
    rec: Recording,
    j: int,
    window: Window | None,
    cycles: Sequence[Cycle],
    k_min: float,
) -> None:
    s = _stride(len(rec.t))
    t = rec.t[::s]
    angle, torque, stiffness = axes
    angle.plot(t, rec.position[::s, j], color="#1f77b4", lw=1.0, label="q")
    angle.plot(t, rec.q_desired[::s, j], color="k", lw=0.8, ls="--", label="q0")
    torque.plot(t, rec.effort[::s, j], color="#d62728", lw=0.8, label="measured")
    stiffness.plot(t, rec.stiffness[::s, j], color="#2ca02c", lw=1.0, label="K")
    stiffness.axhline(k_min, color="0.5", lw=0.6, ls=":")
    # From 0, so a K that stays at K_min reads as flat instead of filling the panel with noise.
    stiffness.set_ylim(0.0, max(2.0 * k_min, float(rec.stiffness[:, j].max()) * 1.08))
    angle.set_ylabel(f"{rec.joints[j]}\nangle (rad)")
    torque.set_ylabel("torque (Nm)")
    stiffness.set_ylabel("K (Nm/rad)")
    for ax in axes:
        _shade(ax, window, cycles)
        ax.grid(alpha=0.3, lw=0.5)
        ax.margins(x=0)


def disturbance_figure(
    rec: Recording, window: Window | None, k_min: Sequence[float], path: Path, title: str
) -> Path:
    n = len(rec.joints)
    fig, axes = plt.subplots(
        n, 3, figsize=(13, 16 * n / 7), sharex=True, constrained_layout=True, squeeze=False
    )
    for j in range(n):
        _joint_row(axes[j], rec, j, window, (), k_min[j])
    axes[0][0].legend(loc="upper right", fontsize=7)
    axes[0][0].set_title("joint angle")
    axes[0][1].set_title("measured joint torque")
    axes[0][2].set_title("learned stiffness")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(f"{title}  (shaded: the partner shakes the arm)")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _cut_line_force(rec: Recording) -> np.ndarray:
    """The partner force along its main direction (principal axis), signed so pulls are > 0."""
    force = rec.force
    if len(force) == 0 or not np.any(force):
        return np.zeros(len(force))
    _, _, vt = np.linalg.svd(force - force.mean(axis=0), full_matrices=False)
    along = force @ vt[0]
    return along if along.mean() >= 0 else -along


def sawing_figure(
    rec: Recording, cycles: Sequence[Cycle], k_min: Sequence[float], path: Path, title: str
) -> Path:
    fig, axes = plt.subplots(5, 3, figsize=(13, 13), constrained_layout=True)
    for row, j in enumerate(SAWING_JOINTS):
        _joint_row(axes[row], rec, j, None, cycles, k_min[j])
    s = _stride(len(rec.t))
    t = rec.t[::s]
    angle, torque, stiffness = axes[3]
    for colour, j in zip(COLOURS, SAWING_OTHERS, strict=True):
        angle.plot(t, rec.error[::s, j], color=colour, lw=0.8, label=JOINTS[j])
        torque.plot(t, rec.effort[::s, j], color=colour, lw=0.8)
        stiffness.plot(t, rec.stiffness[::s, j], color=colour, lw=0.9)
    stiffness.axhline(min(k_min), color="0.5", lw=0.6, ls=":")
    peak = float(rec.stiffness[:, list(SAWING_OTHERS)].max())
    stiffness.set_ylim(0.0, max(2.0 * min(k_min), peak * 1.08))
    angle.set_ylabel("S0 E0 W0 W2\nerror q0-q (rad)")
    torque.set_ylabel("torque (Nm)")
    stiffness.set_ylabel("K (Nm/rad)")
    angle.legend(loc="upper right", fontsize=7, ncol=4)

    st = _stride(len(rec.scenario_t))
    ts = rec.scenario_t[::st]
    saw, force, zoom = axes[4]
    saw.plot(ts, rec.saw_position[::st] * 100, color="#8c564b", lw=1.0)
    saw.set_ylabel("saw displacement (cm)")
    force.plot(ts, _cut_line_force(rec)[::st], color="#e377c2", lw=0.9, label="along pull")
    force.plot(ts, np.linalg.norm(rec.force, axis=1)[::st], color="0.4", lw=0.6, label="|F|")
    force.set_ylabel("partner force (N)")
    force.legend(loc="upper right", fontsize=7)
    for ax in (*axes[3], saw, force):
        _shade(ax, None, cycles)
        ax.grid(alpha=0.3, lw=0.5)
        ax.margins(x=0)

    # Three cycles up close: K of the involved joints against the saw's stroke.
    shown = cycles[len(cycles) // 2 : len(cycles) // 2 + 3] if cycles else []
    if shown:
        a, b = shown[0].start, shown[-1].end
        inside = (rec.t >= a) & (rec.t < b)
        for colour, j in zip(COLOURS, SAWING_JOINTS, strict=False):
            zoom.plot(
                rec.t[inside],
                rec.stiffness[inside, j],
                color=colour,
                lw=1.0,
                label=f"K {JOINTS[j]}",
            )
        zoom.set_ylabel("K (Nm/rad)")
        twin = zoom.twinx()
        sin = (rec.scenario_t >= a) & (rec.scenario_t < b)
        twin.plot(
            rec.scenario_t[sin], rec.saw_position[sin] * 100, color="#8c564b", lw=0.8, ls="--"
        )
        twin.set_ylabel("saw (cm, dashed)")
        _shade(zoom, None, shown)
        zoom.legend(loc="upper left", fontsize=7)
        zoom.set_title("three cycles up close", fontsize=9)
        zoom.set_xlim(a, b)
    for ax in axes[4]:
        ax.set_xlabel("time (s)")
    axes[0][0].set_title("joint angle (q, q0 dashed)")
    axes[0][1].set_title("measured joint torque")
    axes[0][2].set_title("learned stiffness")
    fig.suptitle(f"{title}  (shaded: the partner pulls; unshaded: relaxes)")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def ablation_figure(
    runs: dict[str, Recording],
    path: Path,
    title: str,
    window: Window | None = None,
    cycles: Sequence[Cycle] = (),
) -> Path:
    fig, (err, stiff) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True, constrained_layout=True)
    styles = {
        "fixed_k_min": ("#d62728", "fixed K = K_min"),
        "fixed_k_max": ("#1f77b4", "fixed K = K_max"),
        "adaptive": ("#2ca02c", "adaptive (Algorithm 1)"),
    }
    for name, rec in runs.items():
        colour, label = styles.get(name, ("0.3", name))
        s = _stride(len(rec.t))
        err.plot(rec.t[::s], error_norm(rec)[::s], color=colour, lw=0.9, label=label)
        stiff.plot(rec.t[::s], rec.stiffness[::s].mean(axis=1), color=colour, lw=0.9, label=label)
    err.set_ylabel("|q0 - q| (rad)")
    stiff.set_ylabel("mean K over joints (Nm/rad)")
    stiff.set_xlabel("time (s)")
    err.legend(loc="upper right", fontsize=8)
    for ax in (err, stiff):
        _shade(ax, window, cycles)
        ax.grid(alpha=0.3, lw=0.5)
        ax.margins(x=0)
    fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
