"""A house with large south windows under a sunny sky: acceptance as an integrator sees it.

The case of issue 21, built from the project's own parts: the passive house
(:data:`service.emulator.house.HOUSES`) with 9 m of window on each south
zone instead of 4 m (23.4 m² facing south, 10.4 m² in the original), under
Oslo's TMYx year moved to a lower latitude (:func:`sunny_epw`: the sun's
path of 40° N, the beam irradiance four times, at most 900 W/m², the diffuse
twice; Oslo's temperatures). The FullWinter model is identified on the house's Nov–Mar
under its local thermostat, as in the paper experiment; then the household
thermostat and the FullyAdaptive and Robust rows of ``heatmpc experiment
beyond`` run for ``--days`` from Nov 1 on the in-process loop, and
:func:`summary` counts what acceptance let through:

    python -m service.experiment.sunny --out DIR [--days 61]

``DIR/sunny.json`` holds each row's energy, discomfort below the band,
re-fits asked and accepted, the accepted ones with an estimate at a bound,
their held-out errors, the slots under a model whose response to an hour's
heat is more than 3 times the first model's, and the MPC steps that were not optimal.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing
import re
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from datetime import date, timedelta
from pathlib import Path
from typing import Any, Final

import numpy as np

from service.core.adaptation import AdaptationSettings, heat_response_k
from service.core.backoff import BackoffSettings
from service.core.closed_loop import LoopSettings, run_closed_loop
from service.core.comfort import ComfortSchedule
from service.core.identify import identify
from service.core.local_control import PIController
from service.core.model import Params3R2C
from service.core.mpc import MPCSettings
from service.core.series import SLOT_S
from service.emulator.epw import bundled_epw
from service.emulator.house import HOUSES, HouseSpec
from service.emulator.plant import EnergyPlusPlant, emulate
from service.experiment.beyond import (
    THERMOSTATS,
    WARMUP_H,
    HouseholdThermostat,
    household_controller,
)
from service.experiment.paper import TIME_ZONE, YEAR, full_winter_data
from service.io.params_json import params_from_dict, params_to_dict

SUNNY_HOUSE: Final = replace(HOUSES["passive"], south_window_width_m=9.0)
LATITUDE_DEG: Final = 40.0
BEAM_SCALE: Final = 4.0
DIFFUSE_SCALE: Final = 2.0
MAX_DNI_WM2: Final = 900.0
"""A clear sky's beam at most: the scaled beam is clipped to it (and the diffuse part to 300)."""
MAX_DHI_WM2: Final = 300.0
STRONG_HEAT_FACTOR: Final = 3.0
"""A model 'too strong on heat': its response to an hour of 1 kW this many times the first's."""


def sunny_epw(
    target: Path,
    source: Path | None = None,
    *,
    beam_scale: float = BEAM_SCALE,
    warmer_k: float = 0.0,
) -> Path:
    """Oslo's TMYx (or ``source``) at :data:`LATITUDE_DEG`, its beam and diffuse irradiance scaled.

    EnergyPlus and the forecasts place the sun by the file's latitude, so the
    same hourly beam falls from a higher sun (Oslo's November noon: 8°; at
    40° N: 30°), and the scaled irradiance stands for a clearer sky: over Nov–Dec
    the horizontal irradiance averages 12.7 W/m² in Oslo's file, 50 W/m² in this one.
    ``warmer_k`` raises the air's temperature and dew point (a milder winter).
    """
    with open(source or bundled_epw(), newline="", encoding="latin-1") as handle:
        rows = list(csv.reader(handle))
    rows[0][1] = "Oslo TMYx at 40N sunnier (heatmpc)"
    rows[0][6] = f"{LATITUDE_DEG:.2f}"
    for row in rows[8:]:
        for column, scale, most in (
            (14, beam_scale, MAX_DNI_WM2),
            (15, DIFFUSE_SCALE, MAX_DHI_WM2),
        ):
            row[column] = f"{min(float(row[column]) * scale, most):.0f}"
        for column in (6, 7):  # dry bulb, dew point
            row[column] = f"{float(row[column]) + warmer_k:.1f}"
    target.parent.mkdir(parents=True, exist_ok=True)
    with open(target, "w", newline="", encoding="latin-1") as handle:
        csv.writer(handle, lineterminator="\n").writerows(rows)
    return target


def run_row(task: dict[str, Any]) -> dict[str, Any]:
    """In a worker process: one row over the period, every slot's version and status kept."""
    started = time.perf_counter()
    begin = date(YEAR, 11, 1)
    spec: HouseSpec = SUNNY_HOUSE
    plant = EnergyPlusPlant(
        Path(task["epw"]), begin, begin + timedelta(days=task["days"] - 1), spec=spec
    )
    try:
        if task["name"] == "Thermostat":
            thermostat = HouseholdThermostat(q_max_w=spec.q_max_w, **THERMOSTATS["passive"])
            series = emulate(plant, household_controller(thermostat))
            low, _ = ComfortSchedule().band(series.time_s, TIME_ZONE)
            return {
                "name": task["name"],
                "energy_kwh": float(series.q_heat_w.sum() * SLOT_S / 3.6e6),
                "below_kh": float(np.maximum(low - series.t_in_c, 0).sum() * SLOT_S / 3600),
                "wall_s": time.perf_counter() - started,
            }
        params, _ = params_from_dict(task["params"])
        settings = LoopSettings(
            days=task["days"],
            time_zone=TIME_ZONE,
            mpc=MPCSettings(q_max_w=spec.q_max_w),
            warmup=PIController(q_max_w=spec.q_max_w),
            warmup_h=WARMUP_H,
            adaptation=AdaptationSettings(strategy="full", error_mode="open_loop"),
            backoff=BackoffSettings() if task["name"] == "Robust" else None,
            house_id=task["name"],
        )
        result = run_closed_loop(plant, params, settings)
    finally:
        plant.close()
    below = np.maximum(result.t_low_c - result.t_in_c, 0) * SLOT_S / 3600
    return {
        "name": task["name"],
        "energy_kwh": float(result.q_heat_w.sum() * SLOT_S / 3.6e6),
        "below_kh": float(below.sum()),
        "below_kh_per_slot": below.tolist(),
        "version": result.version.tolist(),
        "q_heat_w": result.q_heat_w.tolist(),
        "status": list(result.plan_status),
        "updates": [
            {
                "time_s": u.time_s,
                "accepted": u.accepted,
                "reason": u.reason,
                "version": u.version,
                "params": None if u.params is None else params_to_dict(u.params),
            }
            for u in result.updates
        ],
        "wall_s": time.perf_counter() - started,
    }


HELD_OUT = re.compile(r"-> ([0-9.]+) K on the held-out day")


def summary(row: dict[str, Any], first: Params3R2C) -> dict[str, Any]:
    """What acceptance let through in one row (see the module doc)."""
    if "updates" not in row:
        return {k: row[k] for k in ("energy_kwh", "below_kh")}
    accepted = [u for u in row["updates"] if u["accepted"]]
    response = {0: heat_response_k(first)}
    for u in accepted:
        response[u["version"]] = heat_response_k(params_from_dict(u["params"])[0])
    strong = {v for v, r in response.items() if r > STRONG_HEAT_FACTOR * response[0]}
    versions = np.array(row["version"])
    below = np.array(row["below_kh_per_slot"])
    under_strong = np.isin(versions, sorted(strong))
    held = [float(m.group(1)) for u in accepted if (m := HELD_OUT.search(u["reason"]))]
    reasons: dict[str, int] = {}
    for u in row["updates"]:
        if not u["accepted"]:
            for rule in _rules(u["reason"]):
                reasons[rule] = reasons.get(rule, 0) + 1
    return {
        "energy_kwh": row["energy_kwh"],
        "below_kh": row["below_kh"],
        "refits": len(row["updates"]),
        "accepted": len(accepted),
        "accepted_at_bounds": sum(
            "no worse there with an estimate at a bound" in u["reason"]
            or "; proved by the data" in u["reason"]
            for u in accepted
        ),
        "accepted_held_at_parents": sum("held at the parent's" in u["reason"] for u in accepted),
        "held_out_rmse_c": {
            "max": max(held, default=None),
            "median": float(np.median(held)) if held else None,
            "above_1k": sum(h > 1.0 for h in held),
        },
        "heat_response_k_per_kw": {"first": response[0], "max": max(response.values())},
        "slots_under_strong_heat": int(under_strong.sum()),
        "slots": int(versions.size),
        "below_kh_under_strong_heat": float(below[under_strong].sum()),
        "not_optimal_steps": sum(s not in ("optimal", "warmup") for s in row["status"]),
        "solver_failed_steps": sum(s == "solver_failed" for s in row["status"]),
        "refused_by": reasons,
    }


def _rules(reason: str) -> list[str]:
    """The rules a refusal names, by the words of each."""
    words = {
        "not better on the fitted days": "fitted",
        "worse on the held-out day": "held_out",
        "at a bound": "at_bounds",
        "above the floor": "floor",
        "response to heat": "heat_response",
        "MPC": "mpc",
        "unphysical": "unphysical",
        "no fit": "no_fit",
    }
    return [name for phrase, name in words.items() if phrase in reason] or ["other"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--days", type=int, default=61)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--beam", type=float, default=BEAM_SCALE, help="the beam's scale")
    parser.add_argument("--warmer", type=float, default=0.0, help="K added to the air")
    args = parser.parse_args()
    started = time.perf_counter()
    epw = sunny_epw(args.out / "sunny.epw", beam_scale=args.beam, warmer_k=args.warmer)
    fit = identify(full_winter_data(epw, SUNNY_HOUSE), seed=0)
    base = {"epw": str(epw), "days": args.days, "params": params_to_dict(fit.params)}
    tasks = [{**base, "name": name} for name in ("Thermostat", "FullyAdaptive", "Robust")]
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(args.jobs, mp_context=context) as pool:
        rows = list(pool.map(run_row, tasks))
    results = {
        "days": args.days,
        "weather": {"beam_scale": args.beam, "warmer_k": args.warmer},
        "first_model": params_to_dict(fit.params),
        "rows": {row["name"]: summary(row, fit.params) for row in rows},
        "wall_s": time.perf_counter() - started,
    }
    (args.out / "sunny.json").write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    (args.out / "runs.json").write_text(json.dumps(rows) + "\n", encoding="utf-8")
    print(json.dumps(results["rows"], indent=2))


if __name__ == "__main__":
    main()
