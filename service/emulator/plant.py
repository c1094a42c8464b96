"""The EnergyPlus house as a :class:`~service.core.plant.Plant`, and its local controllers."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import UTC, date, datetime, timedelta
from pathlib import Path

import numpy as np

from service.core.comfort import ComfortSchedule
from service.core.horizon import Forecast
from service.core.local_control import OnOffThermostat, PIController
from service.core.plant import Measurement
from service.core.series import SLOT_S, Series
from service.emulator.eplus import LockStep, Observation
from service.emulator.epw import Epw, read_epw
from service.emulator.house import HouseSpec, house_idf
from service.sim.prbs import prbs

TIMESTEPS_PER_HOUR = 12


@dataclass(frozen=True, slots=True)
class ForecastError:
    """Errors of a day-ahead weather forecast, growing with the lead time.

    The outdoor temperature is off by a random walk whose standard deviation
    reaches ``t_out_std_24h_c`` a day ahead; the irradiance by a factor
    ``exp(w)`` whose ``w`` does the same with ``ghi_log_std_24h``; the first
    slot is exact (it is being measured). Each forecast (each issue time)
    draws its own errors from ``seed`` and the issue time, so runs repeat.
    """

    t_out_std_24h_c: float = 1.5
    ghi_log_std_24h: float = 0.5
    seed: int = 0

    def apply(
        self, t_out_c: np.ndarray, ghi_wm2: np.ndarray, issued_s: int
    ) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng([self.seed, issued_s // SLOT_S])
        n = t_out_c.shape[0]
        growth = np.sqrt(np.arange(n) / 96.0)
        walk = np.cumsum(rng.normal(0.0, 1.0, (2, n)), axis=1) / np.sqrt(np.arange(1, n + 1))
        walk[:, 0] = 0.0
        t_err = self.t_out_std_24h_c * growth * walk[0]
        g_err = np.exp(self.ghi_log_std_24h * growth * walk[1])
        return t_out_c + t_err, ghi_wm2 * g_err


class EmulationEndedError(RuntimeError):
    """The run period is over: the plant has no next slot."""


class EnergyPlusPlant:
    """The emulated house from ``start`` (local standard midnight) to ``end`` (inclusive).

    The indoor reading is the volume-averaged air temperature of the zones,
    rounded to the sensor's resolution (0.1 K); outdoor temperature and
    irradiance are what the engine applies at the slot's start.
    """

    def __init__(
        self,
        epw_path: Path,
        start: date,
        end: date,
        *,
        spec: HouseSpec | None = None,
        folder: Path | None = None,
        time_zone: str = "Europe/Oslo",
        sensor_resolution_c: float = 0.1,
        forecast_error: ForecastError | None = None,
    ):
        self.sensor_resolution_c = sensor_resolution_c
        self.forecast_error = forecast_error
        self.epw: Epw = read_epw(epw_path)
        # EnergyPlus places the house where the weather file says; so do the forecasts.
        self.spec = replace(
            spec or HouseSpec(),
            latitude_deg=self.epw.latitude_deg,
            longitude_deg=self.epw.longitude_deg,
            utc_offset_h=self.epw.utc_offset_h,
        )
        leap_days = [
            d
            for d in (start + timedelta(days=i) for i in range((end - start).days + 1))
            if (d.month, d.day) == (2, 29)
        ]
        if leap_days:
            raise ValueError(
                f"{start}..{end} holds {leap_days[0]}: a typical-year weather file has no "
                "29 February and EnergyPlus would skip it; choose a period without it"
            )
        self.time_zone = time_zone
        self._own_folder = folder is None
        self.folder = Path(tempfile.mkdtemp(prefix="heatmpc-eplus-")) if folder is None else folder
        self.folder.mkdir(parents=True, exist_ok=True)
        idf = self.folder / "house.idf"
        idf.write_text(house_idf(self.spec, start, end, TIMESTEPS_PER_HOUR), encoding="utf-8")
        local_midnight = datetime(start.year, start.month, start.day, tzinfo=UTC)
        self.start_s = int(local_midnight.timestamp() - self.spec.utc_offset_h * 3600)
        self.end_s = self.start_s + ((end - start).days + 1) * 86400
        self._run = LockStep(
            idf, epw_path, self.folder, self.spec.radiator_share, q_max_w=self.spec.q_max_w
        )
        self._observation: Observation | None = self._run.start()
        self.applied_kwh = 0.0

    @property
    def time_s(self) -> int:
        if self._observation is None:
            raise EmulationEndedError("the emulated period is over")
        return self.start_s + self._observation.step * 3600 // TIMESTEPS_PER_HOUR

    def q_int_w(self, time_s: np.ndarray) -> np.ndarray:
        """The internal gains the model applies: the profile, in local standard time."""
        standard_time = f"Etc/GMT{-round(self.spec.utc_offset_h):+d}"  # POSIX signs are inverted
        return self.spec.gains.q_int_w(np.asarray(time_s, dtype=np.int64), standard_time)

    def measure(self) -> Measurement:
        if self._observation is None:
            if self._run.error is not None:
                raise EmulationEndedError(f"EnergyPlus stopped: {self._run.error}")
            raise EmulationEndedError("the emulated period is over")
        t = self.time_s
        t_in = self._observation.t_in_c
        if self.sensor_resolution_c > 0:  # a room sensor reports in steps of its resolution
            t_in = round(t_in / self.sensor_resolution_c) * self.sensor_resolution_c
        return Measurement(
            time_s=t,
            t_in_c=t_in,
            t_out_c=self._observation.t_out_c,
            ghi_wm2=self._observation.ghi_wm2,
            q_int_w=float(self.q_int_w(np.array([t]))[0]),
        )

    def apply(self, q_heat_w: float) -> float:
        applied = float(min(max(q_heat_w, 0.0), self.spec.q_max_w))
        self._observation = self._run.advance(applied)
        self.applied_kwh += applied * SLOT_S / 3.6e6
        return applied

    def forecast(self, start_s: int, slots: int) -> Forecast:
        """The forecast from the same weather file, as the engine applies it.

        Perfect unless the plant was given a :class:`ForecastError`, whose
        errors grow with the lead time as a forecaster's do.
        """
        times = start_s + SLOT_S * np.arange(slots, dtype=np.int64)
        # The engine's site values at a slot's start are those of its first
        # zone step, interpolated to that step's end.
        t_out, ghi = self.epw.at(times + 3600 // TIMESTEPS_PER_HOUR)
        if self.forecast_error is not None:
            t_out, ghi = self.forecast_error.apply(t_out, ghi, start_s)
        return Forecast(time_s=times, t_out_c=t_out, ghi_wm2=ghi, q_int_w=self.q_int_w(times))

    def close(self) -> None:
        try:
            self._run.close()
        except Exception as err:  # keep the engine's files for the post-mortem
            raise type(err)(f"{err} (EnergyPlus files in {self.folder})") from err
        if self._own_folder:
            shutil.rmtree(self.folder, ignore_errors=True)


Controller = Callable[[Measurement], float]


def thermostat_controller(
    schedule: ComfortSchedule,
    time_zone: str,
    *,
    q_max_w: float = 3220.0,
    pi_hours: float = 0.0,
    start_s: int = 0,
) -> Controller:
    """The paper's local control: intermittent heating, on-off with the night setback.

    The setpoint follows the band's lower limit (+1 K, 0.5 K deadband);
    for the first ``pi_hours`` a PI thermostat settles the house instead.
    """
    on_off, pi = OnOffThermostat(), PIController(q_max_w=q_max_w)
    state = {"on": False, "integral": 0.0}

    def control(m: Measurement) -> float:
        low = float(schedule.band(np.array([m.time_s]), time_zone)[0][0])
        if m.time_s < start_s + pi_hours * 3600:
            power, state["integral"] = pi.step(state["integral"], m.t_in_c, low, SLOT_S / 3600)
            return power
        state["on"] = on_off.step(bool(state["on"]), m.t_in_c, low)
        return q_max_w if state["on"] else 0.0

    return control


def prbs_controller(
    start_s: int,
    *,
    high_w: float = 1600.0,
    low_c: float = 17.0,
    high_c: float = 25.0,
    seed: int = 1,
) -> Controller:
    """A PRBS (order 8, clocked hourly) on the radiators, safety-limited to ``low_c``–``high_c``.

    Full power against zero overheats a well-insulated house, so the high
    level is half the radiators' power and a thermostat overrides it outside
    the safety band, as a PRBS week in an occupied house would be run.
    """
    bits = prbs(400 * 96, order=8, clock=4, state=1 + seed % 255)

    def control(m: Measurement) -> float:
        k = (m.time_s - start_s) // SLOT_S
        high = bool(bits[k % bits.shape[0]])
        if m.t_in_c > high_c:
            high = False
        elif m.t_in_c < low_c:
            high = True
        return high_w if high else 0.0

    return control


def emulate(
    plant: EnergyPlusPlant,
    controller: Controller,
    slots: int | None = None,
    *,
    progress: str | None = None,
) -> Series:
    """Run ``controller`` on ``plant`` slot by slot; the record in the CSV's columns.

    With ``progress`` (its label), a bar of the slots on stderr, shown only
    when stderr is a terminal.
    """
    from tqdm import tqdm

    rows: list[tuple[int, float, float, float, float, float]] = []
    limit = slots if slots is not None else (plant.end_s - plant.start_s) // SLOT_S
    shown = None if progress is not None else True  # tqdm: None is "off unless a terminal"
    with tqdm(total=limit, desc=progress, unit="slot", disable=shown, leave=False) as bar:
        while len(rows) < limit:
            m = plant.measure()  # the period holds ``limit`` slots: an early end is an error
            applied = plant.apply(controller(m))
            rows.append((m.time_s, m.t_in_c, m.t_out_c, m.ghi_wm2, applied, m.q_int_w))
            bar.update()
    data = np.array(rows, dtype=float)
    return Series(
        time_s=data[:, 0].astype(np.int64),
        t_in_c=data[:, 1],
        t_out_c=data[:, 2],
        ghi_wm2=data[:, 3],
        q_heat_w=data[:, 4],
        q_int_w=data[:, 5],
    )
