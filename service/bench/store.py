"""Benchmarks of the store: claiming a slot's steps for a fleet of houses.

Each run lists the houses left to step in a new slot (``houses_to_step``)
and claims them all in one call (``claim_steps``), as a replica does at the
start of a slot. SQLite in a temporary file always; PostgreSQL too when
``HEATMPC_BENCH_PG_URL`` names an empty database (it is migrated and filled).
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from sqlalchemy import insert

from service.bench import Record, record
from service.schemas.house import HouseSettings
from service.store import repo
from service.store.db import dialect_of, make_engine, make_sessions, upgrade
from service.store.models import House

HOUSES = 10_000
LEASE_S = 60


def _claims(url: str, runs: int) -> Record:
    upgrade(url)
    engine = make_engine(url)
    sessions = make_sessions(engine)
    house = {
        **HouseSettings(time_zone="UTC", mode="mpc", error_mode="one_step").model_dump(),
        "comfort": {},
        "active_version": 1,
        "window_start_s": 0,
        "created_s": 0,
    }
    with sessions.begin() as db:
        db.execute(insert(House), [{"id": f"bench-{i:05d}", **house} for i in range(HOUSES)])
    listed_s: list[float] = []
    claimed_s: list[float] = []
    for k in range(runs):
        slot_s = 900 * (k + 1)
        started = time.perf_counter()
        with sessions.begin() as db:
            ids = repo.houses_to_step(db, slot_s, 0, HOUSES)
        listed = time.perf_counter()
        with sessions.begin() as db:
            mine = repo.claim_steps(db, slot_s, ids, "bench", 0, LEASE_S)
        claimed_s.append(time.perf_counter() - listed)
        listed_s.append(listed - started)
        assert len(mine) == HOUSES
    engine.dispose()
    return record(
        f"step_claims_{HOUSES}_houses",
        claimed_s,
        db=dialect_of(url),
        houses_to_step_median_s=statistics.median(listed_s),
    )


def bench_step_claims(runs: int) -> Iterator[Record]:
    """A slot's steps of 10 000 houses listed and claimed (SQLite; PostgreSQL if given)."""
    with tempfile.TemporaryDirectory() as folder:
        yield _claims(f"sqlite:///{Path(folder) / 'claims.db'}", runs)
    pg_url = os.environ.get("HEATMPC_BENCH_PG_URL")
    if pg_url:
        yield _claims(pg_url, runs)


BENCHES = {"step_claims": bench_step_claims}
