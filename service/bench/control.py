"""Benchmarks of the whole controller: a 61-day closed loop (its solvers: ``bench/mpc.py``)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from service.bench import Record, record
from service.core.adaptation import AdaptationSettings
from service.core.closed_loop import LoopSettings, run_closed_loop
from service.core.model import EXAMPLE_HOUSE
from service.sim.rc_plant import drifting_example_plant

START = 1761955200  # 2025-11-01T00:00Z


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


BENCHES = {"closed_loop": bench_closed_loop}
