"""The comfort band: a weekly schedule in the house's local time, with overrides.

The paper's band, the default: 20–24 °C, with the lower limit set back to
16 °C from 23:00 to 07:00. A schedule is a base band and periods that
replace it on chosen weekdays between two local clock times (a period may
run past midnight: it then belongs to the day it starts). An override
replaces the band between two UTC instants, over whatever the schedule says.
Local time is the house's time zone, daylight saving included.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from service.core.localtime import local_clock

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
ALL_DAYS = (0, 1, 2, 3, 4, 5, 6)
"""Weekdays, Monday = 0 as in :meth:`datetime.weekday`."""


class ComfortError(ValueError):
    """A schedule or override that cannot be used."""


CLOCK = re.compile(r"([0-9]{2}):([0-9]{2})")
"""``HH:MM`` in ASCII digits: not ``-0:30``, ``7:00`` or other scripts' digits."""


def _minutes(clock: str) -> int:
    match = CLOCK.fullmatch(clock)
    if match is None:
        raise ComfortError(f"{clock!r} is not a clock time HH:MM")
    hours, minutes = int(match[1]), int(match[2])
    value = hours * 60 + minutes
    if not value <= 24 * 60 or not minutes < 60:
        raise ComfortError(f"{clock!r} is not a clock time between 00:00 and 24:00")
    return value


def _check_band(low: float, high: float, where: str) -> None:
    if not (np.isfinite(low) and np.isfinite(high)):
        raise ComfortError(f"{where}: the band must be finite, got {low}–{high} °C")
    if low > high:
        raise ComfortError(f"{where}: the lower limit {low} °C is above the upper {high} °C")
    if not (low >= 5.0 and high <= 35.0):
        raise ComfortError(f"{where}: {low}–{high} °C is outside 5–35 °C")


@dataclass(frozen=True, slots=True)
class Period:
    """From ``start`` to ``end`` (local ``HH:MM``) on ``days``, the band is ``low``–``high``."""

    start: str
    end: str
    low_c: float
    high_c: float
    days: tuple[int, ...] = ALL_DAYS

    def __post_init__(self) -> None:
        if _minutes(self.start) == _minutes(self.end):
            raise ComfortError(f"period {self.start}–{self.end}: start and end are the same")
        if (
            not self.days
            or any(d not in ALL_DAYS for d in self.days)
            or len(set(self.days)) != len(self.days)
        ):
            raise ComfortError(
                f"period {self.start}–{self.end}: days must be distinct, among 0..6 (Mon..Sun)"
            )
        _check_band(self.low_c, self.high_c, f"period {self.start}–{self.end}")

    def covers(self, weekday: IntArray, minute: IntArray) -> NDArray[np.bool_]:
        """Which (weekday, minute-of-day) pairs the period covers."""
        start, end = _minutes(self.start), _minutes(self.end)
        on_day = np.isin(weekday, self.days)
        if start < end:
            return np.asarray(on_day & (minute >= start) & (minute < end))
        # Past midnight: the evening of a listed day, or the morning after it.
        day_before = np.isin((weekday - 1) % 7, self.days)
        return np.asarray((on_day & (minute >= start)) | (day_before & (minute < end)))


@dataclass(frozen=True, slots=True)
class Override:
    """The band ``low``–``high`` from ``start_s`` to ``end_s`` (UTC seconds)."""

    start_s: int
    end_s: int
    low_c: float
    high_c: float

    def __post_init__(self) -> None:
        if self.end_s <= self.start_s:
            raise ComfortError("override: it must end after it starts")
        _check_band(self.low_c, self.high_c, "override")


@dataclass(frozen=True, slots=True)
class ComfortSchedule:
    """A weekly comfort band in local time; the default is the paper's."""

    low_c: float = 20.0
    high_c: float = 24.0
    periods: tuple[Period, ...] = field(default=(Period("23:00", "07:00", 16.0, 24.0),))

    def __post_init__(self) -> None:
        _check_band(self.low_c, self.high_c, "schedule")

    def band(
        self, time_s: NDArray[np.int64], time_zone: str, overrides: Sequence[Override] = ()
    ) -> tuple[FloatArray, FloatArray]:
        """The band ``(low, high)`` (°C) in force at the UTC instants ``time_s``.

        The last matching period wins; an override wins over the schedule.
        """
        low = np.full(time_s.shape[0], self.low_c)
        high = np.full(time_s.shape[0], self.high_c)
        weekday, minute = local_clock(time_s, time_zone)
        for period in self.periods:
            inside = period.covers(weekday, minute)
            low[inside] = period.low_c
            high[inside] = period.high_c
        for override in overrides:
            inside = (time_s >= override.start_s) & (time_s < override.end_s)
            low[inside] = override.low_c
            high[inside] = override.high_c
        return low, high
