"""A simulated house that is a 3R2C model itself, with process and sensor noise.

The test plant of the project: its true parameters are known, so that
identification and control can be checked against them. Each 15-min slot
it applies ``x[k+1] = F x[k] + G u[k] + w[k]`` with ``w ~ N(0, Q)``, ``Q`` the
effect of heat flows nobody measures (occupants, doors, wind and sun on the
facades; see :func:`~service.core.model.process_noise_cov`), and measures
``y[k] = Ti[k] + v[k]`` with ``v ~ N(0, σ²)``. Parameters may change over
time (a schedule of parameter sets) to emulate a house that drifts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from service.core.gains import GainsProfile
from service.core.horizon import Forecast
from service.core.model import (
    DEFAULT_DISTURBANCE_KW,
    DEFAULT_MEASUREMENT_STD_C,
    DiscreteModel,
    Params3R2C,
    process_noise_cov,
)
from service.core.model import (
    EXAMPLE_HOUSE as EXAMPLE_HOUSE,  # the simulator's house, as its callers know it
)
from service.core.plant import Measurement
from service.core.series import SLOT_S, Series
from service.sim.prbs import prbs
from service.sim.weather import Weather, synthetic_weather

EXAMPLE_START_S = 1763856000  # 2025-11-23T00:00Z, the paper's PRBS week
PRBS_HIGH_W = 1600.0
SAFETY_HIGH_C = 25.0
SAFETY_LOW_C = 17.0


@dataclass(frozen=True, slots=True)
class Change:
    """From ``at_s`` on, the plant follows ``params``."""

    at_s: int
    params: Params3R2C


class RCPlant:
    """A 3R2C house driven slot by slot: :meth:`measure`, then :meth:`apply`."""

    def __init__(
        self,
        params: Params3R2C,
        weather: Weather,
        q_int_w: np.ndarray,
        rng: np.random.Generator,
        *,
        x0: tuple[float, float] = (20.0, 15.0),
        disturbance_kw: tuple[float, float] = DEFAULT_DISTURBANCE_KW,
        measurement_std_c: float = DEFAULT_MEASUREMENT_STD_C,
        changes: Sequence[Change] = (),
    ):
        self.weather = weather
        self.q_int_w = np.asarray(q_int_w, dtype=float)
        self.rng = rng
        self.x = np.array(x0, dtype=float)
        self.disturbance_kw = disturbance_kw
        self.measurement_std_c = measurement_std_c
        self.k = 0
        self._schedule = sorted(((c.at_s, c.params) for c in changes), key=lambda c: c[0])
        self._follow(params)

    def _follow(self, params: Params3R2C) -> None:
        self.params = params
        self._model: DiscreteModel = params.discretise()
        self._process_std_c = np.sqrt(np.diag(process_noise_cov(params, self.disturbance_kw)))

    @property
    def time_s(self) -> int:
        return int(self.weather.time_s[self.k])

    def measure(self) -> Measurement:
        """The readings at the start of the current slot; the indoor one is noisy."""
        k = self.k
        return Measurement(
            time_s=self.time_s,
            t_in_c=float(self.x[0] + self.rng.normal(0.0, self.measurement_std_c)),
            t_out_c=float(self.weather.t_out_c[k]),
            ghi_wm2=float(self.weather.ghi_wm2[k]),
            q_int_w=float(self.q_int_w[k]),
        )

    def apply(self, q_heat_w: float) -> float:
        """Heat with ``q_heat_w`` over the current slot and move to the next."""
        while self._schedule and self._schedule[0][0] <= self.time_s:
            self._follow(self._schedule.pop(0)[1])
        k = self.k
        u = np.array(
            [
                self.weather.t_out_c[k],
                q_heat_w / 1000.0,
                self.q_int_w[k] / 1000.0,
                self.weather.ghi_wm2[k],
            ]
        )
        w = self.rng.normal(0.0, 1.0, 2) * self._process_std_c
        self.x = self._model.F @ self.x + self._model.G @ u + w
        self.k += 1
        return q_heat_w

    def forecast(self, start_s: int, slots: int) -> Forecast:
        """A perfect forecast from the plant's own weather and internal gains."""
        k = (start_s - int(self.weather.time_s[0])) // SLOT_S
        stop = min(k + slots, self.weather.time_s.shape[0])
        return Forecast(
            time_s=self.weather.time_s[k:stop],
            t_out_c=self.weather.t_out_c[k:stop],
            ghi_wm2=self.weather.ghi_wm2[k:stop],
            q_int_w=self.q_int_w[k:stop],
        )


DRIFTED_HOUSE = EXAMPLE_HOUSE.with_values(Ai=7.0, UAinf=0.045)
"""The example house with more sun through its windows and a leakier envelope."""


def drifting_example_plant(
    start_s: int, days: float, drift_after_days: float, *, seed: int = 3
) -> RCPlant:
    """The example house under synthetic weather, turning into :data:`DRIFTED_HOUSE`.

    Weather and gains cover ``days`` plus two, so that forecasts reach past the end.
    """
    times = start_s + SLOT_S * np.arange(round((days + 2) * 96), dtype=np.int64)
    rng = np.random.default_rng(seed)
    return RCPlant(
        EXAMPLE_HOUSE,
        synthetic_weather(times, rng),
        GainsProfile().q_int_w(times, "Europe/Oslo"),
        rng,
        changes=[Change(start_s + round(drift_after_days * 86400), DRIFTED_HOUSE)],
    )


def example_series(
    days: float = 14.0,
    seed: int = 1,
    *,
    params: Params3R2C = EXAMPLE_HOUSE,
    start_s: int = EXAMPLE_START_S,
    time_zone: str = "Europe/Oslo",
) -> Series:
    """Example training data: the example house under a safety-limited PRBS, seeded.

    The radiators follow a PRBS (order 8, clocked hourly) between 0 and
    1600 W, overridden off above 25 °C and on below 17 °C, as a real PRBS
    week would be run in an occupied house.
    """
    n = round(days * 86400 / SLOT_S)
    rng = np.random.default_rng(seed)
    time_s = start_s + SLOT_S * np.arange(n + 1, dtype=np.int64)
    weather = synthetic_weather(time_s, rng)
    q_int = GainsProfile().q_int_w(time_s, time_zone)
    plant = RCPlant(params, weather, q_int, rng)
    excitation = prbs(n, order=8, clock=4, state=1 + seed % 255)
    t_in = np.empty(n)
    q_heat = np.empty(n)
    for k in range(n):
        t_in[k] = plant.measure().t_in_c
        high = bool(excitation[k])
        if t_in[k] > SAFETY_HIGH_C:
            high = False
        elif t_in[k] < SAFETY_LOW_C:
            high = True
        q_heat[k] = PRBS_HIGH_W if high else 0.0
        plant.apply(q_heat[k])
    return Series(
        time_s=time_s[:n],
        t_in_c=t_in,
        t_out_c=weather.t_out_c[:n],
        ghi_wm2=weather.ghi_wm2[:n],
        q_heat_w=q_heat,
        q_int_w=q_int[:n],
    )
