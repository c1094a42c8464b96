"""Beyond the paper: comfort that holds and cost that falls, on more than one house.

Over the paper's period (Nov 1 – Dec 31, the MPCs' first 6 h under the
paper's PI thermostat, not its 12 h: :data:`WARMUP_H`), each controller
against its own run of the EnergyPlus house named by ``--house``
(:data:`service.emulator.house.HOUSES`), in parallel processes, on the
in-process loop (:mod:`service.core.closed_loop`):

``Thermostat``
    a household's: 21 °C by day and 17 °C by night on the band's setback
    times, switched to the day ``preheat_h`` before it begins (a household
    sets its thermostat so that the house is warm when it gets up), a PI
    with a deadband of 0.5 K, tuned for each house (:data:`THERMOSTATS`).
``FullWinter``, ``FullyAdaptive``
    the paper's, as its experiment makes them (:mod:`service.experiment.paper`):
    the model identified on the house's Nov–Mar under its local thermostat,
    fixed or re-fitted in full (ErrorS ``open_loop``).
``Robust``
    FullyAdaptive with the back-off learned from the loop's own errors
    (:mod:`service.core.backoff`).
``PriceAware``
    Robust planning with prices as the day-ahead market publishes them
    (:mod:`service.core.prices`): from ``--prices FILE``, else the
    documented synthetic series :func:`~service.core.prices.synthetic_day_ahead`
    (the report says which), and with the back-off of the upper limit too: a
    plan that stores heat in the cheap hours runs the radiators flat out
    against the upper limit, where the model's warm errors show.
``Setpoint``
    Robust for a device that takes setpoints (``command = "setpoint"``): the
    device's own thermostat, a PI with the household thermostat's gains and
    no deadband or offset, heats to the setpoint each step sends; the step
    chooses the setpoint whose power, on the device response it learns from
    the run (:mod:`service.core.device_response`, from the documented prior),
    is the plan's first slot (:mod:`service.core.step`). What that costs
    against commanding the power is the difference to Robust.
``PeakAware``
    Robust with the MPC's peak term (``--peak-weight``, kWh per kW of the
    horizon's peak hour, :mod:`service.core.mpc`), for grid tariffs that
    charge the month's highest hourly peaks.
``HeatPump``, ``HeatPumpThermostat``, ``HeatPumpPrice``
    the house heated by an air-to-water heat pump (:func:`heat_pump`, the
    documented prior of :mod:`service.core.heat_source` sized to the
    radiators at A7): Robust planning on the pump's COP and limit of each
    slot, the household thermostat driving the same pump (its heat capped at
    the pump's limit at the slot's outdoor temperature), and PriceAware on
    the pump. Their ``electricity_kwh`` is each slot's heat over the COP at
    its measured outdoor temperature; the pump's rows' cost and peak are the
    electricity's.

``--rows`` (:attr:`BeyondSettings.rows`) runs only some of them; the report
and the targets cover the rows run.

``results.json`` holds ``controllers.NAME.{energy_kwh, electricity_kwh, discomfort_kh, cost,
peak_kw, parameter_updates}`` and more, the targets and whether they hold;
``report.md`` and ``fig_beyond.png`` beside it. ``peak_kw`` is the highest
clock-hour mean power after the first 6 h (the MPCs' warm-up under the
same PI, where every run starts at full power), ``peak_kw_with_warmup``
over the whole run.
"""

from __future__ import annotations

import gzip
import json
import multiprocessing
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from datetime import UTC, date, datetime, timedelta
from pathlib import Path
from typing import Any, Final
from zoneinfo import ZoneInfo

import numpy as np

from service.core.backoff import BackoffSettings
from service.core.comfort import ComfortSchedule
from service.core.device_response import PRIOR_FULL_POWER_K, PRIOR_INTEGRAL_H
from service.core.heat_source import RESISTANCE, HeatSource, heat_pump_prior
from service.core.identify import identify
from service.core.local_control import PIController
from service.core.plant import Measurement
from service.core.prices import PriceSeries, peak_hour_kw, run_cost, synthetic_day_ahead
from service.core.series import SLOT_S
from service.emulator.house import HOUSES
from service.emulator.plant import emulate
from service.experiment.paper import (
    TIME_ZONE,
    YEAR,
    full_winter_data,
    local_run,
    run_controller,
    task_plant,
)
from service.experiment.via_service import house_id, run_via_service
from service.io.params_json import params_to_dict, write_params

CONTROLLERS: Final = (
    "Thermostat",
    "FullWinter",
    "FullyAdaptive",
    "Robust",
    "PriceAware",
    "Setpoint",
    "PeakAware",
    "HeatPump",
    "HeatPumpThermostat",
    "HeatPumpPrice",
)
HEAT_PUMP_ROWS: Final = ("HeatPump", "HeatPumpThermostat", "HeatPumpPrice")
"""The rows whose house is heated by a heat pump (:func:`heat_pump`), judged on electricity."""
HEAT_PUMP_SAVING: Final = 0.10
"""Target: HeatPump uses at least 10 % less electricity than HeatPumpThermostat, no more
discomfort."""
HEAT_PUMP_SUPPLY_C: Final = {"passive": 35.0, "brick1970": 45.0}
"""Each house's supply temperature (°C): the passive house's low-temperature radiators at
W35, the datasheet's, and the 1970s house's radiators, sized for a boiler, at W45."""
ROBUST_ENERGY_SAVING: Final = 0.07
"""Target: Robust uses at least 7 % less energy than Thermostat, no more discomfort."""
PRICE_SAVING: Final = 0.10
"""Target: PriceAware costs at least 10 % less than Robust at the same discomfort."""
SAME_DISCOMFORT_KH: Final = 1.0
"""'The same discomfort': within 1 Kh over the run, or 10 % of Robust's."""
DEADBAND_K: Final = 0.5
"""The household thermostat's deadband."""
MORNING_HOURS: Final = (7, 10)
"""Local hours of the morning warm-up after the setback, where discomfort gathers."""
PEAK_WEIGHT_PER_KW: Final = 2.0
"""PeakAware's peak weight: 2 kWh of energy for 1 kW less peak over a horizon."""
SETPOINT_DISCOMFORT_KH: Final = {"passive": 0.5, "brick1970": 1.0}
"""Target: Setpoint's discomfort at most this above Robust's over the run (Kh)."""
SETPOINT_ENERGY: Final = 0.03
"""Target: Setpoint uses at most 3 % more energy than Robust."""
WARMUP_H: Final = 6.0
"""The MPCs' first hours under the paper's PI thermostat: 6 h, not the paper's 12 h.

The run starts at midnight local time; after 12 h the first morning is
the PI's, which heats to the band's lower limit only once it has risen at
07:00, with no pre-heat: on the brick house that cost every MPC row the
same 0.85 Kh on Nov 1 between 07:00 and 12:00 (three quarters of the
household thermostat's whole two months, 1.10 Kh), a cost of the PI, not
of the controller the row is judged by. After 6 h (06:00) the MPC plans
the first morning as it plans every other (Robust: 0.05 Kh on Nov 1). On
the passive house, whose first morning the PI keeps warm, the two warm-ups
end within 0.3 kWh and 0.00 Kh of each other. The paper experiment keeps
its 12 h."""
WARMUP_SLOTS: Final = round(WARMUP_H * 4)
"""The MPCs' warm-up in slots: the peak is judged after them."""


@dataclass(frozen=True, slots=True)
class HouseholdThermostat:
    """21/17 °C on the band's setback times, ``preheat_h`` early: a PI with a deadband.

    The setpoint is the band's lower limit plus ``offset_k``, the day's from
    ``preheat_h`` before the band's day starts; within ``deadband_k / 2`` of
    it the thermostat acts as if at the setpoint (its output holds); outside,
    a PI (:class:`~service.core.local_control.PIController`) with a
    proportional gain of ``kp_share_per_k · Qmax`` per kelvin and an integral
    time of ``integral_h``.
    """

    q_max_w: float
    kp_share_per_k: float
    integral_h: float
    preheat_h: float
    offset_k: float = 1.0
    deadband_k: float = DEADBAND_K

    @property
    def follower(self) -> dict[str, float]:
        """The device's thermostat in setpoint mode: this PI's gains, no offset, no deadband."""
        pi = self.pi
        return {
            "q_max_w": pi.q_max_w,
            "kp_w_per_k": pi.kp_w_per_k,
            "ki_w_per_kh": pi.ki_w_per_kh,
            "offset_k": 0.0,
        }

    @property
    def pi(self) -> PIController:
        kp = self.kp_share_per_k * self.q_max_w
        return PIController(
            q_max_w=self.q_max_w,
            kp_w_per_k=kp,
            ki_w_per_kh=kp / self.integral_h,
            offset_k=self.offset_k,
        )

    def setpoint_c(self, schedule: ComfortSchedule, time_s: int) -> float:
        times = np.array([time_s, time_s + round(self.preheat_h * 3600)], dtype=np.int64)
        return float(schedule.band(times, TIME_ZONE)[0].max()) + self.offset_k


THERMOSTATS: Final = {
    "passive": {"kp_share_per_k": 0.5, "integral_h": 4.0, "preheat_h": 1.0},
    "brick1970": {"kp_share_per_k": 0.1, "integral_h": 2.0, "preheat_h": 2.0},
}
"""Each house's thermostat as a household (its installer) would tune it: the least
discomfort over Dec 1-14 on a small grid (gain 0.05-0.5 of Qmax per K, integral time 1-4 h,
preheat 1-2 h), all of whose points used energy within 1 % of each other. With the gain of
the passive house, the heavy house's radiators swing its air 5 K from slot to slot."""


def household_controller(thermostat: HouseholdThermostat) -> Callable[[Measurement], float]:
    """The thermostat as a controller of the emulated house, its integral carried."""
    schedule, pi = ComfortSchedule(), thermostat.pi
    integral = {"kh": 0.0}

    def control(m: Measurement) -> float:
        setpoint = thermostat.setpoint_c(schedule, m.time_s)
        seen = m.t_in_c if abs(m.t_in_c - setpoint) > thermostat.deadband_k / 2 else setpoint
        power, integral["kh"] = pi.step(
            integral["kh"], seen, setpoint - thermostat.offset_k, SLOT_S / 3600
        )
        return power

    return control


def heat_source_of(task: dict[str, Any]) -> HeatSource:
    """A task's heat source (resistance without one)."""
    doc = task.get("heat_source")
    return HeatSource.from_dict(doc if isinstance(doc, dict) else None)


def capped(
    control: Callable[[Measurement], float], source: HeatSource, q_max_w: float
) -> Callable[[Measurement], float]:
    """``control`` driving ``source``: its heat at most the source's limit at the slot's
    outdoor temperature (a heat pump gives no more, whatever the thermostat asks)."""

    def limited(m: Measurement) -> float:
        return min(control(m), float(source.limit_w(m.t_out_c, q_max_w)))

    return limited


@dataclass(frozen=True, slots=True)
class BeyondSettings:
    epw: Path
    house: str = "passive"
    days: int = 61
    jobs: int = 2
    prices: PriceSeries | None = None
    """From ``--prices FILE``; None: the synthetic day-ahead series."""
    prices_source: str = ""
    quantile: float = BackoffSettings().quantile
    """The chance constraint of Robust, PriceAware, Setpoint and PeakAware."""
    peak_weight_per_kw: float = PEAK_WEIGHT_PER_KW
    prices_file: Path | None = None
    """The ``--prices`` file, for the command that repeats the run."""
    epw_option: str | None = None
    """The ``--epw`` option as given (None: the default weather)."""
    progress: bool = True
    via: str = "process"
    """``process``: the in-process loop; ``service``: the MPC rows as houses of a
    ``heatmpc serve`` (:mod:`service.experiment.via_service`)."""
    rows: tuple[str, ...] | None = None
    """The controllers to run, of :data:`CONTROLLERS`; None: all."""

    def __post_init__(self) -> None:
        if self.rows is not None:
            unknown = [r for r in self.rows if r not in CONTROLLERS]
            if unknown or not self.rows:
                raise ValueError(
                    f"rows: {', '.join(unknown) or 'none'} not among the controllers "
                    f"({', '.join(CONTROLLERS)})"
                )

    @property
    def names(self) -> tuple[str, ...]:
        """The controllers run, in the order of :data:`CONTROLLERS`."""
        return tuple(n for n in CONTROLLERS if self.rows is None or n in self.rows)


def heat_pump(house: str) -> HeatSource:
    """The heat pump of the experiment's rows: the documented prior, its nominal heat at A7
    the house's radiators (its limit falls to 80 % of them at −7 °C), at the house's
    supply temperature (:data:`HEAT_PUMP_SUPPLY_C`)."""
    return heat_pump_prior(HOUSES[house].q_max_w / 1000.0, supply_c=HEAT_PUMP_SUPPLY_C[house])


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """In a worker process: the household thermostat here, an MPC through the paper's code."""
    if task["kind"] != "household":
        return run_controller(task)
    started = time.perf_counter()
    plant = task_plant(task)
    try:
        q_max_w = plant.spec.q_max_w
        thermostat = HouseholdThermostat(q_max_w=q_max_w, **THERMOSTATS[task["house"]])
        control = household_controller(thermostat)
        if task.get("heat_source"):
            control = capped(control, HeatSource.from_dict(task["heat_source"]), q_max_w)
        series = emulate(plant, control)
    finally:
        plant.close()
    return local_run(task["name"], series, started)


def _progress(message: str, settings: BeyondSettings) -> None:
    if settings.progress and sys.stderr.isatty():
        print(message, file=sys.stderr)


def run_beyond_experiment(out: Path, settings: BeyondSettings) -> dict[str, Any]:
    """Train, run the seven controllers, and write results.json, report.md and the figure."""
    if settings.house not in HOUSES:
        raise ValueError(f"house: expected one of {', '.join(HOUSES)}, got {settings.house!r}")
    started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    spec = HOUSES[settings.house]
    begin = date(YEAR, 11, 1)
    start_s = int(datetime(YEAR, 11, 1, tzinfo=UTC).timestamp()) - 3600 * 2  # margin
    prices = settings.prices or synthetic_day_ahead(start_s, settings.days + 3, TIME_ZONE)
    source = settings.prices_source or (
        "synthetic day-ahead-like series (service.core.prices.synthetic_day_ahead, seed 0): "
        "not market data"
    )

    _progress(f"{settings.house}: FullWinter training data (Nov 1 - Mar 31) ...", settings)
    training_started = time.perf_counter()
    full_winter = full_winter_data(settings.epw, spec)
    fit = identify(full_winter, seed=0)
    write_params(out / "FullWinter.json", fit.params, {"fit": fit.fit.as_dict()})
    training_s = time.perf_counter() - training_started
    _progress(
        f"identified FullWinter: one-step {fit.fit.rmse_one_step_c:.3f} K, "
        f"24 h {fit.fit.rmse_24h_c:.3f} K ({training_s:.0f} s)",
        settings,
    )
    params = params_to_dict(fit.params)
    base = {"epw": str(settings.epw), "days": settings.days, "house": settings.house}
    mpc = {
        **base,
        "kind": "mpc",
        "params": params,
        "error_mode": "open_loop",
        "warmup_h": WARMUP_H,
    }
    price_doc = {
        "time_s": prices.time_s.tolist(),
        "price_per_kwh": prices.price_per_kwh.tolist(),
    }
    tasks = [
        {**base, "name": "Thermostat", "kind": "household"},
        {**mpc, "name": "FullWinter", "strategy": "lti"},
        {**mpc, "name": "FullyAdaptive", "strategy": "full"},
        {**mpc, "name": "Robust", "strategy": "full", "backoff": settings.quantile},
        {
            **mpc,
            "name": "PriceAware",
            "strategy": "full",
            "backoff": settings.quantile,
            "backoff_upper": True,
            "prices": price_doc,
        },
        {
            **mpc,
            "name": "Setpoint",
            "strategy": "full",
            "backoff": settings.quantile,
            "command": "setpoint",
            "follower": HouseholdThermostat(
                q_max_w=spec.q_max_w, **THERMOSTATS[settings.house]
            ).follower,
        },
        {
            **mpc,
            "name": "PeakAware",
            "strategy": "full",
            "backoff": settings.quantile,
            "peak_weight_per_kw": settings.peak_weight_per_kw,
        },
    ]
    pump = heat_pump(settings.house).as_dict()
    by_name = {str(t["name"]): t for t in tasks}
    tasks += [
        {**by_name["Robust"], "name": "HeatPump", "heat_source": pump},
        {**by_name["Thermostat"], "name": "HeatPumpThermostat", "heat_source": pump},
        {**by_name["PriceAware"], "name": "HeatPumpPrice", "heat_source": pump},
    ]
    names = settings.names
    tasks = [t for t in tasks if t["name"] in names]
    for task in tasks:  # the house's name: its phase of the day, the same on both paths
        task["house_id"] = house_id(str(task["name"]))
    runs: dict[str, dict[str, Any]] = {}
    in_process = tasks
    if settings.via == "service":
        in_process = [t for t in tasks if t["kind"] == "household"]
        mpcs = [t for t in tasks if t["kind"] == "mpc"]
        _progress(f"{len(mpcs)} MPCs through heatmpc serve ...", settings)
        runs = run_via_service(
            mpcs,
            out,
            settings.epw,
            begin,
            settings.days,
            time_zone=TIME_ZONE,
            warmup_h=WARMUP_H,
            building=settings.house,
        )
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(settings.jobs, mp_context=context) as pool:
        futures = [pool.submit(run_task, task) for task in in_process]
        for future in as_completed(futures):
            run = future.result()
            runs[run["name"]] = run
            _progress(
                f"{run['name']} in {run['wall_s']:.0f} s: {run['kpis']['energy_kwh']:.0f} kWh, "
                f"{run['kpis']['discomfort_kh']:.1f} Kh",
                settings,
            )

    sources = {str(t["name"]): heat_source_of(t) for t in tasks}
    controllers = {
        name: controller_kpis(runs[name], prices, sources[name], spec.q_max_w) for name in names
    }
    results = {
        "house": settings.house,
        "controllers": controllers,
        "targets": targets(controllers, settings.house),
        "comparisons": comparisons(controllers),
        "model": {"params": params, "fit": fit.fit.as_dict()},
        "settings": {
            "period": f"{begin} to {begin + timedelta(days=settings.days - 1)} "
            f"({settings.days} days)",
            "weather": Path(settings.epw).name,
            "house": settings.house,
            "q_max_w": spec.q_max_w,
            "comfort": "20-24 C, 16 C lower limit 23:00-07:00 Europe/Oslo",
            "thermostat": {
                "day_c": 21.0,
                "night_c": 17.0,
                "deadband_k": DEADBAND_K,
                **THERMOSTATS[settings.house],
            },
            "backoff": {"quantile": settings.quantile, "prior": "0.05 K sqrt(lead), at most 0.5 K"},
            "mpc_warmup_h": WARMUP_H,
            "peak_weight_per_kw": settings.peak_weight_per_kw,
            "setpoint_device": f"learned from the run; prior: full power "
            f"{PRIOR_FULL_POWER_K:g} K below the setpoint, integral time {PRIOR_INTEGRAL_H:g} h",
            "prices": source,
            "command": reproduce_command(out, settings),
            "price_mean_per_kwh": float(prices.price_per_kwh.mean()),
            "forecasts": "perfect, from the same weather file",
            "via": settings.via,
            "heat_pump": pump,
        },
        "wall_time_s": {
            "total": time.perf_counter() - started,
            "training_and_identification": training_s,
            **{name: runs[name]["wall_s"] for name in names},
        },
    }
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    # Every slot of every run, gzipped to a quarter; mtime 0: the same runs, the same bytes.
    (out / "runs.json.gz").write_bytes(gzip.compress(f"{json.dumps(runs)}\n".encode(), mtime=0))
    write_beyond_report(out, results, runs, prices)
    return results


def reproduce_command(out: Path, settings: BeyondSettings) -> str:
    """The one command that repeats this run (the same options, the same seeds)."""
    words = ["heatmpc", "experiment", "beyond", "--out", str(out), "--house", settings.house]
    if settings.via != "process":
        words += ["--via", settings.via]
    if settings.days != 61:
        words += ["--days", str(settings.days)]
    if settings.quantile != BackoffSettings().quantile:
        words += ["--quantile", f"{settings.quantile:g}"]
    if settings.peak_weight_per_kw != PEAK_WEIGHT_PER_KW:
        words += ["--peak-weight", f"{settings.peak_weight_per_kw:g}"]
    if settings.prices_file is not None:
        words += ["--prices", str(settings.prices_file)]
    if settings.epw_option is not None:
        words += ["--epw", settings.epw_option]
    if settings.rows is not None:
        words += ["--rows", ",".join(settings.names)]
    return " ".join(words)


def controller_kpis(
    run: dict[str, Any],
    prices: PriceSeries,
    source: HeatSource = RESISTANCE,
    q_max_w: float = float("inf"),
) -> dict[str, Any]:
    """A run's KPIs, with its electricity, cost, peak, and where its discomfort lies.

    The electricity of a slot is its heat over ``source``'s COP at the slot's measured
    outdoor temperature (the heat for resistance); cost and peak are the electricity's.
    A heat pump's run also says what timing could buy at most, ``cop_timing_bound``: the
    electricity saved had each local day's heat been made at that day's highest COP, and
    ``heat_at_limit_share``: the share of its heat given at the pump's limit (``q_max_w``
    the radiators')."""
    time_s = np.array(run["time_s"], dtype=np.int64)
    heat = np.array(run["q_heat_w"], dtype=float)
    q = heat  # the electric power: cost and peak are paid on it
    if source.is_heat_pump:
        q = source.electric_w(heat, np.array(run["t_out_c"], dtype=float))
    t_in = np.array(run["t_in_c"], dtype=float)
    low, high = np.array(run["t_low_c"]), np.array(run["t_up_c"])
    below = np.maximum(low - t_in, 0.0) * SLOT_S / 3600
    above = np.maximum(t_in - high, 0.0) * SLOT_S / 3600
    zone = ZoneInfo(TIME_ZONE)
    local = [datetime.fromtimestamp(int(t), tz=zone) for t in time_s]
    hour = np.array([t.hour for t in local])
    morning = (hour >= MORNING_HOURS[0]) & (hour < MORNING_HOURS[1])
    day = low >= low.max()  # the band's day, not its night setback
    electricity_kwh = float(q.sum() * SLOT_S / 3600 / 1000)
    if not source.is_heat_pump:  # the heat, to the bit
        electricity_kwh = float(run["kpis"]["energy_kwh"])
    cost = run_cost(prices, time_s, q)
    kpis = dict(run["kpis"])
    kpis.update(
        electricity_kwh=electricity_kwh,
        cop_mean=float(heat.sum() / q.sum()) if q.sum() > 0 else None,
        cost=cost,
        price_paid_per_kwh=cost / electricity_kwh if electricity_kwh > 0 else None,
        peak_kw=peak_hour_kw(time_s[WARMUP_SLOTS:], q[WARMUP_SLOTS:]),
        peak_kw_with_warmup=peak_hour_kw(time_s, q),
        discomfort_below_kh=float(below.sum()),
        discomfort_above_kh=float(above.sum()),
        discomfort_morning_kh=float((below + above)[morning].sum()),
        t_in_day_mean_c=float(t_in[day].mean()) if day.any() else None,
        t_in_night_mean_c=float(t_in[~day].mean()) if (~day).any() else None,
        **discomfort_by_day(local, below + above),
    )
    if source.is_heat_pump and q.sum() > 0:
        t_out = np.array(run["t_out_c"], dtype=float)
        cop = source.cop_at(t_out)
        days = np.array([t.toordinal() for t in local])
        best = sum(heat[days == d].sum() / cop[days == d].max() for d in np.unique(days))
        at_limit = heat >= source.limit_w(t_out, q_max_w) - 1.0
        kpis["cop_timing_bound"] = float(1.0 - best / q.sum())
        kpis["heat_at_limit_share"] = float(heat[at_limit & (heat > 0)].sum() / heat.sum())
    if "backoff_k" in run:
        backoff = np.array(run["backoff_k"], dtype=float)
        backoff = backoff[np.isfinite(backoff)]
        kpis["backoff_first_slot_k_median"] = float(np.median(backoff)) if backoff.size else None
    return kpis


def discomfort_by_day(local: list[datetime], kh: np.ndarray) -> dict[str, Any]:
    """Where a run's discomfort lies: by local day and by local time of day (Kh, only those
    with any), and the worst day's first and last slot outside the band."""
    by_day: dict[str, float] = {}
    by_clock: dict[str, float] = {}
    for when, value in zip(local, kh, strict=True):
        if value > 0:
            day, clock = when.date().isoformat(), when.strftime("%H:%M")
            by_day[day] = by_day.get(day, 0.0) + float(value)
            by_clock[clock] = by_clock.get(clock, 0.0) + float(value)
    worst = None
    if by_day:
        name = max(by_day, key=lambda d: by_day[d])
        slots = [
            t for t, v in zip(local, kh, strict=True) if v > 0 and t.date().isoformat() == name
        ]
        worst = {
            "date": name,
            "kh": by_day[name],
            "first": slots[0].strftime("%H:%M"),
            "last": slots[-1].strftime("%H:%M"),
        }
    return {
        "discomfort_by_day_kh": {d: round(v, 4) for d, v in by_day.items()},
        "discomfort_by_clock_kh": {c: round(v, 4) for c, v in sorted(by_clock.items())},
        "discomfort_worst_day": worst,
    }


def targets(controllers: dict[str, dict[str, Any]], house: str = "passive") -> dict[str, Any]:
    """The issue's targets among the rows run, each with its figures, whether it holds, and
    (``why``) what the run shows of a miss; None where it holds."""
    c = controllers
    same = max(SAME_DISCOMFORT_KH, 0.1 * c["Robust"]["discomfort_kh"]) if "Robust" in c else 1.0
    not_optimal = {name: kpis.get("not_optimal_steps", 0) for name, kpis in c.items()}
    found: dict[str, dict[str, Any]] = {}
    why: dict[str, Callable[[], str]] = {}
    if {"Thermostat", "Robust"} <= set(c):
        thermostat, robust = c["Thermostat"], c["Robust"]
        found["robust_energy_saving"] = _saving(
            robust["energy_kwh"], thermostat["energy_kwh"], ROBUST_ENERGY_SAVING
        )
        why["robust_energy_saving"] = lambda: _why_energy(robust, thermostat)
        found["robust_discomfort_vs_thermostat_kh"] = _no_more(robust, thermostat, 0.0)
        why["robust_discomfort_vs_thermostat_kh"] = lambda: _why_discomfort(
            "Robust", robust, "Thermostat", thermostat
        )
    if {"Robust", "PriceAware"} <= set(c):
        robust, price = c["Robust"], c["PriceAware"]
        found["price_aware_cost_saving"] = _saving(price["cost"], robust["cost"], PRICE_SAVING)
        why["price_aware_cost_saving"] = lambda: _why_cost(price, robust)
        found["price_aware_discomfort_vs_robust_kh"] = _no_more(price, robust, same)
        why["price_aware_discomfort_vs_robust_kh"] = lambda: _why_discomfort(
            "PriceAware", price, "Robust", robust
        )
    if {"HeatPump", "HeatPumpThermostat"} <= set(c):
        pump, household = c["HeatPump"], c["HeatPumpThermostat"]
        found["heat_pump_electricity_saving"] = _saving(
            pump["electricity_kwh"], household["electricity_kwh"], HEAT_PUMP_SAVING
        )
        why["heat_pump_electricity_saving"] = lambda: _why_electricity(pump, household)
        found["heat_pump_discomfort_vs_thermostat_kh"] = _no_more(pump, household, 0.0)
        why["heat_pump_discomfort_vs_thermostat_kh"] = lambda: _why_discomfort(
            "HeatPump", pump, "HeatPumpThermostat", household
        )
    if {"Robust", "Setpoint"} <= set(c):
        robust, setpoint = c["Robust"], c["Setpoint"]
        within = SETPOINT_DISCOMFORT_KH.get(house, SAME_DISCOMFORT_KH)
        found["setpoint_discomfort_vs_robust_kh"] = _no_more(setpoint, robust, within)
        energy_rel = setpoint["energy_kwh"] / robust["energy_kwh"] - 1.0
        found["setpoint_energy_vs_robust"] = {
            "value": energy_rel,
            "target": SETPOINT_ENERGY,
            "holds": energy_rel <= SETPOINT_ENERGY,
        }
        why["setpoint_discomfort_vs_robust_kh"] = lambda: _why_setpoint(setpoint, robust)
        why["setpoint_energy_vs_robust"] = lambda: _why_setpoint(setpoint, robust)
    found["every_step_optimal"] = {
        "value": not_optimal,
        "target": 0,
        "holds": all(v == 0 for v in not_optimal.values()),
    }
    why["every_step_optimal"] = lambda: (
        "not optimal: " + ", ".join(f"{name} {n} steps" for name, n in not_optimal.items() if n)
    )
    for key, target in found.items():
        target["why"] = None if target["holds"] else why[key]()
    return found


def _saving(used: float, against: float, target: float) -> dict[str, Any]:
    """``1 − used / against`` against ``target``."""
    value = 1.0 - used / against if against > 0 else 0.0
    return {"value": value, "target": target, "holds": value >= target}


def _no_more(kpis: dict[str, Any], other: dict[str, Any], within_kh: float) -> dict[str, Any]:
    """The discomfort of ``kpis`` less ``other``'s, at most ``within_kh``."""
    value = kpis["discomfort_kh"] - other["discomfort_kh"]
    return {"value": value, "target": within_kh, "holds": value <= within_kh}


def _why_electricity(pump: dict[str, Any], household: dict[str, Any]) -> str:
    """What the run shows of HeatPump's electricity against the target's: its heat, its COP,
    what timing could buy at most, the heat given at the pump's limit."""
    short = pump["electricity_kwh"] - (1.0 - HEAT_PUMP_SAVING) * household["electricity_kwh"]
    heat = pump["energy_kwh"] / household["energy_kwh"] - 1.0 if household["energy_kwh"] else 0
    text = (
        f"HeatPump used {short:.1f} kWh of electricity more than the target allows: "
        f"{pump['energy_kwh']:.1f} kWh of heat at a mean COP of {pump['cop_mean'] or 0:.2f} "
        f"against HeatPumpThermostat's {household['energy_kwh']:.1f} kWh at "
        f"{household['cop_mean'] or 0:.2f}, {heat:+.1%} heat"
    )
    bound, share = pump.get("cop_timing_bound"), pump.get("heat_at_limit_share")
    if bound is not None:
        text += (
            f"; made at each day's highest COP, HeatPump's heat would have taken {bound:.1%} "
            "less electricity: all that timing within a day could buy, against the heat "
            "lost keeping the house warmer ahead"
        )
    if share is not None:
        other = household.get("heat_at_limit_share") or 0.0
        text += f"; {share:.1%} of its heat at the pump's limit (HeatPumpThermostat's {other:.1%})"
    return (
        text + f"; {_temperatures('HeatPump', pump)}, "
        f"{_temperatures('HeatPumpThermostat', household)}"
    )


def _temperatures(name: str, k: dict[str, Any]) -> str:
    return (
        f"{name} {k.get('t_in_day_mean_c') or float('nan'):.2f} °C by day, "
        f"{k.get('t_in_night_mean_c') or float('nan'):.2f} °C by night"
    )


def _why_energy(robust: dict[str, Any], thermostat: dict[str, Any]) -> str:
    """What the run shows of Robust's energy against the target's."""
    short = robust["energy_kwh"] - (1.0 - ROBUST_ENERGY_SAVING) * thermostat["energy_kwh"]
    return (
        f"Robust used {short:.1f} kWh more than the target allows; the house's mean "
        f"temperature: {_temperatures('Robust', robust)}, "
        f"{_temperatures('Thermostat', thermostat)}; Robust's back-off "
        f"{robust.get('backoff_first_slot_k_median') or 0.0:.3f} K at the first slot "
        "in the median"
    )


def _why_discomfort(name: str, kpis: dict[str, Any], other: str, other_kpis: dict[str, Any]) -> str:
    """Where the run's discomfort lies against the other's: below or above, the days where
    it has more than the other, the worst day, the times of day."""
    text = (
        f"{name}'s {kpis['discomfort_kh']:.2f} Kh ({kpis['discomfort_below_kh']:.2f} below, "
        f"{kpis['discomfort_above_kh']:.2f} above the band)"
    )
    mine = kpis.get("discomfort_by_day_kh", {})
    theirs = other_kpis.get("discomfort_by_day_kh", {})
    excess = {d: v - theirs.get(d, 0.0) for d, v in mine.items() if v > theirs.get(d, 0.0)}
    if excess:
        most = max(excess, key=lambda d: excess[d])
        text += (
            f"; more than {other}'s on {len(excess)} day{'s' if len(excess) > 1 else ''}, "
            f"+{sum(excess.values()):.2f} Kh in "
            f"all, the most on {most} (+{excess[most]:.2f} Kh)"
        )
    worst = kpis.get("discomfort_worst_day")
    if worst and worst["date"] != (max(excess, key=lambda d: excess[d]) if excess else None):
        text += (
            f"; its worst day {worst['date']} {worst['first']}-{worst['last']} "
            f"({worst['kh']:.2f} Kh), where {other} had {theirs.get(worst['date'], 0.0):.2f} Kh"
        )
    clock = kpis.get("discomfort_by_clock_kh", {})
    if clock:
        top = sorted(clock, key=lambda c: -clock[c])[:3]
        text += "; by time of day: " + ", ".join(f"{c} {clock[c]:.2f} Kh" for c in top)
    return text


def _why_setpoint(setpoint: dict[str, Any], robust: dict[str, Any]) -> str:
    """Where Setpoint's discomfort and energy lie against Robust's, and how well its device's
    power followed what each setpoint was expected to draw."""
    text = _why_discomfort("Setpoint", setpoint, "Robust", robust)
    text += (
        f"; energy {setpoint['energy_kwh'] / robust['energy_kwh'] - 1.0:+.1%}; "
        f"{_temperatures('Setpoint', setpoint)}, {_temperatures('Robust', robust)}"
    )
    if setpoint.get("device_power_miss_w_mean") is not None:
        text += (
            f"; the device drew {setpoint['device_power_miss_w_mean']:.0f} W from what its "
            f"setpoints were expected to draw, in the mean (learned Kp "
            f"{setpoint['device_kp_w_per_k']:.0f} W/K, Ki {setpoint['device_ki_w_per_kh']:.0f} "
            f"W/(K·h) from {setpoint['device_pairs']} pairs)"
        )
    return text


def _why_cost(price: dict[str, Any], robust: dict[str, Any]) -> str:
    """The cost saving as the price paid per kWh times the energy: ``(1 + Δp)(1 + ΔE) − 1``."""
    paid_p, paid_r = price.get("price_paid_per_kwh"), robust.get("price_paid_per_kwh")
    if not paid_p or not paid_r:
        return "no energy used: no price paid"
    d_price = paid_p / paid_r - 1.0
    d_energy = price["energy_kwh"] / robust["energy_kwh"] - 1.0
    return (
        f"PriceAware paid {d_price:+.1%} per kWh against Robust ({paid_p:.3f} against "
        f"{paid_r:.3f}) and used {d_energy:+.1%} energy: {1 + d_price:.3f} × "
        f"{1 + d_energy:.3f} − 1 = {(1 + d_price) * (1 + d_energy) - 1:+.1%}; "
        f"the house's mean temperature: {_temperatures('PriceAware', price)}, "
        f"{_temperatures('Robust', robust)}"
        + (
            " (the heat bought in the cheap night hours keeps the house warm through the "
            "setback, and a warmer house loses more of it)"
            if d_energy > 0
            and (price.get("t_in_night_mean_c") or 0.0) > (robust.get("t_in_night_mean_c") or 0.0)
            else ""
        )
    )


def comparisons(controllers: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """What setpoint mode costs against power mode, and what the peak term buys (no targets)."""
    out: dict[str, Any] = {}
    if {"HeatPump", "HeatPumpPrice"} <= set(controllers):
        pump, price = controllers["HeatPump"], controllers["HeatPumpPrice"]
        out["HeatPumpPrice_vs_HeatPump"] = {
            "electricity_rel": price["electricity_kwh"] / pump["electricity_kwh"] - 1.0,
            "discomfort_kh": price["discomfort_kh"] - pump["discomfort_kh"],
            "cost_rel": price["cost"] / pump["cost"] - 1.0 if pump["cost"] else None,
        }
    if "Robust" not in controllers:
        return out
    robust = controllers["Robust"]
    for name in ("Setpoint", "PeakAware"):
        if name not in controllers:
            continue
        other = controllers[name]
        out[f"{name}_vs_Robust"] = {
            "energy_rel": other["energy_kwh"] / robust["energy_kwh"] - 1.0,
            "discomfort_kh": other["discomfort_kh"] - robust["discomfort_kh"],
            "cost_rel": other["cost"] / robust["cost"] - 1.0 if robust["cost"] else None,
            "peak_kw": other["peak_kw"] - robust["peak_kw"],
        }
    return out


def write_beyond_report(
    out: Path, results: dict[str, Any], runs: dict[str, Any], prices: PriceSeries
) -> None:
    """``report.md``: the table, the targets with their margins, the figure."""
    figure = write_beyond_figure(out, runs, prices)
    c, t, s = results["controllers"], results["targets"], results["settings"]
    lines = [
        f"# Beyond the paper: the `{results['house']}` house",
        "",
        f"{s['period']}, weather {s['weather']}, radiators {s['q_max_w']:.0f} W; "
        f"comfort {s['comfort']}. Prices: {s['prices']} "
        f"(mean {s['price_mean_per_kwh']:.3f} per kWh). Forecasts {s['forecasts']}. "
        f"The MPC rows' first {s.get('mpc_warmup_h', 12):g} h under the paper's PI thermostat "
        "(the paper's 12 h would leave the first morning to the PI).",
        "",
        "| controller | heat kWh | electricity kWh | discomfort Kh | below / above | "
        "07-10 h | cost | peak kW | updates | not optimal |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name in (n for n in CONTROLLERS if n in c):
        k = c[name]
        lines.append(
            f"| {name} | {k['energy_kwh']:.1f} | {k['electricity_kwh']:.1f} | "
            f"{k['discomfort_kh']:.2f} | "
            f"{k['discomfort_below_kh']:.2f} / {k['discomfort_above_kh']:.2f} | "
            f"{k['discomfort_morning_kh']:.2f} | {k['cost']:.1f} | {k['peak_kw']:.2f} | "
            f"{k['parameter_updates']} | {k.get('not_optimal_steps', '-')} |"
        )
    lines += [
        "",
        "Electricity is the heat for resistance; for the heat pump's rows "
        f"({', '.join(HEAT_PUMP_ROWS)}: {_pump_text(s.get('heat_pump'))}) each slot's heat over "
        "the COP at its outdoor temperature, and their cost and peak are the electricity's.",
        "",
        "## Targets",
        "",
        *_target_lines(t),
        "",
        *_comparison_lines(results.get("comparisons", {})),
    ]
    if "Robust" in c:
        lines += [
            "Robust's back-off at the first slot: "
            f"{c['Robust'].get('backoff_first_slot_k_median') or 0.0:.3f} K "
            "in the median over the run.",
            "",
        ]
    if "device_kp_w_per_k" in c.get("Setpoint", {}):
        k = c["Setpoint"]
        lines += [
            f"Setpoint's device response learned by the end: Kp {k['device_kp_w_per_k']:.0f} "
            f"W/K, Ki {k['device_ki_w_per_kh']:.0f} W/(K·h) from {k['device_pairs']} slot "
            f"pairs ({s.get('setpoint_device', '')}); the power drawn "
            f"{k['device_power_miss_w_mean']:.0f} W from what each setpoint was expected to "
            "draw, in the mean.",
            "",
        ]
    lines += [
        f"![indoor temperature, prices and back-off]({figure})",
        "",
        "Wall time (s): "
        + ", ".join(f"{k} {v:.0f}" for k, v in results["wall_time_s"].items())
        + ".",
        "",
        f"Reproduce: `{s.get('command', 'heatmpc experiment beyond')}`.",
        "",
    ]
    (out / "report.md").write_text("\n".join(lines), encoding="utf-8")


def _pump_text(pump: dict[str, Any] | None) -> str:
    """The heat pump of the run in a few words: its COP and limit at its points."""
    if not pump or pump.get("kind") != "heat_pump":
        return "none"
    points = ", ".join(
        f"A{t:g} COP {c:.1f} {q:.1f} kW"
        for t, c, q in zip(pump["t_out_c"], pump["cop"], pump["q_max_kw"], strict=True)
    )
    return f"{points} at W{pump['datasheet_supply_c']:g}, run at W{pump['supply_c']:g}"


def _target_lines(t: dict[str, Any]) -> list[str]:
    """One line per target of the rows run."""
    verdict = {True: "holds", False: "missed"}
    lines = []

    def saving(key: str, text: str) -> None:
        if key in t:
            e = t[key]
            lines.append(
                text.format(value=e["value"], target=e["target"])
                + f": {verdict[e['holds']]}"
                + ("" if e["holds"] else f", by {(e['target'] - e['value']) * 100:.2f} points")
                + _why(e)
            )

    def discomfort(key: str, text: str) -> None:
        if key in t:
            d = t[key]
            lines.append(
                text.format(value=d["value"], target=d["target"])
                + f": {verdict[d['holds']]}"
                + ("" if d["holds"] else f", by {d['value'] - d['target']:.2f} Kh")
                + _why(d)
            )

    saving(
        "robust_energy_saving",
        "- Robust uses {value:.2%} less energy than Thermostat (target {target:.0%})",
    )
    discomfort(
        "robust_discomfort_vs_thermostat_kh",
        "- Robust's discomfort is {value:+.2f} Kh against Thermostat's (target ≤ 0)",
    )
    saving(
        "price_aware_cost_saving",
        "- PriceAware costs {value:.2%} less than Robust (target {target:.0%})",
    )
    discomfort(
        "price_aware_discomfort_vs_robust_kh",
        "- PriceAware's discomfort is {value:+.2f} Kh against Robust's (the same within "
        "{target:.1f} Kh)",
    )
    saving(
        "heat_pump_electricity_saving",
        "- HeatPump uses {value:.2%} less electricity than HeatPumpThermostat "
        "(target {target:.0%})",
    )
    discomfort(
        "heat_pump_discomfort_vs_thermostat_kh",
        "- HeatPump's discomfort is {value:+.2f} Kh against HeatPumpThermostat's (target ≤ 0)",
    )
    if "setpoint_discomfort_vs_robust_kh" in t:
        sd, se = t["setpoint_discomfort_vs_robust_kh"], t["setpoint_energy_vs_robust"]
        lines += [
            f"- Setpoint's discomfort is {sd['value']:+.2f} Kh against Robust's (target "
            f"≤ +{sd['target']:.1f} Kh): {verdict[sd['holds']]}"
            + ("" if sd["holds"] else f", by {sd['value'] - sd['target']:.2f} Kh")
            + _why(sd),
            f"- Setpoint uses {se['value']:+.2%} energy against Robust (target ≤ "
            f"+{se['target']:.0%}): {verdict[se['holds']]}"
            + ("" if se["holds"] else f", by {(se['value'] - se['target']) * 100:.2f} points")
            + _why(se),
        ]
    o = t["every_step_optimal"]
    lines.append(f"- Every MPC step optimal: {verdict[o['holds']]} ({o['value']}).")
    return lines


def _why(target: dict[str, Any]) -> str:
    """The end of a target's line: its ``why`` from the run where it is missed."""
    return f". Why, from the run: {target['why']}." if target.get("why") else "."


def _comparison_lines(found: dict[str, Any]) -> list[str]:
    lines = []
    if "Setpoint_vs_Robust" in found:
        c = found["Setpoint_vs_Robust"]
        lines.append(
            f"- Setpoint mode against power mode (Setpoint against Robust): energy "
            f"{c['energy_rel']:+.1%}, discomfort {c['discomfort_kh']:+.2f} Kh, "
            f"peak {c['peak_kw']:+.2f} kW."
        )
    if "HeatPumpPrice_vs_HeatPump" in found:
        c = found["HeatPumpPrice_vs_HeatPump"]
        cost = "" if c["cost_rel"] is None else f"cost {c['cost_rel']:+.1%}, "
        lines.append(
            f"- Prices with the heat pump (HeatPumpPrice against HeatPump): {cost}electricity "
            f"{c['electricity_rel']:+.1%}, discomfort {c['discomfort_kh']:+.2f} Kh."
        )
    if "PeakAware_vs_Robust" in found:
        c = found["PeakAware_vs_Robust"]
        lines.append(
            f"- The peak term (PeakAware against Robust): peak {c['peak_kw']:+.2f} kW, "
            f"energy {c['energy_rel']:+.1%}, discomfort {c['discomfort_kh']:+.2f} Kh."
        )
    return [*lines, ""] if lines else []


def write_beyond_figure(out: Path, runs: dict[str, Any], prices: PriceSeries) -> str:
    """Indoor temperature of the five over a week in December, the prices and Robust's back-off."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from service.experiment.report import _dates, _save

    base = runs.get("Thermostat") or next(iter(runs.values()))
    n = len(base["time_s"])
    week = slice(max(0, n - 10 * 96), max(0, n - 3 * 96)) if n > 10 * 96 else slice(0, n)
    fig, (ax_t, ax_p, ax_b) = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    colours = {
        "Thermostat": "tab:gray",
        "FullWinter": "tab:blue",
        "FullyAdaptive": "tab:red",
        "Robust": "tab:green",
        "PriceAware": "tab:purple",
        "Setpoint": "tab:olive",
        "PeakAware": "tab:cyan",
        "HeatPump": "tab:brown",
        "HeatPumpThermostat": "tab:pink",
        "HeatPumpPrice": "black",
    }
    times = _dates(base["time_s"][week])
    ax_t.plot(times, base["t_low_c"][week], "k--", lw=0.8, label="band")
    ax_t.plot(times, base["t_up_c"][week], "k--", lw=0.8)
    for name in (n for n in CONTROLLERS if n in runs):
        ax_t.plot(times, runs[name]["t_in_c"][week], lw=0.9, color=colours[name], label=name)
    ax_t.set_ylabel("indoor °C")
    ax_t.legend(ncol=3, fontsize=8)
    for name in (
        n for n in ("Robust", "PriceAware", "PeakAware", "Setpoint", "HeatPump") if n in runs
    ):
        q_kw = np.array(runs[name]["q_heat_w"][week]) / 1000
        ax_p.step(times, q_kw, where="post", lw=0.8, color=colours[name], label=f"{name} kW")
    ax_p.set_ylabel("heating kW")
    ax_p.legend(fontsize=8, loc="upper left")
    ax_price = ax_p.twinx()
    price = prices.at(np.array(base["time_s"][week], dtype=np.int64))
    ax_price.step(times, price, where="post", color="tab:orange", lw=0.8)
    ax_price.set_ylabel("price per kWh (orange)")
    backoff = runs["Robust"].get("backoff_k") if "Robust" in runs else None
    if backoff is not None:
        ax_b.plot(times, np.array(backoff, dtype=float)[week], color="tab:green")
    ax_b.ticklabel_format(axis="y", useOffset=False)
    ax_b.set_ylabel("Robust back-off K\n(first slot)")
    ax_b.set_xlabel(f"local time ({TIME_ZONE})")
    fig.tight_layout()
    saved = _save(fig, out, "fig_beyond")
    plt.close(fig)
    return saved
