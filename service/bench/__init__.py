"""Benchmarks: each yields records ``{"bench": NAME, "median_s": …, "runs": …, …}``.

A record carries ``baseline_median_s`` and ``ratio`` (ours over the
baseline) where a baseline runs in the same process on the same inputs:
these machines are shared and noisy, so the ratio is the figure that holds.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterator
from typing import Any

Record = dict[str, Any]
Bench = Callable[[int], Iterator[Record]]


def timings(fn: Callable[[], object], runs: int, warmup: int = 1) -> list[float]:
    """Wall-clock seconds of ``runs`` calls of ``fn``, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(runs):
        started = time.perf_counter()
        fn()
        out.append(time.perf_counter() - started)
    return out


def record(
    bench_name: str,
    timings_s: list[float],
    baseline_timings_s: list[float] | None = None,
    **extra: Any,
) -> Record:
    """The JSON record of one benchmark: medians of wall-clock timings, and their ratio."""
    median = statistics.median(timings_s)
    out: Record = {"bench": bench_name, "median_s": median, "runs": len(timings_s)}
    if baseline_timings_s:
        base = statistics.median(baseline_timings_s)
        out["baseline_median_s"] = base
        out["ratio"] = median / base
    out.update(extra)
    return out


def registry() -> dict[str, Bench]:
    from service.bench import chaos, control, emulator, fleet, identification, mpc, service, store

    return {
        **identification.BENCHES,
        **mpc.BENCHES,
        **control.BENCHES,
        **service.BENCHES,
        **fleet.BENCHES,
        **chaos.BENCHES,
        **store.BENCHES,
        **emulator.BENCHES,
    }
