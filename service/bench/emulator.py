"""Benchmarks of the EnergyPlus house and of the whole paper experiment."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator
from datetime import date
from pathlib import Path

from service.bench import Record, record
from service.emulator.epw import bundled_epw


def bench_emulator(runs: int) -> Iterator[Record]:
    """Simulated days per wall second of the lock-step emulator (61 days, constant power)."""
    from service.emulator.plant import EnergyPlusPlant, emulate

    epw = bundled_epw()
    with tempfile.TemporaryDirectory() as folder:
        walls = []
        for _ in range(max(1, runs // 2)):
            started = time.perf_counter()
            plant = EnergyPlusPlant(epw, date(2025, 11, 1), date(2025, 12, 31), folder=Path(folder))
            try:
                emulate(plant, lambda _m: 900.0)
            finally:
                plant.close()
            walls.append(time.perf_counter() - started)
        yield record(
            "emulator_61d",
            walls,
            simulated_days=61,
            simulated_days_per_s=61 / min(walls),
            weather=epw.name,
        )


def bench_experiment(runs: int) -> Iterator[Record]:
    """``heatmpc experiment paper`` end to end: training, identification, seven 61-day runs."""
    from service.experiment.paper import ExperimentSettings, run_paper_experiment

    epw = bundled_epw()
    with tempfile.TemporaryDirectory() as folder:
        results = run_paper_experiment(Path(folder) / "paper", ExperimentSettings(epw=epw))
    yield record(
        "experiment_paper",
        [results["wall_time_s"]],
        controllers={k: round(v["discomfort_kh"], 1) for k, v in results["controllers"].items()},
    )


BENCHES = {"emulator": bench_emulator, "experiment": bench_experiment}
