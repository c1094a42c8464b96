"""Benchmarks of the controller: MPC re-solves and a 61-day closed loop.

Solves are timed by the wall clock around the whole call: Clarabel's own
reported solve time was seen to drift upward over thousands of re-solves of
one object while the wall time stayed flat.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from service.bench import Record, record
from service.bench.clarabel_direct import DirectClarabelMPC
from service.core.adaptation import AdaptationSettings
from service.core.closed_loop import LoopSettings, run_closed_loop
from service.core.comfort import ComfortSchedule
from service.core.horizon import Forecast, HorizonInputs, build_inputs
from service.core.mpc import MPC, OPTIMAL
from service.sim.rc_plant import EXAMPLE_HOUSE, drifting_example_plant
from service.sim.weather import synthetic_weather

START = 1761955200  # 2025-11-01T00:00Z


def _instances(count: int, cold: bool, seed: int = 0) -> list[tuple[np.ndarray, HorizonInputs]]:
    """Control-step instances: states and 24 h forecasts along two simulated days."""
    rng = np.random.default_rng(seed)
    times = START + 900 * np.arange(96 * 3, dtype=np.int64)
    weather = synthetic_weather(times, rng)
    out = []
    for i in range(count):
        k = (i * 7) % 96
        if cold:
            x0 = np.array([rng.uniform(5.0, 14.0), rng.uniform(0.0, 10.0)])
            t_out = weather.t_out_c + rng.uniform(-25.0, 0.0)
        else:
            x0 = np.array([rng.uniform(19.5, 22.0), rng.uniform(14.0, 17.0)])
            t_out = weather.t_out_c
        forecast = Forecast(times[k:], t_out[k:], weather.ghi_wm2[k:])
        inputs = build_inputs(
            int(times[k]),
            96,
            time_zone="Europe/Oslo",
            schedule=ComfortSchedule(),
            forecast=forecast,
        )
        out.append((x0, inputs))
    return out


def _compare(name: str, runs: int, cold: bool) -> Record:
    instances = _instances(max(runs, 1) * 40, cold)
    ours, baseline, plain = MPC(EXAMPLE_HOUSE), DirectClarabelMPC(EXAMPLE_HOUSE), MPC(EXAMPLE_HOUSE)
    ours_s: list[float] = []
    base_s: list[float] = []
    plain_s: list[float] = []
    optimal = 0
    energy_gap = 0.0
    # The first instance runs once more, untimed, to warm both up.
    for i, (x0, inputs) in enumerate([instances[0], *instances]):
        started = time.perf_counter()
        plan = ours.solve(x0, inputs)
        ours_time = time.perf_counter() - started
        started = time.perf_counter()
        q_w, status, _ = baseline.solve(x0, inputs)
        base_time = time.perf_counter() - started
        started = time.perf_counter()
        plain.solve(x0, inputs, via_reference=True)
        plain_time = time.perf_counter() - started
        if i == 0:
            continue
        ours_s.append(ours_time)
        base_s.append(base_time)
        plain_s.append(plain_time)
        optimal += plan.status == OPTIMAL and status == "Solved"
        energy_gap = max(energy_gap, abs(plan.energy_kwh - q_w.sum() * 0.25 / 1000))
    return record(
        name,
        ours_s,
        base_s,
        cvxpy_solve_median_s=statistics.median(plain_s),
        cvxpy_ratio=statistics.median(plain_s) / statistics.median(base_s),
        optimal_fraction=optimal / len(instances),
        max_energy_gap_kwh=energy_gap,
        baseline_is="Clarabel's Python API on the hand-built sparse QP, data updated in place",
    )


def bench_mpc(runs: int) -> Iterator[Record]:
    """MPC re-solves against Clarabel called directly, normal and cold-start instances."""
    yield _compare("mpc_resolve", runs, cold=False)
    yield _compare("mpc_resolve_cold_start", runs, cold=True)


def bench_closed_loop(runs: int) -> Iterator[Record]:
    """61 days of the fully adaptive controller against a 3R2C house that drifts on day 20."""
    days = 61
    walls: list[float] = []
    kpis: dict[str, Any] = {}
    for _ in range(max(1, runs // 5)):
        plant = drifting_example_plant(START, days, drift_after_days=20)
        settings = LoopSettings(
            days=days, adaptation=AdaptationSettings(strategy="full", error_mode="open_loop")
        )
        result = run_closed_loop(plant, EXAMPLE_HOUSE, settings)
        walls.append(result.wall_time_s)
        kpis = result.kpis()
    kpis.pop("wall_time_s", None)
    yield record("closed_loop_61d_full", walls, days=days, **kpis)


BENCHES = {"mpc": bench_mpc, "closed_loop": bench_closed_loop}
