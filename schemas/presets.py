"""Gain presets with the paper's values (section 3.2).

The paper gives no damping ratio eta. We use D = eta sqrt(K) with eta chosen per joint from the
simulated arm's reflected inertia at the neutral pose: critical damping of a joint with
inertia I and stiffness K is 2 sqrt(I K), so eta = 2 zeta sqrt(I). With I (kg m^2, from the
arm model's mass matrix diagonal at the neutral pose) about 1.9 1.3 0.2 0.35 0.03 0.05 0.002
and zeta ~ 0.5 we get roughly 1.4 1.1 0.45 0.6 0.17 0.22 0.05; we round to the values below,
keeping the wrist slightly over-damped because its inertia is small and a 1 kHz loop amplifies
velocity noise on light links. docs/architecture.md ("Choosing eta") shows the measurement.
"""

from __future__ import annotations

from typing import Final

from schemas.messages import Gains

DEFAULT_ETA: Final = (1.5, 1.2, 0.5, 0.6, 0.2, 0.2, 0.1)

DISTURBANCE: Final = Gains(
    pi=1.3,
    delta=0.01,
    alpha=[8.0] * 7,
    beta=[1.0, 1.0, 0.4, 3.5, 0.3, 0.3, 0.5],
    a=0.1,
    b=10.0,
    eta=list(DEFAULT_ETA),
    k_min=[5.0] * 7,
    k_max=[200.0] * 7,
)

SAWING: Final = Gains(
    pi=1.3,
    delta=0.008,
    alpha=[5.0] * 7,
    beta=[5.0, 2.0, 0.6, 0.2, 0.2, 0.24, 0.75],
    a=0.6,
    b=12.0,
    eta=list(DEFAULT_ETA),
    k_min=[5.0] * 7,
    k_max=[100.0] * 7,
)

PRESETS: Final[dict[str, Gains]] = {"disturbance": DISTURBANCE, "sawing": SAWING}


def preset(name: str) -> Gains:
    """A fresh copy of a preset (callers may mutate it)."""
    try:
        return PRESETS[name].model_copy(deep=True)
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
