"""The paper's virtual experiment, reproduced against the EnergyPlus house.

1. Training data from the emulator: FullWinter (Nov 1 – Mar 31 under the
   local on-off thermostat with the night setback) and PRBSNOV (a
   safety-limited PRBS week from Nov 23).
2. Both models identified with the core (two stages, one-step objective).
3. Nov 1 – Dec 31 (61 days, the first 12 h under a PI thermostat), each
   controller against its own run of the emulator, in parallel processes:
   FullWinter MPC, PRBSNOV MPC, partially and fully adaptive MPC (starting
   from FullWinter, in both ErrorS modes), and the local thermostat, the
   baseline a household has today.
4. ``results.json``, ``report.md`` and figures in the output folder.
"""

from __future__ import annotations

import json
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from datetime import date, timedelta
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from service.core.adaptation import AdaptationSettings
from service.core.backoff import BackoffSettings
from service.core.closed_loop import LoopSettings, run_closed_loop
from service.core.comfort import ComfortSchedule
from service.core.heat_source import HeatSource
from service.core.identify import identify
from service.core.local_control import PIController
from service.core.mpc import MPCSettings, discomfort_kh
from service.core.prices import PUBLISH_HOUR, PriceSeries
from service.core.series import SLOT_S, Series
from service.emulator.house import HOUSES, HouseSpec
from service.emulator.house import TIME_ZONE as TIME_ZONE  # the zone of the runs' clocks
from service.emulator.plant import (
    EnergyPlusPlant,
    ForecastError,
    emulate,
    prbs_controller,
    thermostat_controller,
)
from service.io.params_json import params_from_dict, params_to_dict, write_params
from service.io.timeseries import write_series_csv

PAPER_TABLE_2 = {
    "FullWinter": {"energy_kwh": 803.73, "discomfort_kh": 534.39},
    "PRBSNOV": {"energy_kwh": 855.18, "discomfort_kh": 194.37},
    "PartiallyAdaptive": {"energy_kwh": 804.06, "discomfort_kh": 528.87},
    "FullyAdaptive": {"energy_kwh": 893.62, "discomfort_kh": 72.04},
}
YEAR = 2025  # the run periods' calendar: Nov 2025 – Mar 2026


@dataclass(frozen=True, slots=True)
class ExperimentSettings:
    epw: Path
    days: int = 61
    jobs: int = 2
    error_modes: tuple[str, ...] = ("one_step", "open_loop")
    primary_error_mode: str = "open_loop"
    forecast_error: bool = False
    via: str = "process"  # or "service": the MPCs run through ``heatmpc serve``
    prices: PriceSeries | None = None
    """Prices every MPC plans with, all known from the start (in process and through the
    service alike, so that the two agree); None: the paper's least energy."""
    progress: bool = True  # on stderr, when it is a terminal


def local_run(name: str, series: Series, started: float) -> dict[str, Any]:
    """The record of a run under a local controller, in the shape of an MPC run's."""
    low, high = ComfortSchedule().band(series.time_s, TIME_ZONE)
    return {
        "name": name,
        "time_s": series.time_s.tolist(),
        "t_in_c": series.t_in_c.tolist(),
        "t_out_c": series.t_out_c.tolist(),
        "q_heat_w": series.q_heat_w.tolist(),
        "t_low_c": low.tolist(),
        "t_up_c": high.tolist(),
        "kpis": {
            "energy_kwh": float(series.q_heat_w.sum() * SLOT_S / 3.6e6),
            "discomfort_kh": discomfort_kh(series.t_in_c, low, high, SLOT_S / 3600),
            "parameter_updates": 0,
            "mpc_solve_ms_median": None,
        },
        "wall_s": time.perf_counter() - started,
    }


def task_plant(task: dict[str, Any]) -> EnergyPlusPlant:
    """The emulated house of a task over its period: ``task["house"]`` names it (passive)."""
    begin = date.fromisoformat(task.get("begin", f"{YEAR}-11-01"))
    end = begin + timedelta(days=task["days"] - 1)
    error = ForecastError(seed=1) if task.get("forecast_error") else None
    spec = HOUSES[task.get("house", "passive")]
    return EnergyPlusPlant(Path(task["epw"]), begin, end, spec=spec, forecast_error=error)


def run_controller(task: dict[str, Any]) -> dict[str, Any]:
    """In a worker process: one controller over the experiment period.

    Beyond the paper's keys, an MPC task may name its ``house``, ask for the
    learned ``backoff`` (its quantile), plan with ``prices`` (``{"time_s": [...],
    "price_per_kwh": [...]}``) and a ``peak_weight_per_kw``, and command a device
    that takes setpoints (``command``, its thermostat's ``follower`` PI settings),
    and shorten the hours under the PI before the MPC (``warmup_h``; the paper's 12 h), and
    heat with a ``heat_source`` (:meth:`~service.core.heat_source.HeatSource.as_dict`).
    """
    started = time.perf_counter()
    plant = task_plant(task)
    q_max_w = plant.spec.q_max_w
    try:
        if task["kind"] == "thermostat":
            control = thermostat_controller(
                ComfortSchedule(), TIME_ZONE, q_max_w=q_max_w, pi_hours=12, start_s=plant.start_s
            )
            return local_run(task["name"], emulate(plant, control), started)
        params, _ = params_from_dict(task["params"])
        prices = task.get("prices")
        settings = LoopSettings(
            days=task["days"],
            time_zone=TIME_ZONE,
            mpc=MPCSettings(q_max_w=q_max_w),
            warmup=PIController(q_max_w=q_max_w),
            warmup_h=task.get("warmup_h", LoopSettings().warmup_h),
            adaptation=AdaptationSettings(strategy=task["strategy"], error_mode=task["error_mode"]),
            backoff=BackoffSettings(
                quantile=task["backoff"], upper=task.get("backoff_upper", False)
            )
            if task.get("backoff")
            else None,
            prices=None
            if prices is None
            else PriceSeries(
                time_s=np.array(prices["time_s"], dtype=np.int64),
                price_per_kwh=np.array(prices["price_per_kwh"], dtype=float),
            ),
            peak_weight_per_kw=task.get("peak_weight_per_kw"),
            command=task.get("command", "power"),
            setpoint_follower=PIController(**task["follower"]) if "follower" in task else None,
            price_publish_hour=task.get("price_publish_hour", PUBLISH_HOUR),
            house_id=task.get("house_id", ""),
            heat_source=HeatSource.from_dict(task.get("heat_source")),
        )
        result = run_closed_loop(plant, params, settings)
    finally:
        plant.close()
    kpis = result.kpis()
    kpis.pop("wall_time_s", None)
    extra = {} if result.backoff_k is None else {"backoff_k": result.backoff_k.tolist()}
    return extra | {
        "name": task["name"],
        "time_s": result.time_s.tolist(),
        "t_in_c": result.t_in_c.tolist(),
        "t_out_c": result.t_out_c.tolist(),
        "q_heat_w": result.q_heat_w.tolist(),
        "t_low_c": result.t_low_c.tolist(),
        "t_up_c": result.t_up_c.tolist(),
        "error_s": [None if not np.isfinite(v) else float(v) for v in result.error_s],
        "updates": [
            {
                "time_s": u.time_s,
                "accepted": u.accepted,
                "reason": u.reason,
                "Ai": None if u.params is None else u.params.Ai,
            }
            for u in result.updates
        ],
        "kpis": kpis,
        "wall_s": time.perf_counter() - started,
    }


def full_winter_data(epw: Path, spec: HouseSpec, progress: str | None = None) -> Series:
    """FullWinter's training data: Nov 1 – Mar 31 under the house's local thermostat."""
    plant = EnergyPlusPlant(epw, date(YEAR, 11, 1), date(YEAR + 1, 3, 31), spec=spec)
    try:
        return emulate(
            plant,
            thermostat_controller(
                ComfortSchedule(),
                TIME_ZONE,
                q_max_w=spec.q_max_w,
                pi_hours=12,
                start_s=plant.start_s,
            ),
            progress=progress,
        )
    finally:
        plant.close()


def _progress(message: str, settings: ExperimentSettings) -> None:
    if settings.progress and sys.stderr.isatty():
        tqdm.write(message, file=sys.stderr)


def run_paper_experiment(out: Path, settings: ExperimentSettings) -> dict[str, Any]:
    started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    (out / "training").mkdir(exist_ok=True)
    (out / "models").mkdir(exist_ok=True)

    label = "emulated slots" if settings.progress else None
    _progress("training data: FullWinter (Nov 1 - Mar 31, local thermostat) ...", settings)
    full_winter = full_winter_data(settings.epw, HOUSES["passive"], label)
    _progress("training data: PRBSNOV (PRBS week from Nov 23) ...", settings)
    plant = EnergyPlusPlant(settings.epw, date(YEAR, 11, 23), date(YEAR, 11, 29))
    try:
        prbs_week = emulate(plant, prbs_controller(plant.start_s), progress=label)
    finally:
        plant.close()
    models: dict[str, Any] = {}
    for name, series in (("FullWinter", full_winter), ("PRBSNOV", prbs_week)):
        write_series_csv(out / "training" / f"{name}.csv", series)
        fit = identify(series, seed=0)
        write_params(out / "models" / f"{name}.json", fit.params, {"fit": fit.fit.as_dict()})
        models[name] = {"params": params_to_dict(fit.params), "fit": fit.fit.as_dict()}
        _progress(
            f"identified {name}: one-step {fit.fit.rmse_one_step_c:.3f} K, "
            f"24 h {fit.fit.rmse_24h_c:.3f} K",
            settings,
        )

    base: dict[str, Any] = {
        "epw": str(settings.epw),
        "days": settings.days,
        "forecast_error": settings.forecast_error,
    }
    if settings.prices is not None:  # the MPCs' tasks: the thermostat ignores them
        base["prices"] = {
            "time_s": settings.prices.time_s.tolist(),
            "price_per_kwh": settings.prices.price_per_kwh.tolist(),
        }
        base["price_publish_hour"] = None
    tasks = [
        {**base, "name": "Thermostat", "kind": "thermostat"},
        {
            **base,
            "name": "FullWinter",
            "kind": "mpc",
            "params": models["FullWinter"]["params"],
            "strategy": "lti",
            "error_mode": settings.primary_error_mode,
        },
        {
            **base,
            "name": "PRBSNOV",
            "kind": "mpc",
            "params": models["PRBSNOV"]["params"],
            "strategy": "lti",
            "error_mode": settings.primary_error_mode,
        },
    ]
    for mode in settings.error_modes:
        for name, strategy in (("PartiallyAdaptive", "partial"), ("FullyAdaptive", "full")):
            tasks.append(
                {
                    **base,
                    "name": f"{name}:{mode}",
                    "kind": "mpc",
                    "params": models["FullWinter"]["params"],
                    "strategy": strategy,
                    "error_mode": mode,
                }
            )
    runs: dict[str, dict[str, Any]] = {}
    in_pool = tasks if settings.via == "process" else tasks[:1]  # the thermostat is local
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(settings.jobs, mp_context=context) as pool:
        futures = [pool.submit(run_controller, task) for task in in_pool]
        if settings.via == "service":
            from service.experiment.via_service import run_via_service

            _progress(f"{len(tasks) - 1} MPC houses through heatmpc serve ...", settings)
            runs.update(
                run_via_service(tasks[1:], out, settings.epw, date(YEAR, 11, 1), settings.days)
            )
        finished = tqdm(
            as_completed(futures),
            total=len(futures),
            desc="controllers",
            unit="run",
            disable=None if settings.progress else True,
        )
        for future in finished:
            run = future.result()
            runs[run["name"]] = run
            _progress(
                f"{run['name']} in {run['wall_s']:.0f} s: "
                f"{run['kpis']['energy_kwh']:.0f} kWh, {run['kpis']['discomfort_kh']:.1f} Kh",
                settings,
            )

    controllers: dict[str, Any] = {}
    for name in ("FullWinter", "PRBSNOV"):
        controllers[name] = runs[name]["kpis"]
    for name in ("PartiallyAdaptive", "FullyAdaptive"):
        controllers[name] = runs[f"{name}:{settings.primary_error_mode}"]["kpis"]
    controllers["Thermostat"] = runs["Thermostat"]["kpis"]
    loop = LoopSettings()  # the settings every MPC run used, its defaults
    results = {
        "controllers": controllers,
        "error_modes": {
            mode: {
                name: runs[f"{name}:{mode}"]["kpis"]
                for name in ("PartiallyAdaptive", "FullyAdaptive")
            }
            for mode in settings.error_modes
        },
        "paper_table_2": PAPER_TABLE_2,
        "models": models,
        "settings": {
            "period": f"{YEAR}-11-01 to {YEAR}-12-31 ({settings.days} days)",
            "weather": Path(settings.epw).name,
            "primary_error_mode": settings.primary_error_mode,
            "via": settings.via,
            "prices": None if settings.prices is None else "the --prices file, all known",
            "comfort": "20-24 C, 16 C lower limit 23:00-07:00 Europe/Oslo",
            "q_max_w": loop.mpc.q_max_w,
            "penalty_l": loop.mpc.penalty_l_w,
            "horizon_slots": loop.mpc.horizon,
            "error_window": loop.adaptation.window,
            "error_threshold_k": loop.adaptation.threshold_k,
            "training_days": loop.adaptation.training_days,
            "warmup_h": loop.warmup_h,
            "forecasts": "with errors growing to 1.5 K and x/e^0.5 a day ahead"
            if settings.forecast_error
            else "perfect, from the same weather file",
        },
        "wall_time_s": time.perf_counter() - started,
    }
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    (out / "runs.json").write_text(json.dumps(runs) + "\n", encoding="utf-8")
    from service.experiment.report import write_report

    write_report(out, results, runs)
    return results
