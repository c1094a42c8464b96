"""A plan, the MPC's decision over the horizon, and its key figures (see the package)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.core.horizon import HorizonInputs
from service.core.localtime import format_time
from service.core.prices import hour_offsets, hour_rows

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Plan:
    """One MPC decision over the horizon (see docs/design.md, "A plan")."""

    start_s: int
    x0: tuple[float, float]
    q_heat_w: FloatArray
    t_in_c: FloatArray
    t_low_c: FloatArray
    t_up_c: FloatArray
    status: str
    solve_time_s: float
    energy_kwh: float
    discomfort_kh: float
    parameter_version: int | None
    fallbacks: tuple[str, ...]
    detail: str = ""
    """Why the solver failed, when it raised; the caller logs it (once, not every slot)."""
    t_low_effective_c: FloatArray | None = None
    """The lower limit the plan held, with the back-off (°C); None without one."""
    t_up_effective_c: FloatArray | None = None
    """The upper limit the plan held, with its back-off (°C); None without one."""
    cost: float | None = None
    """``Σ p[j] dt Qh[j]`` over the slots with a known price; None without prices."""
    peak_kw: float | None = None
    """The plan's highest hourly mean power (kW, ``max M Qh``, electric for a heat pump);
    None without the peak term."""
    p_elec_w: FloatArray | None = None
    """The electric power of each slot (W, ``Qh / COP``) for a heat pump; None for
    resistance, whose electricity is its heat."""
    electricity_kwh: float | None = None
    """The plan's electricity over the horizon (kWh) for a heat pump; None for resistance
    (``energy_kwh``, the heat, is its electricity)."""

    @property
    def command_w(self) -> float:
        """The power to apply over the first slot."""
        return float(self.q_heat_w[0])

    def as_dict(self) -> dict[str, Any]:
        return {
            "start": format_time(self.start_s),
            "x0": list(self.x0),
            "q_heat_w": [round(float(v), 3) for v in self.q_heat_w],
            "t_in_c": [round(float(v), 4) for v in self.t_in_c],
            "t_low_c": [float(v) for v in self.t_low_c],
            "t_up_c": [float(v) for v in self.t_up_c],
            "status": self.status,
            "solve_time_s": self.solve_time_s,
            "energy_kwh": self.energy_kwh,
            "discomfort_kh": self.discomfort_kh,
            "parameter_version": self.parameter_version,
            "fallbacks": list(self.fallbacks),
        } | self._beyond_paper()

    def _beyond_paper(self) -> dict[str, Any]:
        """The keys of the optional inputs, present only when the plan had them."""
        out: dict[str, Any] = {}
        if self.t_low_effective_c is not None:
            out["t_low_effective_c"] = [round(float(v), 4) for v in self.t_low_effective_c]
        if self.t_up_effective_c is not None:
            out["t_up_effective_c"] = [round(float(v), 4) for v in self.t_up_effective_c]
        if self.cost is not None:
            out["cost"] = self.cost
        if self.peak_kw is not None:
            out["peak_kw"] = self.peak_kw
        if self.p_elec_w is not None:
            out["p_elec_w"] = [round(float(v), 3) for v in self.p_elec_w]
            out["electricity_kwh"] = self.electricity_kwh
        return out


def peak_kw(inputs: HorizonInputs, q_heat_w: FloatArray, dt_h: float) -> float:
    """The plan's highest hourly mean power (kW), the first hour's earlier energy included."""
    hours = hour_rows(inputs.start_s, q_heat_w.shape[0], dt_h)
    held = hour_offsets(hours.shape[0], inputs.peak_hour_used_kwh)
    return float((hours @ q_heat_w / 1000.0 + held).max())


def discomfort_kh(t_in_c: FloatArray, low: FloatArray, high: FloatArray, dt_h: float) -> float:
    """Kelvin-hours outside the band, each value standing for ``dt_h`` hours."""
    outside = np.maximum(low - t_in_c, 0.0) + np.maximum(t_in_c - high, 0.0)
    return float(outside.sum() * dt_h)
