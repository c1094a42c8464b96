"""What the MPC needs over its horizon: weather, internal gains and the band.

Forecasts come at whatever times their source gives and are resampled
linearly to the starts of the horizon's slots (a slot's input holds over
the slot, as in the model). Where no forecast covers a slot, the documented
fallback is persistence: the weather recorded 24 h before that slot, from
the house's own history; where the history does not reach back either, the
last value known is held. A plan built on either says so in its fallbacks.
Internal gains come from the forecast when it carries them, else from the
residential profile.

Two optional inputs go beyond the paper. ``backoff_k`` (K, one per slot) is
the margin the MPC keeps above the lower comfort limit, a chance constraint
learned from the model's own errors (:mod:`service.core.backoff`); the
limit the plan holds is then ``min(T_low + backoff, T_up)``
(:attr:`HorizonInputs.t_low_effective_c`); ``backoff_up_k`` likewise lowers
the upper limit, never below the lower one (``t_up_effective_c``). ``price_per_kwh`` (one per slot,
NaN where unknown) turns the energy term into a cost where prices are known
(:mod:`service.core.prices`). ``peak_weight_per_kw`` adds the horizon's peak
hour to the objective (:mod:`service.core.mpc`), for grid tariffs that charge
the month's highest hourly peaks. ``cop`` and ``q_heat_max_w`` (one per slot)
are a heat pump's, from the forecast's outdoor temperature
(:mod:`service.core.heat_source`): the objective weighs each slot's heat by
``1 / COP`` and bounds it by the pump's limit. Without any of them, the inputs
are the paper's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.core.comfort import ComfortSchedule, Override
from service.core.gains import GainsProfile
from service.core.series import SLOT_S, Series

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

PERSISTENCE = "forecast_persistence"
HELD_LAST_VALUE = "forecast_last_value_held"


@dataclass(frozen=True, slots=True)
class Forecast:
    """Weather forecast samples; ``q_int_w`` is optional."""

    time_s: IntArray
    t_out_c: FloatArray
    ghi_wm2: FloatArray
    q_int_w: FloatArray | None = None

    def __post_init__(self) -> None:
        n = self.time_s.shape[0]
        if n and np.any(np.diff(self.time_s) <= 0):
            raise ValueError("forecast: times must increase")
        for name in ("t_out_c", "ghi_wm2", "q_int_w"):
            value = getattr(self, name)
            if value is not None and value.shape != (n,):
                raise ValueError(f"forecast {name}: expected shape ({n},), got {value.shape}")
            if value is not None and not np.isfinite(value).all():
                raise ValueError(f"forecast {name}: values must be finite")


@dataclass(frozen=True, slots=True)
class HorizonInputs:
    """Inputs over N slots from ``start_s``; the band is at the end of each slot."""

    start_s: int
    t_out_c: FloatArray
    ghi_wm2: FloatArray
    q_int_w: FloatArray
    t_low_c: FloatArray
    t_up_c: FloatArray
    fallbacks: tuple[str, ...] = ()
    backoff_k: FloatArray | None = None
    """The margin above ``t_low_c`` (K, ≥ 0, shape (N,)), or None for the paper's limit."""
    price_per_kwh: FloatArray | None = None
    """The price of energy in each slot (shape (N,), NaN where unknown), or None."""
    backoff_up_k: FloatArray | None = None
    """The margin below ``t_up_c`` (K, ≥ 0, shape (N,)), or None for the paper's limit."""
    peak_weight_per_kw: float | None = None
    """The weight of the horizon's peak hour (kWh of the energy term per kW), or None."""
    peak_hour_used_kwh: float = 0.0
    """The heating energy already used in the first slot's clock hour before it (kWh)."""
    cop: FloatArray | None = None
    """The heat source's COP in each slot (≥ 1, shape (N,)), or None for resistance (1):
    the MPC's objective is then electricity (:mod:`service.core.heat_source`)."""
    q_heat_max_w: FloatArray | None = None
    """The most heat the source gives in each slot (W, > 0, shape (N,)), or None for the
    settings' ``q_max_w`` in every slot."""

    def __post_init__(self) -> None:
        n = self.slots
        for name in ("backoff_k", "price_per_kwh", "backoff_up_k", "cop", "q_heat_max_w"):
            value = getattr(self, name)
            if value is not None and value.shape != (n,):
                raise ValueError(f"{name}: expected shape ({n},), got {value.shape}")
        for name in ("backoff_k", "backoff_up_k"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value).all() and (value >= 0).all()):
                raise ValueError(f"{name}: values must be finite and non-negative")
        if self.price_per_kwh is not None and np.isinf(self.price_per_kwh).any():
            raise ValueError("price_per_kwh: values must be finite or NaN (unknown)")
        if self.cop is not None and not (np.isfinite(self.cop).all() and (self.cop >= 1).all()):
            raise ValueError("cop: values must be finite and at least 1")
        limit = self.q_heat_max_w
        if limit is not None and not (np.isfinite(limit).all() and (limit > 0).all()):
            raise ValueError("q_heat_max_w: values must be finite and positive")
        weight = self.peak_weight_per_kw
        if weight is not None and not (np.isfinite(weight) and weight >= 0):
            raise ValueError("peak_weight_per_kw: must be finite and non-negative")
        used = self.peak_hour_used_kwh
        if not (np.isfinite(used) and used >= 0):
            raise ValueError("peak_hour_used_kwh: must be finite and non-negative")

    @property
    def slots(self) -> int:
        return int(self.t_out_c.shape[0])

    @property
    def t_low_effective_c(self) -> FloatArray:
        """The lower limit the MPC holds: ``min(T_low + backoff, T_up)`` (°C, shape (N,)).

        The band is never inverted, so the reference's one slack per slot
        still serves both limits.
        """
        if self.backoff_k is None:
            return self.t_low_c
        return np.minimum(self.t_low_c + self.backoff_k, self.t_up_c)

    @property
    def t_up_effective_c(self) -> FloatArray:
        """The upper limit the MPC holds: ``max(T_up − backoff_up, T_low')`` (°C, shape (N,))."""
        if self.backoff_up_k is None:
            return self.t_up_c
        return np.maximum(self.t_up_c - self.backoff_up_k, self.t_low_effective_c)

    def disturbances(self) -> FloatArray:
        """Model inputs other than heating, ``[Ta, Qint kW, Isol]``, shape (N, 3)."""
        return np.column_stack([self.t_out_c, self.q_int_w / 1000.0, self.ghi_wm2])


def slot_starts(start_s: int, slots: int) -> IntArray:
    return start_s + SLOT_S * np.arange(slots, dtype=np.int64)


def build_inputs(
    start_s: int,
    slots: int,
    *,
    time_zone: str,
    schedule: ComfortSchedule,
    overrides: Sequence[Override] = (),
    forecast: Forecast | None = None,
    history: Series | None = None,
    gains: GainsProfile | None = None,
) -> HorizonInputs:
    """Assemble the horizon from ``start_s`` (a slot start) over ``slots`` slots."""
    if start_s % SLOT_S:
        raise ValueError(f"start_s: {start_s} is not on the 15-min grid")
    starts = slot_starts(start_s, slots)
    fallbacks: list[str] = []
    t_out = np.full(slots, np.nan)
    ghi = np.full(slots, np.nan)
    q_int = None
    if forecast is not None and forecast.time_s.shape[0] >= 1:
        covered = (starts >= forecast.time_s[0]) & (starts <= forecast.time_s[-1])
        t_out[covered] = np.interp(starts[covered], forecast.time_s, forecast.t_out_c)
        ghi[covered] = np.interp(starts[covered], forecast.time_s, forecast.ghi_wm2)
        if forecast.q_int_w is not None and covered.all():
            q_int = np.interp(starts, forecast.time_s, forecast.q_int_w)
    missing = np.isnan(t_out)
    if missing.any():
        fallbacks.append(PERSISTENCE)
        held = _persist(starts[missing], history)
        if held is None:
            fallbacks.append(HELD_LAST_VALUE)
            t_out[missing], ghi[missing] = _last_known(forecast, history)
        else:
            t_out[missing], ghi[missing] = held
    if q_int is None:
        q_int = (gains or GainsProfile()).q_int_w(starts, time_zone)
    low, high = schedule.band(starts + SLOT_S, time_zone, overrides)
    return HorizonInputs(
        start_s=start_s,
        t_out_c=t_out,
        ghi_wm2=ghi,
        q_int_w=q_int,
        t_low_c=low,
        t_up_c=high,
        fallbacks=tuple(fallbacks),
    )


def _persist(times: IntArray, history: Series | None) -> tuple[FloatArray, FloatArray] | None:
    """The weather a day (or whole days) before ``times``, from ``history``."""
    if history is None or len(history) < 96:
        return None
    day = 96 * SLOT_S
    last = int(history.time_s[-1])
    # Go back whole days until the instant lies within the recorded day.
    back = np.maximum(1, -(-(times - last) // day))
    source = times - back * day
    index = (source - int(history.time_s[0])) // SLOT_S
    if np.any(index < 0):
        return None
    return history.t_out_c[index], history.ghi_wm2[index]


def _last_known(forecast: Forecast | None, history: Series | None) -> tuple[float, float]:
    if forecast is not None and forecast.time_s.shape[0]:
        return float(forecast.t_out_c[-1]), 0.0
    if history is not None and len(history):
        return float(history.t_out_c[-1]), 0.0
    return 0.0, 0.0
