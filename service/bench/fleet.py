"""A fleet in sim clock: R replicas of ``heatmpc serve`` on one database, N houses, whole slots.

The bench starts the replicas as real processes (Zenoh peers on loopback,
each listening on its own port), registers the houses over REST, writes
each a week of history and a forecast over the run straight into the
database (what a migration of an existing fleet would load; REST would
take longer than the run), then, slot after slot, publishes every house's
reading on Zenoh. Every replica hears every reading; the house's owner
(rendezvous hashing over the replicas' leases) stores and steps it, the
others hold it for a takeover, and the claims keep a step single. A slot's time is from the first
reading put to the last of its N steps stored (polled in the database).
The first slot is cold (each house's MPC built, each state estimated from
the week) and is reported apart; ``slot_s`` is the median of the warm slots
with every replica alive.

``--kill-one`` SIGKILLs one replica during a slot, as soon as it holds
claims whose steps are not stored (or once half the slot's steps are):
its houses pass to the survivors once its replica's lease ends: each
stores the readings it held of them and steps them (their MPCs built
cold), and the sweep steps any claim it left. ``killed_slot_s`` is that
slot's time; the slots after it run on the survivors, their median
``survivor_slot_s`` (and each in ``survivor_slot_times_s``), apart from
``slot_s``. ``houses_held``: the houses each live replica owns at the end.

Counted, not timed: ``steps_missing`` (house-slots without a stored step
at the end), ``steps_duplicated`` (commands received on Zenoh for a house
and slot already commanded). ``per_step_ms`` is the replicas' CPU time
(user + system, from ``/proc``) over the warm slots per house-step: the
cost of a step on one core, ingestion of its reading included.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

from service.bench import Record
from service.bench.replicas import START_S, Replica, database, history, register
from service.control.membership import owned
from service.demo import wait_healthy
from service.schemas.common import from_s
from service.store import repo
from service.store.db import dialect_of, make_engine
from service.store.models import ControlStep, StepClaim

STEP_LEASE_S = 20
"""The replicas' lease in the bench: a killed replica's houses pass on within it."""


@dataclass(frozen=True)
class FleetOptions:
    """``--db`` (a URL, or ``sqlite`` / ``postgresql`` for a throw-away one), houses, replicas."""

    db: str = "sqlite"
    houses: int = 1000
    replicas: int = 1
    kill_one: bool = False

    def check(self) -> None:
        """Refuse what cannot run, naming the option."""
        if self.houses < 1:
            raise ValueError(f"--houses: at least 1, got {self.houses}")
        if self.replicas < 1:
            raise ValueError(f"--replicas: at least 1, got {self.replicas}")
        if self.kill_one and self.replicas < 2:
            raise ValueError("--kill-one: needs --replicas 2 or more (a survivor)")
        dialect = self.dialect
        if dialect not in ("sqlite", "postgresql"):
            raise ValueError(f"--db: sqlite, postgresql or a URL of either, got {self.db!r}")
        if dialect == "sqlite" and self.replicas != 1:
            raise ValueError("--replicas: SQLite is one writer, one replica; use PostgreSQL")

    @property
    def dialect(self) -> str:
        if self.db in ("sqlite", "postgresql"):
            return self.db
        try:
            return dialect_of(self.db)
        except Exception:
            return ""


def _stored(engine: Engine, slot_s: int) -> int:
    with engine.connect() as connection:
        count = connection.scalar(
            select(func.count()).select_from(ControlStep).where(ControlStep.slot_s == slot_s)
        )
    return int(count or 0)


def _claims_of(engine: Engine, slot_s: int, pid: int) -> int:
    """Claims of ``slot_s`` that the replica of process ``pid`` holds (its steps unstored)."""
    with engine.connect() as connection:
        count = connection.scalar(
            select(func.count())
            .select_from(StepClaim)
            .where(StepClaim.slot_s == slot_s, StepClaim.owner.like(f"%:{pid}:%"))
        )
    return int(count or 0)


def _houses_held(engine: Engine, replicas: list[Replica], ids: list[str]) -> list[int | None]:
    """The houses each live replica owns by the end (rendezvous over the live leases)."""
    with Session(engine) as db:
        live = repo.live_replicas(db, repo.now_s())
    if len(live) <= 1 and dialect_of(str(engine.url)) == "sqlite":
        return [len(ids) if r.alive else None for r in replicas]
    out: list[int | None] = []
    for replica in replicas:
        name = next((n for n in live if f":{replica.process.pid}:" in n), None)
        out.append(None if name is None or not replica.alive else len(owned(ids, name, live)))
    return out


def run_fleet(options: FleetOptions, runs: int) -> Record:
    """Run the fleet over a cold slot, ``runs`` warm slots and, with ``kill_one``, one more."""
    import zenoh

    from service.bus.zenoh_bus import make_config

    options.check()
    slots = 1 + runs + (1 if options.kill_one else 0)
    kill_slot = 1 + runs // 2 if options.kill_one else -1
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp, database(options.db, Path(tmp)) as (db_url, _):
        folder = Path(tmp)
        replicas = [Replica(folder, 0, db_url, lease_s=STEP_LEASE_S)]
        wait_healthy(replicas[0].client)  # the first migrates the database
        replicas += [
            Replica(folder, i, db_url, lease_s=STEP_LEASE_S) for i in range(1, options.replicas)
        ]
        engine = make_engine(db_url)
        try:
            for replica in replicas:
                wait_healthy(replica.client)
            ids = [f"house-{i:05d}" for i in range(options.houses)]
            register(replicas, ids)
            history(engine, ids, slots)
            endpoints = [f"tcp/127.0.0.1:{r.zenoh_port}" for r in replicas]
            session: Any = zenoh.open(make_config("peer", connect=endpoints))
            commands: Counter[tuple[str, str]] = Counter()
            guard = threading.Lock()

            def heard(sample: Any) -> None:
                doc = json.loads(sample.payload.to_bytes())
                with guard:
                    commands[(doc["house"], doc["slot"])] += 1

            session.declare_subscriber("heatmpc/*/command", heard)
            time.sleep(2.0)  # the peers' subscriptions reach each other
            block = zenoh.CongestionControl.BLOCK
            slot_times: list[float] = []  # warm, every replica alive
            survivor_times: list[float] = []  # after the kill
            killed_slot_s = None
            killed_holding = 0
            cold_slot_s = None
            cpu_warm = 0.0
            for k in range(slots):
                slot_s = START_S + 900 * k
                at = from_s(slot_s).isoformat()
                cpu_before = sum(r.cpu_s() for r in replicas if r.alive)
                started = time.perf_counter()
                for i, house in enumerate(ids):
                    row = {"time": at, "t_in_c": round(20.0 + (i % 20) * 0.05, 2), "t_out_c": -2.0}
                    row |= {"ghi_wm2": 0.0, "q_heat_w": 1500.0}
                    payload = json.dumps({"house": house, "samples": [row]})
                    session.put(f"heatmpc/{house}/measurements", payload, congestion_control=block)
                limit = started + 300 + 0.1 * options.houses + 3 * STEP_LEASE_S
                stored = 0
                while time.perf_counter() < limit:
                    stored = _stored(engine, slot_s)
                    if k == kill_slot and all(r.alive for r in replicas):
                        # The victim: a replica that holds claims not yet stepped (whichever
                        # claimed first), else the last one once half the slot is stored.
                        held = {r: _claims_of(engine, slot_s, r.process.pid) for r in replicas}
                        holder = next((r for r in replicas if held[r]), None)
                        victim = holder or replicas[-1]
                        if holder is not None or stored >= options.houses // 2:
                            victim.process.send_signal(signal.SIGKILL)
                            victim.process.wait(10)
                            killed_holding = held[victim]
                    if stored >= options.houses:
                        break
                    time.sleep(0.02 if k == kill_slot else 0.1)
                elapsed = time.perf_counter() - started
                if k == 0:
                    cold_slot_s = elapsed
                elif k == kill_slot:
                    killed_slot_s = elapsed
                elif 0 <= kill_slot < k:
                    survivor_times.append(elapsed)
                else:
                    slot_times.append(elapsed)
                    cpu_warm += sum(r.cpu_s() for r in replicas if r.alive) - cpu_before
                if stored < options.houses:
                    break  # a slot short of steps ends the run: the count says so
            time.sleep(2.0)  # the last commands on their way
            rss = [r.rss_mb() for r in replicas]
            houses_held = _houses_held(engine, replicas, ids)
            session.close()
            with engine.connect() as connection:
                steps = int(
                    connection.scalar(
                        select(func.count())
                        .select_from(ControlStep)
                        .where(ControlStep.slot_s >= START_S)
                    )
                    or 0
                )
        finally:
            for replica in replicas:
                replica.stop()
            engine.dispose()
    warm_steps = len(slot_times) * options.houses
    result: Record = {
        "bench": "fleet",
        "houses": options.houses,
        "replicas": options.replicas,
        "db": options.dialect,
        "slots": slots,
        "slot_s": statistics.median(slot_times) if slot_times else None,
        "cold_slot_s": cold_slot_s,
        "slot_times_s": [round(t, 3) for t in slot_times],
        "per_step_ms": 1000 * cpu_warm / warm_steps if warm_steps else None,
        "steps_missing": options.houses * slots - steps,
        "steps_duplicated": sum(n - 1 for n in commands.values() if n > 1),
        "commands": sum(commands.values()),
        "rss_mb": rss,
        "rss_kb_per_house": [
            None if r is None else round(1024 * r / options.houses, 1) for r in rss
        ],
        "houses_held": houses_held,
        "step_lease_s": STEP_LEASE_S,
        "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in os.getloadavg()],
    }
    if options.kill_one:
        result["killed_slot_s"] = killed_slot_s
        result["killed_holding_claims"] = killed_holding
        result["survivor_slot_s"] = statistics.median(survivor_times) if survivor_times else None
        result["survivor_slot_times_s"] = [round(t, 3) for t in survivor_times]
    return result


def bench_fleet(runs: int, options: FleetOptions | None = None) -> Iterator[Record]:
    """A fleet's whole slots in sim clock: N houses on R replicas of one database."""
    yield run_fleet(options or FleetOptions(), runs)


BENCHES = {"fleet": bench_fleet}
