"""Horizons of the MPC's inputs for the core's tests: forecasts, comfort, prices."""

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np

from service.core.comfort import ComfortSchedule
from service.core.horizon import Forecast, HorizonInputs, build_inputs
from service.core.series import SLOT_S

START = 1763856000  # 2025-11-23T00:00Z, a Sunday, 01:00 in Oslo


def horizon(t_out_c: float = 0.0, start: int = START, seed: int = 0) -> HorizonInputs:
    """96 slots from ``start``: a noisy outdoor temperature around ``t_out_c``, some sun."""
    rng = np.random.default_rng(seed)
    times = start + 900 * np.arange(120, dtype=np.int64)
    forecast = Forecast(
        times,
        t_out_c + rng.normal(0.0, 1.0, 120),
        np.clip(rng.normal(80.0, 80.0, 120), 0.0, None),
    )
    return build_inputs(
        start, 96, time_zone="Europe/Oslo", schedule=ComfortSchedule(), forecast=forecast
    )


def inputs_at(slot_s: int, t_out_c: float = 0.0) -> HorizonInputs:
    """96 slots from ``slot_s`` at a steady ``t_out_c`` and no sun."""
    n = 96
    forecast = Forecast(
        time_s=slot_s + SLOT_S * np.arange(n + 1, dtype=np.int64),
        t_out_c=np.full(n + 1, t_out_c),
        ghi_wm2=np.zeros(n + 1),
    )
    return build_inputs(
        slot_s, n, time_zone="Europe/Oslo", schedule=ComfortSchedule(), forecast=forecast
    )


def cheap_nights(inputs: HorizonInputs) -> np.ndarray:
    """Prices 0.5 from 23:00 to 06:00 local time, 2.0 else, unknown after 20 h."""
    starts = inputs.start_s + 900 * np.arange(inputs.slots)
    hour = np.array(
        [datetime.fromtimestamp(int(t), tz=ZoneInfo("Europe/Oslo")).hour for t in starts]
    )
    price = np.where((hour >= 23) | (hour < 6), 0.5, 2.0)
    price[80:] = np.nan
    return price
