"""Prometheus metrics of the service, all named ``heatmpc_…``, served at ``GET /metrics``.

The metrics live in a registry of their own (not prometheus-client's global
one), so that a scrape shows only what the service defines, plus the
process' own CPU, memory and file descriptors. The ``record_…`` functions
are the only writers: the control step, the jobs and the ingestion paths
call them once per event; ``GET /metrics``
(:mod:`service.api.routes.metrics`) renders the registry.

Label values are bounded: houses, step statuses, fallback flags, job
outcomes, ingestion paths (``rest``, ``zenoh``) and drop reasons are small
fixed sets (a house id is validated on creation).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    ProcessCollector,
)

REGISTRY = CollectorRegistry(auto_describe=True)
ProcessCollector(namespace="heatmpc", registry=REGISTRY)

STEPS = Counter(
    "heatmpc_control_steps",
    "Control steps taken, by the plan's status (optimal, inaccurate, failed, manual, …)",
    ["status"],
    registry=REGISTRY,
)
FALLBACKS = Counter(
    "heatmpc_control_step_fallbacks",
    "Control steps that carried a fallback flag (forecast_persistence, no_measurement, …)",
    ["fallback"],
    registry=REGISTRY,
)
SOLVE_TIME = Histogram(
    "heatmpc_mpc_solve_seconds",
    "Time the MPC took to solve one control step's plan",
    buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0),
    registry=REGISTRY,
)
ERROR_S = Gauge(
    "heatmpc_error_s_kelvin",
    "ErrorS of each house at its last control step: the sum of |prediction error| in K",
    ["house"],
    registry=REGISTRY,
)
JOBS = Counter(
    "heatmpc_jobs",
    "Re-identification jobs finished, by outcome (accepted, rejected, no_candidate, failed)",
    ["outcome"],
    registry=REGISTRY,
)
VERSIONS = Counter(
    "heatmpc_parameter_versions",
    "Parameter-set versions recorded by jobs, accepted or rejected",
    ["verdict"],
    registry=REGISTRY,
)
SAMPLES = Counter(
    "heatmpc_samples_ingested",
    "Samples stored, by the path they came by (rest, zenoh)",
    ["path"],
    registry=REGISTRY,
)
DROPPED = Counter(
    "heatmpc_payloads_dropped",
    "Zenoh payloads dropped, by reason (malformed, another house, unknown house, unstorable)",
    ["reason"],
    registry=REGISTRY,
)
DATABASE_UNAVAILABLE = Counter(
    "heatmpc_database_unavailable",
    "Requests answered 503 because the database did not answer (down, refused, gone)",
    registry=REGISTRY,
)
BUS_CONNECTED = Gauge(
    "heatmpc_bus_connected",
    "1 while the service's Zenoh session is open, 0 while it is connecting or off",
    registry=REGISTRY,
)

JobOutcome = Literal["accepted", "rejected", "no_candidate", "failed"]
IngestPath = Literal["rest", "zenoh", "mqtt"]


def record_step(
    house_id: str,
    status: str,
    fallbacks: Iterable[str],
    solve_time_s: float | None,
    error_s: float | None,
) -> None:
    """One control step: its status, each fallback flag, its solve time and ErrorS (K)."""
    STEPS.labels(status).inc()
    for flag in fallbacks:
        FALLBACKS.labels(flag).inc()
    if solve_time_s is not None:
        SOLVE_TIME.observe(solve_time_s)
    if error_s is not None:
        ERROR_S.labels(house_id).set(error_s)


def record_job(outcome: JobOutcome) -> None:
    JOBS.labels(outcome).inc()


def record_version(accepted: bool) -> None:
    VERSIONS.labels("accepted" if accepted else "rejected").inc()


def record_samples(path: IngestPath, count: int) -> None:
    SAMPLES.labels(path).inc(count)


def record_database_unavailable() -> None:
    DATABASE_UNAVAILABLE.inc()


def record_drop(reason: str) -> None:
    DROPPED.labels(reason).inc()


def record_bus(connected: bool) -> None:
    BUS_CONNECTED.set(1.0 if connected else 0.0)
