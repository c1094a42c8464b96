"""A time series of one house on the 15-min slot grid, in the units of the CSV.

Columns as in docs/design.md: ``t_in_c`` (the measured indoor temperature, NaN
where there is no measurement), ``t_out_c``, ``ghi_wm2``, ``q_heat_w`` (the
power applied over the slot that starts at the row's time), ``q_int_w``.
Times are UTC seconds since the epoch, one slot apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SLOT_S = 900
FOREVER_S = 2**62
"""The end of an open time range: later than any instant, and within a 64-bit integer."""
COLUMNS = ("t_in_c", "t_out_c", "ghi_wm2", "q_heat_w", "q_int_w")


@dataclass(frozen=True, slots=True)
class Series:
    """Samples of one house, one row per consecutive 15-min slot."""

    time_s: IntArray
    t_in_c: FloatArray
    t_out_c: FloatArray
    ghi_wm2: FloatArray
    q_heat_w: FloatArray
    q_int_w: FloatArray

    def __post_init__(self) -> None:
        n = self.time_s.shape[0]
        for name in COLUMNS:
            if getattr(self, name).shape != (n,):
                raise ValueError(f"{name}: expected shape ({n},), got {getattr(self, name).shape}")
        if n > 1 and not np.all(np.diff(self.time_s) == SLOT_S):
            raise ValueError("time_s: rows must be consecutive 15-min slots")

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def y(self) -> FloatArray:
        """The measured output ``Ti`` (°C), NaN where missing."""
        return self.t_in_c

    @property
    def u(self) -> FloatArray:
        """Model inputs ``[Ta °C, Qh kW, Qint kW, Isol W/m²]``, shape (N, 4)."""
        return np.column_stack(
            [self.t_out_c, self.q_heat_w / 1000.0, self.q_int_w / 1000.0, self.ghi_wm2]
        )

    def slice(self, start: int, stop: int) -> Series:
        """Rows ``start:stop``."""
        return Series(
            time_s=self.time_s[start:stop],
            **{name: getattr(self, name)[start:stop] for name in COLUMNS},
        )

    def split_days(self, days: float) -> tuple[Series, Series]:
        """The first ``days`` and the rest."""
        cut = round(days * 86400 / SLOT_S)
        return self.slice(0, cut), self.slice(cut, len(self))
