"""The check of each version's fast path against the reference, on the problems that matter."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from service.core.horizon import HorizonInputs
from service.core.mpc.plan import Plan
from service.core.mpc.settings import OPTIMAL, MPCSettings

FloatArray = NDArray[np.float64]

CHECK_REVISION: Final = 2
"""The check's own revision: raised whenever the fast path, the reference or the check's
problems change, so that a verdict stored under an older one is made again."""

ENERGY_AGREEMENT_REL: Final = 1e-3
"""The check: the fast path's energy within 0.1 % of the reference's (or 1 Wh)."""
DISCOMFORT_AGREEMENT_KH: Final = 1e-3
"""The check: the fast path's discomfort at most this above the reference's."""


@dataclass(frozen=True, slots=True)
class CheckVerdict:
    """What a version's check found: the check that failed (None: none) and whether the
    version solves through the reference from then on."""

    check_failed: str | None = None
    via_reference: bool = False

    def as_dict(self) -> dict[str, object]:
        return {"check_failed": self.check_failed, "via_reference": self.via_reference}

    @staticmethod
    def from_dict(doc: dict[str, object]) -> CheckVerdict:
        failed = doc.get("check_failed")
        return CheckVerdict(
            check_failed=None if failed is None else str(failed),
            via_reference=bool(doc.get("via_reference", False)),
        )


def check_key(settings: MPCSettings) -> str:
    """What a version's verdict holds for: the check's revision and the MPC's settings that
    the problems depend on (a stored verdict under another key is made again)."""
    s = settings
    return (
        f"r{CHECK_REVISION}/n{s.horizon}/dt{s.dt_h:g}/q{s.q_max_w:g}/L{s.penalty_l_w:g}"
        f"/d{s.regularisation:g}/tol{s.tolerance:g}/t{s.time_limit_s:g}"
    )


def representative_inputs(settings: MPCSettings) -> tuple[FloatArray, HorizonInputs]:
    """The check's problem: from 15 °C (envelope 12 °C), 0 °C ± 3 K outside, no sun, 300 W
    of gains, the band 16–24 °C for the first 7 h and 20–24 °C after: the violation is
    forced at first, then the least energy keeps the band."""
    n = settings.horizon
    hours = settings.dt_h * np.arange(n)
    low = np.where(hours < 7.0, 16.0, 20.0)
    inputs = HorizonInputs(
        start_s=0,
        t_out_c=-3.0 * np.cos(2.0 * np.pi * (hours - 3.0) / 24.0),
        ghi_wm2=np.zeros(n),
        q_int_w=np.full(n, 300.0),
        t_low_c=low,
        t_up_c=np.full(n, 24.0),
    )
    return np.array([15.0, 12.0]), inputs


def hot_inputs(settings: MPCSettings) -> tuple[FloatArray, HorizonInputs]:
    """The check's other problem: a house far above its band the whole horizon (34 °C, its
    envelope 30 °C, 15 °C outside, strong sun): every heating bound active and every
    upper comfort row violated, the case whose soft rows' pivots break a badly
    conditioned fast path (:func:`~service.core.mpc.fast.regularisation`)."""
    n = settings.horizon
    hours = settings.dt_h * np.arange(n)
    inputs = HorizonInputs(
        start_s=0,
        t_out_c=np.full(n, 15.0),
        ghi_wm2=np.maximum(0.0, 800.0 * np.sin(np.pi * (hours - 6.0) / 12.0)),
        q_int_w=np.full(n, 500.0),
        t_low_c=np.full(n, 20.0),
        t_up_c=np.full(n, 24.0),
    )
    return np.array([34.0, 30.0]), inputs


def check_cases(settings: MPCSettings) -> dict[str, tuple[FloatArray, HorizonInputs]]:
    """The problems a version's fast path is checked on against the reference, by name."""
    return {
        "the representative case": representative_inputs(settings),
        "the hot case": hot_inputs(settings),
    }


def disagreement(fast: Plan, reference: Plan) -> str | None:
    """Which check the fast plan fails against the reference's, or None.

    Asked only where the reference solved: the energy within
    :data:`ENERGY_AGREEMENT_REL` (relative, or 1e-3 kWh), the discomfort at most
    :data:`DISCOMFORT_AGREEMENT_KH` above the reference's.
    """
    if fast.status != OPTIMAL:
        return f"the fast path solved {fast.status}"
    gap_kwh = abs(fast.energy_kwh - reference.energy_kwh)
    if gap_kwh > max(ENERGY_AGREEMENT_REL * reference.energy_kwh, 1e-3):
        return (
            f"energy: {fast.energy_kwh:.4f} kWh against the reference's "
            f"{reference.energy_kwh:.4f} kWh, beyond {ENERGY_AGREEMENT_REL:.1%}"
        )
    if fast.cost is not None and reference.cost is not None:
        gap = abs(fast.cost - reference.cost)
        if gap > ENERGY_AGREEMENT_REL * abs(reference.cost) + 1e-6:
            return f"cost: {fast.cost:.4f} against the reference's {reference.cost:.4f}"
    if fast.discomfort_kh > reference.discomfort_kh + DISCOMFORT_AGREEMENT_KH:
        return (
            f"discomfort: {fast.discomfort_kh:.4f} Kh against the reference's "
            f"{reference.discomfort_kh:.4f} Kh"
        )
    return None
