"""The experiment's MPC controllers run through the service, as houses would be.

One ``heatmpc serve`` (sim clock, SQLite in ``out/service``) holds one house
per controller, created over REST with the controller's model, strategy and
ErrorS mode. Each house is its own EnergyPlus process (``heatmpc emulate
--mode external``) with its own ``heatmpc gateway``; all are Zenoh clients
of one router, as in the compose file. The house's own PI thermostat heats
for the first 12 h (the paper's initialisation), then the service's
commands do. When the houses are done, each run is read back from the
service's REST API: the samples for the temperatures and the power applied,
the control steps for ErrorS and the solves, the parameter sets for the
re-identifications. The runs have the in-process runs' form, so the same
report is written from them; :func:`agreement` compares the two.
"""

from __future__ import annotations

import json
from datetime import date
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from service.core.comfort import ComfortSchedule
from service.core.mpc import discomfort_kh
from service.core.prices import PUBLISH_HOUR
from service.core.series import SLOT_S
from service.demo import Chain, price_bodies, wait_stored
from service.io.timeseries import parse_time
from service.schemas.common import from_s

WARMUP_H = 12.0
JOB_WAIT_S = 600.0
"""How long a house's step waits for its re-identification (``serve --sim-job-wait-s``)."""
ENERGY_TOLERANCE = 0.01  # relative
COST_TOLERANCE = 0.01  # relative, where both runs have a cost
DISCOMFORT_TOLERANCE = (0.05, 1.0)  # relative, or absolute Kh, whichever is larger


def house_id(name: str) -> str:
    """``PartiallyAdaptive:open_loop`` → ``partiallyadaptive-open-loop``: a valid house id."""
    return name.lower().replace(":", "-").replace("_", "-")


def house_settings(task: dict[str, Any], q_max_w: float) -> dict[str, Any]:
    """The service's house of an MPC task (``run_controller``'s form): the same settings the
    in-process loop reads (:func:`service.core.closed_loop.house_config`)."""
    return {
        "id": house_id(task["name"]),
        "mode": "mpc",
        "q_max_w": q_max_w,
        "strategy": task["strategy"],
        "error_mode": task["error_mode"],
        "backoff_quantile": task.get("backoff"),  # None: the paper's MPC, no back-off
        "backoff_upper": bool(task.get("backoff_upper", False)),
        "peak_weight_per_kw": task.get("peak_weight_per_kw"),
        "command": task.get("command", "power"),
        "heat_source": task.get("heat_source") or {"kind": "resistance"},
    }


def run_via_service(
    tasks: list[dict[str, Any]],
    out: Path,
    epw: Path,
    begin: date,
    days: int,
    *,
    time_zone: str = "Europe/Oslo",
    warmup_h: float = WARMUP_H,
    building: str = "passive",
) -> dict[str, dict[str, Any]]:
    """Run the MPC ``tasks`` (``run_controller``'s form) through one service; their runs.

    A task's ``prices`` are published on the bus by its house as a day-ahead
    market publishes them (``price_publish_hour``, as the in-process loop
    knows them), or put over REST at the start when all are known at once
    (``price_publish_hour`` None); a task that commands setpoints has its
    gateway follow them with the task's ``follower`` PI.
    """
    from service.emulator.house import HOUSES

    q_max_w = HOUSES[building].q_max_w
    work = out / "service"
    work.mkdir(parents=True, exist_ok=True)
    for old in [*work.glob("heatmpc.db*"), *work.glob("*.log"), *work.glob("*.prices.csv")]:
        old.unlink()
    chain = Chain(work, router=True)
    try:
        chain.start_router()
        # A fit ends before the house's next step, as within a wall-clock slot (and at once
        # in the in-process loop); the houses wait for their commands meanwhile.
        client = chain.start_service("--sim-job-wait-s", str(JOB_WAIT_S))
        houses = {house_id(task["name"]): task for task in tasks}
        for house, task in houses.items():
            client.post("/api/v1/houses", json=house_settings(task, q_max_w)).raise_for_status()
            client.post(
                f"/api/v1/houses/{house}/parameter-sets", json=task["params"]
            ).raise_for_status()
            if task.get("prices") and task.get("price_publish_hour", PUBLISH_HOUR) is None:
                for body in price_bodies(**task["prices"]):  # all known at once: over REST
                    client.put(f"/api/v1/houses/{house}/prices", json=body).raise_for_status()
        for house, task in houses.items():
            gateway = ["--idle-exit-s", f"{JOB_WAIT_S + 300:g}", "--q-max-w", f"{q_max_w:g}"]
            gateway += ["--wait-s", f"{JOB_WAIT_S + 30:g}"]  # a command may wait for a fit
            if "follower" in task:
                follower = task["follower"]
                gateway += [
                    "--follower-kp-w-per-k",
                    f"{follower['kp_w_per_k']!r}",
                    "--follower-ki-w-per-kh",
                    f"{follower['ki_w_per_kh']!r}",
                ]
            chain.start_gateway(house, *gateway, name=f"gateway-{house}")
            options = ["--warmup-h", f"{warmup_h:g}", "--building", building]
            options += ["--slot-timeout-s", f"{JOB_WAIT_S + 60:g}"]  # its command may wait
            hour = task.get("price_publish_hour", PUBLISH_HOUR)
            if task.get("prices") and hour is not None:  # day by day, on the bus
                path = work / f"{house}.prices.csv"
                write_prices(path, task["prices"])
                options += ["--prices", str(path), "--price-publish-hour", str(hour)]
            chain.start_house(
                house,
                epw,
                begin,
                days,
                *options,
                "--stats",
                str(work / f"{house}.json"),
                name=f"house-{house}",
            )
        chain.wait_for(
            [f"house-{house}" for house in houses], timeout_s=300 + days * len(houses) * 30
        )
        runs = {}
        for house, task in houses.items():
            stats = json.loads((work / f"{house}.json").read_text())
            wait_stored(client, house, stats)
            runs[task["name"]] = _run_from_service(
                client, house, task["name"], stats, time_zone, warmup_h
            )
        return runs
    finally:
        chain.stop()


def write_prices(path: Path, prices: dict[str, Any]) -> None:
    """A task's prices (``{"time_s": [...], "price_per_kwh": [...]}``) as the CSV of
    ``--prices``."""
    lines = ["time,price_per_kwh"]
    for t, p in zip(prices["time_s"], prices["price_per_kwh"], strict=True):
        lines.append(f"{from_s(int(t)).isoformat()},{float(p)!r}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _run_from_service(
    client: httpx.Client,
    house: str,
    name: str,
    stats: dict[str, Any],
    time_zone: str,
    warmup_h: float = WARMUP_H,
) -> dict[str, Any]:
    """One house's run, read back from the service; ``stats`` are the house's own."""
    start_s = parse_time(stats["start"])
    end_s = start_s + stats["slots"] * SLOT_S
    window = {"start": from_s(start_s).isoformat(), "end": from_s(end_s).isoformat()}
    base = f"/api/v1/houses/{house}"
    samples = client.get(f"{base}/samples", params=window).raise_for_status().json()
    steps = client.get(f"{base}/steps", params={**window, "limit": 10000}).raise_for_status().json()
    versions = client.get(f"{base}/parameter-sets").raise_for_status().json()
    time_s = np.array([parse_time(s["time"]) for s in samples], dtype=np.int64)
    if time_s.size != stats["slots"] or np.any(np.diff(time_s) != SLOT_S):
        raise RuntimeError(f"{house}: {time_s.size} samples stored, {stats['slots']} expected")
    t_in = np.array([s["t_in_c"] for s in samples], dtype=float)
    q_heat = np.array([s["q_heat_w"] for s in samples], dtype=float)
    low, high = ComfortSchedule().band(time_s, time_zone)
    by_slot = {parse_time(s["slot"]): s for s in steps}
    error_s = [by_slot.get(int(t), {}).get("error_s") for t in time_s]
    controlled_from = start_s + round(warmup_h * 3600)
    solves = [
        s
        for s in steps
        if parse_time(s["slot"]) >= controlled_from and s["solve_time_s"] is not None
    ]
    solve_s = np.array([s["solve_time_s"] for s in solves], dtype=float)
    refits = [v for v in versions if v["trigger"] == "error_s"]
    return {
        "name": name,
        "time_s": time_s.tolist(),
        "t_in_c": t_in.tolist(),
        "t_out_c": [float(s["t_out_c"]) for s in samples],
        "q_heat_w": q_heat.tolist(),
        "t_low_c": low.tolist(),
        "t_up_c": high.tolist(),
        "error_s": error_s,
        "updates": [
            {
                "time_s": parse_time(v["training_end"]) - SLOT_S,
                "accepted": v["status"] == "accepted",
                "reason": v["reason"],
                "Ai": v["params"]["Ai"],
            }
            for v in refits
        ],
        "kpis": {
            "energy_kwh": float(q_heat.sum() * SLOT_S / 3.6e6),
            "discomfort_kh": discomfort_kh(t_in, low, high, SLOT_S / 3600),
            "parameter_updates": sum(v["status"] == "accepted" for v in refits),
            "reidentifications": len(refits),
            "mpc_solve_ms_median": float(np.median(solve_s) * 1000) if solve_s.size else None,
            "mpc_steps": len(solves),
            "not_optimal_steps": sum(s["status"] != "optimal" for s in solves),
            "control_steps": len(steps),
        },
        "house": stats,
        "wall_s": stats["wall_s"],
    }


def agreement(
    service: dict[str, dict[str, Any]], in_process: dict[str, dict[str, Any]]
) -> dict[str, dict[str, Any]]:
    """Per controller: both KPIs, their differences and whether they are within tolerance
    (energy and, where both have one, cost within 1 %; discomfort within 5 % or 1 Kh)."""
    verdicts = {}
    for name, kpis in service.items():
        if name not in in_process:
            continue
        reference = in_process[name]
        energy_diff = kpis["energy_kwh"] - reference["energy_kwh"]
        discomfort_diff = kpis["discomfort_kh"] - reference["discomfort_kh"]
        allowed_kh = max(
            DISCOMFORT_TOLERANCE[0] * reference["discomfort_kh"], DISCOMFORT_TOLERANCE[1]
        )
        cost_diff_pct, cost_agrees = None, True
        if kpis.get("cost") is not None and reference.get("cost"):
            cost_diff = kpis["cost"] - reference["cost"]
            cost_diff_pct = 100 * cost_diff / reference["cost"]
            cost_agrees = abs(cost_diff) <= COST_TOLERANCE * abs(reference["cost"])
        verdicts[name] = {
            "energy_kwh": [reference["energy_kwh"], kpis["energy_kwh"]],
            "discomfort_kh": [reference["discomfort_kh"], kpis["discomfort_kh"]],
            "energy_diff_pct": 100 * energy_diff / reference["energy_kwh"],
            "discomfort_diff_kh": discomfort_diff,
            "cost_diff_pct": cost_diff_pct,
            "agrees": abs(energy_diff) <= ENERGY_TOLERANCE * reference["energy_kwh"]
            and abs(discomfort_diff) <= allowed_kh
            and cost_agrees,
        }
    return verdicts
