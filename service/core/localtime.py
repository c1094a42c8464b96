"""Local clock time of UTC instants in a house's time zone, vectorised."""

from __future__ import annotations

from datetime import UTC, datetime
from zoneinfo import ZoneInfo

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]


def utc_offsets_s(time_s: IntArray, time_zone: str) -> IntArray:
    """The zone's UTC offset (seconds) at each instant.

    Offsets change only at daylight-saving transitions, so when the first
    and last instants of a sorted series share an offset and no transition
    lies between them (checked at every 12 h), all do; otherwise each
    instant is converted.
    """
    zone = ZoneInfo(time_zone)
    times = np.asarray(time_s, dtype=np.int64)
    if times.size == 0:
        return np.zeros(0, dtype=np.int64)

    def offset(t: int) -> int:
        delta = datetime.fromtimestamp(int(t), zone).utcoffset()
        return int(delta.total_seconds()) if delta is not None else 0

    first, last = int(times.min()), int(times.max())
    probes = range(first, last + 1, 43200)
    first_offset = offset(first)
    if offset(last) == first_offset and all(offset(t) == first_offset for t in probes):
        return np.full(times.shape, first_offset, dtype=np.int64)
    return np.array([offset(int(t)) for t in times], dtype=np.int64)


def local_clock(time_s: IntArray, time_zone: str) -> tuple[IntArray, IntArray]:
    """``(weekday, minute of the day)`` in local time; Monday is 0."""
    local = np.asarray(time_s, dtype=np.int64) + utc_offsets_s(time_s, time_zone)
    days = local // 86400
    # 1970-01-01 was a Thursday (weekday 3).
    return (days + 3) % 7, (local % 86400) // 60


def format_time(seconds: int) -> str:
    """An instant (UTC seconds since the epoch) as RFC 3339 in UTC, ``+00:00``."""
    return datetime.fromtimestamp(int(seconds), tz=UTC).isoformat()
