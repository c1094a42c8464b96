"""Energy prices over the horizon: what a kWh costs in each slot, where it is known.

A price series is a step function: each price holds from its time until the
next one's (the last for as long as the spacing before it), as a tariff's
hourly or quarter-hourly prices do. The MPC weighs each slot's energy by

    w[j] = p[j] / p̄,   p̄ = mean |p[i]| over the slots i with a known price,

and ``w[j] = 1`` where the price is unknown (NaN): such a slot costs the
typical known price, so the objective is cost where prices are known and
energy where not, and its scale (hence the comfort penalty's priority) is
the paper's. Without prices, ``w = 1``: the paper's MPC exactly.

The day-ahead market publishes the next day's prices once a day (Nord Pool
at about 12:45 CET): before ``publish_hour`` local time the prices are
known to the end of today, from it to the end of tomorrow
(:func:`known_until_s`); a horizon of 24 h therefore always ends with some
slots of unknown price in the morning.

:func:`synthetic_day_ahead` is the documented series of the experiment when
no price file is given: hourly prices with a night trough and morning and
evening peaks around a daily level that wanders from day to day.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Final, Protocol
from zoneinfo import ZoneInfo

import numpy as np
from numpy.typing import NDArray

from service.core.series import SLOT_S

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

PUBLISH_HOUR: Final = 13
"""Local hour from which the next day's day-ahead prices are known."""


@dataclass(frozen=True, slots=True)
class PriceSeries:
    """Prices per kWh from each ``time_s`` (UTC seconds, increasing) until the next."""

    time_s: IntArray
    price_per_kwh: FloatArray

    def __post_init__(self) -> None:
        n = self.time_s.shape[0]
        if n == 0:
            raise ValueError("prices: at least one price is needed")
        if self.price_per_kwh.shape != (n,):
            shape = self.price_per_kwh.shape
            raise ValueError(f"price_per_kwh: expected shape ({n},), got {shape}")
        if np.any(np.diff(self.time_s) <= 0):
            raise ValueError("prices: times must increase")
        if not np.isfinite(self.price_per_kwh).all():
            raise ValueError("price_per_kwh: values must be finite")

    @property
    def end_s(self) -> int:
        """Where the last price stops holding: one spacing (or 15 min) after its time."""
        last = int(self.time_s[-1])
        spacing = int(self.time_s[-1] - self.time_s[-2]) if self.time_s.shape[0] > 1 else SLOT_S
        return last + spacing

    def at(self, times_s: IntArray) -> FloatArray:
        """The price in force at each of ``times_s``; NaN outside the series."""
        index = np.searchsorted(self.time_s, times_s, side="right") - 1
        inside = (index >= 0) & (times_s < self.end_s)
        out = np.full(times_s.shape, np.nan)
        out[inside] = self.price_per_kwh[index[inside]]
        return out


def known_until_s(now_s: int, time_zone: str, publish_hour: int = PUBLISH_HOUR) -> int:
    """The end of the prices known at ``now_s``: tomorrow's midnight, or the day after's
    from ``publish_hour`` local time on (UTC seconds)."""
    zone = ZoneInfo(time_zone)
    local = datetime.fromtimestamp(now_s, tz=zone)
    days = 2 if local.hour >= publish_hour else 1
    end = datetime.combine(local.date() + timedelta(days=days), datetime.min.time(), tzinfo=zone)
    return int(end.timestamp())


def horizon_prices(
    prices: PriceSeries, starts_s: IntArray, known_until: int | None = None
) -> FloatArray:
    """The prices of the slots starting at ``starts_s``; NaN where not (yet) known."""
    out = prices.at(starts_s)
    if known_until is not None:
        out[starts_s >= known_until] = np.nan
    return out


def energy_weights(price_per_kwh: FloatArray | None, slots: int) -> FloatArray:
    """``w`` of the module docstring, shape (slots,): ones without a known price."""
    weights = np.ones(slots)
    if price_per_kwh is None:
        return weights
    known = np.isfinite(price_per_kwh)
    if not known.any():
        return weights
    typical = float(np.mean(np.abs(price_per_kwh[known])))
    weights[known] = price_per_kwh[known] / typical if typical > 0 else 0.0
    return weights


def slot_cost(price_per_kwh: FloatArray | None, q_heat_w: FloatArray, dt_h: float) -> float | None:
    """``Σ p[j] dt Qh[j] / 1000`` over the slots with a known price; None without prices."""
    if price_per_kwh is None:
        return None
    known = np.isfinite(price_per_kwh)
    return float(np.sum(price_per_kwh[known] * q_heat_w[known]) * dt_h / 1000.0)


def synthetic_day_ahead(
    start_s: int, days: int, time_zone: str, *, mean_per_kwh: float = 1.0, seed: int = 0
) -> PriceSeries:
    """A day-ahead-like hourly series (the experiment's, when no file is given).

    ``p(h, d) = m · L[d] · (1 + S(h))`` with ``h`` the local hour: the daily
    level ``L`` is log-normal around 1 (an AR(1) of the log, coefficient 0.7,
    innovations of 0.2), the shape ``S`` a night trough (−35 % from 00:00 to
    05:00) and peaks in the morning (+40 % 07:00–09:00) and the evening
    (+50 % 17:00–20:00), a winter day on the Nordic market in outline. The
    level ``m`` is per kWh in whatever currency; seeded, so runs repeat.
    """
    rng = np.random.default_rng(seed)
    hours = start_s + 3600 * np.arange(24 * days, dtype=np.int64)
    zone = ZoneInfo(time_zone)
    local_hour = np.array([datetime.fromtimestamp(int(t), tz=zone).hour for t in hours])
    shape = np.zeros(hours.shape)
    shape[(local_hour >= 0) & (local_hour < 5)] = -0.35
    shape[(local_hour >= 7) & (local_hour < 9)] = 0.40
    shape[(local_hour >= 17) & (local_hour < 20)] = 0.50
    log_level = np.zeros(days)
    for d in range(1, days):
        log_level[d] = 0.7 * log_level[d - 1] + rng.normal(0.0, 0.2)
    level = np.exp(log_level)[np.arange(hours.shape[0]) // 24]
    return PriceSeries(time_s=hours, price_per_kwh=mean_per_kwh * level * (1.0 + shape))


def run_cost(prices: PriceSeries, time_s: IntArray, q_heat_w: FloatArray) -> float:
    """What the heating of a run cost: ``Σ p(t_k) · Qh[k] · 15 min`` over the slots with a
    price (the slots are 15 min, ``time_s`` their starts)."""
    price = prices.at(np.asarray(time_s, dtype=np.int64))
    known = np.isfinite(price)
    return float(np.sum(price[known] * q_heat_w[known]) * 0.25 / 1000.0)


def peak_hour_kw(time_s: IntArray, q_heat_w: FloatArray) -> float:
    """The highest mean power over a clock hour (kW), as grid tariffs measure a peak."""
    if q_heat_w.shape[0] == 0:
        return 0.0
    hour = np.asarray(time_s, dtype=np.int64) // 3600
    _, group = np.unique(hour, return_inverse=True)
    energy_wh = np.bincount(group, weights=q_heat_w * 0.25)
    return float(energy_wh.max() / 1000.0)


def hour_rows(start_s: int, slots: int, dt_h: float) -> FloatArray:
    """``M`` (H, slots): ``M @ Qh`` is each clock hour's mean power over the horizon.

    ``M[h, j] = dt_h`` for the slots j starting in the h-th clock hour the
    horizon touches (``H = ⌈slots · dt_h⌉ + 1`` rows, the unused ones zero):
    a whole hour's row is its mean power, the partial hours at the horizon's
    ends count only their slots in it (what the horizon does not plan is
    taken as none), so they never bind harder than the whole hours.
    Measured on the closed loop of tests/core/test_closed_loop_setpoint.py
    (w = 3): a realised peak of 1.95 kW after the warm-up, against 3.03 kW
    with a partial hour's row the mean of its slots in the horizon (which
    lets the first slot alone set ``P`` for the rest of the horizon).
    """
    rows = int(np.ceil(slots * dt_h)) + 1
    starts = start_s + np.round(3600.0 * dt_h * np.arange(slots)).astype(np.int64)
    hour = starts // 3600
    index = hour - hour[0]
    out = np.zeros((rows, slots))
    out[index, np.arange(slots)] = dt_h
    return out


def hour_offsets(rows: int, used_kwh: float) -> FloatArray:
    """``c`` (rows,): what the hours already hold before the horizon, as mean power (kW).

    The first hour's is the energy used in it before the first slot
    (``used_kwh`` over one hour), so that ``M Qh + c`` is that hour's true
    mean power; the later hours hold nothing yet.
    """
    out = np.zeros(rows)
    out[0] = used_kwh
    return out


class PriceRow(Protocol):
    """A price of a kWh from ``time`` (an aware datetime) until the next row's time."""

    @property
    def time(self) -> datetime: ...
    @property
    def price_per_kwh(self) -> float: ...


def price_slots(rows: Sequence[PriceRow]) -> list[tuple[int, float]]:
    """Each 15-min slot the rows cover with its price: a row holds until the next row's time,
    the last for the spacing before it (one slot when it is alone). Slots in UTC seconds."""
    times = [int(r.time.timestamp()) for r in rows]
    spacing = times[-1] - times[-2] if len(times) > 1 else SLOT_S
    ends = [*times[1:], times[-1] + spacing]
    return [
        (slot, row.price_per_kwh)
        for row, start, end in zip(rows, times, ends, strict=True)
        for slot in range(start, end, SLOT_S)
    ]
