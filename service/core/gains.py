"""Internal heat gains of a dwelling from a standard residential profile.

After SN/TS 3031:2016 (Norwegian energy calculation standard), normative
values for a detached house (småhus), per m² of heated floor: lighting
1.95 W/m² and the heat released by appliances 1.80 W/m² during the
operating hours 07:00–23:00 local time, and occupants 1.50 W/m² around the
clock. The house's own clock decides the hours, daylight saving included.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.core.localtime import utc_offsets_s

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class GainsProfile:
    floor_area_m2: float = 160.0
    lighting_w_m2: float = 1.95
    appliances_w_m2: float = 1.80
    occupants_w_m2: float = 1.50
    day_start_h: int = 7
    day_end_h: int = 23

    def q_int_w(self, time_s: NDArray[np.int64], time_zone: str) -> FloatArray:
        """Internal gains (W) over the slots that start at ``time_s`` (UTC seconds)."""
        hours = local_hours(time_s, time_zone)
        day = (hours >= self.day_start_h) & (hours < self.day_end_h)
        per_m2 = self.occupants_w_m2 + day * (self.lighting_w_m2 + self.appliances_w_m2)
        return np.asarray(per_m2 * self.floor_area_m2, dtype=float)


def local_hours(time_s: NDArray[np.int64], time_zone: str) -> FloatArray:
    """Local clock time in hours (0 ≤ h < 24) of UTC seconds, in ``time_zone``."""
    local = np.asarray(time_s, dtype=np.int64) + utc_offsets_s(time_s, time_zone)
    return np.asarray((local % 86400) / 3600.0)
