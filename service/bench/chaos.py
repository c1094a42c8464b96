"""Faults as a repeatable run: replicas killed, PostgreSQL stopped, the router killed.

``heatmpc bench chaos`` starts a Zenoh router (``heatmpc router``) and R
replicas of ``heatmpc serve`` (sim clock, Zenoh clients of that router) on
one PostgreSQL database, registers N houses and writes their history
(:mod:`service.bench.replicas`), then runs the slots on the wall's pace,
one every ``slot_s`` seconds, for ``minutes``. Each slot, every house
gets one reading: the even houses over REST (a client posting to the
replicas in turn, retrying another on a refusal or a 503, as a real one
would), the odd ones on Zenoh (put through the router). Only a 2xx is an
acknowledgement; a bus put is never acknowledged, so it is accounted for
apart: stored, or counted as dropped by a replica (``/metrics``), or not
accounted for (what a dead router or a killed replica took with it).

Meanwhile, at moments drawn from ``seed`` (:func:`schedule`), one fault at
a time, each mended before the next:

- ``replica_kill``: SIGKILL of a replica, and its restart on the same
  ports after a random down time;
- ``database_restart``: ``pg_ctl stop -m fast``, then ``pg_ctl start``
  (only on a cluster the bench started, or a data folder given with
  ``--pg-data``; else skipped, and the record says why);
- ``router_kill``: SIGKILL of the router, and its restart on its port.

At the end, counted (exact): samples acknowledged and stored, double
steps (a house and slot with two rows of ``control_steps``, and commands
heard twice for one), the slots without a step by the fault that preceded
them, the 5xx answers by status, and the longest a house went without a
command heard on Zenoh (seconds of the run, and slots).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import random
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from prometheus_client.parser import text_string_to_metric_families
from sqlalchemy import func, select

from service.bench import Record
from service.bench.replicas import START_S, Replica, database, history, register
from service.demo import wait_healthy
from service.ports import free_port
from service.schemas.common import from_s
from service.store.cluster import Cluster, find_bindir
from service.store.db import dialect_of, make_engine
from service.store.models import ControlStep, Sample

STEP_LEASE_S = 4
"""The replicas' lease: a dead replica's claims pass on within it."""
SLOT_S = 6.0
"""Wall seconds a slot lasts in the run: longer than a killed replica's restart."""
KINDS = ("replica_kill", "database_restart", "router_kill")
DOWN_S = {"replica_kill": (0.0, 1.0), "database_restart": (0.5, 3.0), "router_kill": (0.5, 3.0)}
"""How long each kind keeps its part down, drawn uniformly (seconds)."""
GAP_S = (1.0, 4.0)
"""The pause after a fault is mended before the next, drawn uniformly (seconds)."""
ATTRIBUTION_SLOTS = 3
"""A slot without a step is the last fault's if that fault began at most this many slots
before it; else nobody's (``none``)."""
REST_TIMEOUT_S = 10.0
RESTART_TIMEOUT_S = 180.0
"""The longest a restarted replica may take to answer (a loaded machine's start-up)."""
WARM_UP_S = 120.0
"""The longest the cold slot 0 may take to be ingested and stepped, before the run."""
FORECAST_SPARE_SLOTS = 60
"""Slots of forecast written past twice the run's, for a run that its faults lengthen."""


@dataclass(frozen=True)
class ChaosOptions:
    """``--db``, ``--houses``, ``--replicas``, ``--minutes``, ``--seed``, ``--pg-data``."""

    db: str = "postgresql"
    houses: int = 20
    replicas: int = 2
    minutes: float = 2.0
    seed: int = 0
    pg_data: Path | None = None
    slot_s: float = SLOT_S

    def check(self) -> None:
        """Refuse what cannot run, naming the option."""
        if self.houses < 2:
            raise ValueError(f"--houses: at least 2 (REST and Zenoh), got {self.houses}")
        if self.replicas < 1:
            raise ValueError(f"--replicas: at least 1, got {self.replicas}")
        if not (math.isfinite(self.minutes) and self.minutes > 0):
            raise ValueError(f"--minutes: a positive number, got {self.minutes}")
        if not (math.isfinite(self.slot_s) and self.slot_s >= 1):
            raise ValueError(f"--slot-s: at least 1, got {self.slot_s}")
        if self.db != "postgresql":
            try:
                dialect = dialect_of(self.db)
            except Exception:
                dialect = ""
            if dialect != "postgresql":
                raise ValueError(
                    f"--db: postgresql (a throw-away cluster) or a PostgreSQL URL, got {self.db!r}"
                )
        if self.pg_data is not None:
            if self.db == "postgresql":
                raise ValueError("--pg-data: only with a --db URL (the bench's own cluster is its)")
            if not (self.pg_data / "PG_VERSION").is_file():
                raise ValueError(f"--pg-data: no PostgreSQL data folder at {self.pg_data}")


SKIPPED_DATABASE = "the bench did not start this PostgreSQL; give --pg-data DIR to stop it"


def fault_kinds(database_controlled: bool) -> tuple[tuple[str, ...], dict[str, str]]:
    """The kinds of the run, and those left out with the reason: PostgreSQL is stopped only
    when the bench started it or was given its data folder."""
    if database_controlled:
        return KINDS, {}
    kinds = tuple(k for k in KINDS if k != "database_restart")
    return kinds, {"database_restart": SKIPPED_DATABASE}


@dataclass(frozen=True)
class Fault:
    """One fault of the schedule: its kind, the replica it hits, how long its part is down,
    and the pause after it is mended."""

    kind: str
    target: int
    down_s: float
    gap_s: float


def schedule(rng: random.Random, kinds: tuple[str, ...], replicas: int, count: int) -> list[Fault]:
    """``count`` faults: the kinds in a new random order each round (so each comes as often as
    the others, give or take one), a random replica, down time and pause."""
    faults: list[Fault] = []
    while len(faults) < count:
        order = list(kinds)
        rng.shuffle(order)
        for kind in order[: count - len(faults)]:
            faults.append(
                Fault(
                    kind=kind,
                    target=rng.randrange(replicas),
                    down_s=round(rng.uniform(*DOWN_S[kind]), 3),
                    gap_s=round(rng.uniform(*GAP_S), 3),
                )
            )
    return faults


@dataclass
class Injected:
    """A fault as it happened: when it began and when its part answered again (run seconds)."""

    kind: str
    started_s: float
    mended_s: float = math.nan


def attribute(
    missing_due_s: list[float], injected: list[Injected], slot_s: float
) -> list[int | None]:
    """For each slot without a step (the time its readings were due), the index of the last
    fault begun before the slot ended, if it began at most :data:`ATTRIBUTION_SLOTS` slots
    before; else ``None``."""
    out: list[int | None] = []
    for due_s in missing_due_s:
        last = None
        for i, fault in enumerate(injected):
            if fault.started_s <= due_s + slot_s:
                last = i
        if last is not None and due_s - injected[last].started_s > ATTRIBUTION_SLOTS * slot_s:
            last = None
        out.append(last)
    return out


def longest_gap(heard_s: list[float], until_s: float) -> float:
    """The longest time without a command between 0 and ``until_s``, given the times they
    were heard (those before 0 count as at 0)."""
    times = [0.0, *sorted(max(0.0, t) for t in heard_s if t <= until_s), until_s]
    return max(b - a for a, b in itertools.pairwise(times))


@dataclass
class Tally:
    """What the ingesters and the command listener counted, shared across their threads."""

    acknowledged: set[tuple[str, int]] = field(default_factory=set)
    unacknowledged: int = 0
    published: dict[tuple[str, int], float] = field(default_factory=dict)
    statuses: Counter[int] = field(default_factory=Counter)
    without_retry_after: int = 0
    commands: Counter[tuple[str, str]] = field(default_factory=Counter)
    heard_s: defaultdict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    dropped: Counter[str] = field(default_factory=Counter)
    guard: threading.Lock = field(default_factory=threading.Lock)


class _Router:
    """``heatmpc router`` on one loopback port, killed and started again on it."""

    def __init__(self, folder: Path):
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.address = ("127.0.0.1", self.port)
        self.log = open(folder / "router.log", "ab")  # noqa: SIM115 - closed in stop()
        self.process = self._start()

    def _start(self) -> subprocess.Popen[bytes]:
        """Started, and listening; started again if it exits first (its port not yet free)."""
        args = [str(Path(sys.executable).parent / "heatmpc"), "router", "--listen", self.endpoint]
        deadline = time.monotonic() + RESTART_TIMEOUT_S
        while time.monotonic() < deadline:
            process = subprocess.Popen(args, stdout=self.log, stderr=self.log)
            while time.monotonic() < deadline and process.poll() is None:
                with contextlib.suppress(OSError), socket.create_connection(self.address):
                    return process
                time.sleep(0.05)
            if process.poll() is None:
                process.kill()
                process.wait(10)
            time.sleep(0.5)
        raise RuntimeError(f"the router did not listen on {self.endpoint} (router.log)")

    def kill(self) -> None:
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(10)

    def restart(self) -> None:
        self.process = self._start()

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            self.process.wait(10)
        self.log.close()


class _DataFolder:
    """``pg_ctl`` on a data folder the bench did not create (``--pg-data``), started again with
    the options of its last start (``postmaster.opts``, what ``pg_ctl restart`` reuses)."""

    def __init__(self, data: Path):
        bindir = find_bindir()
        if bindir is None:
            raise RuntimeError("--pg-data: PostgreSQL's pg_ctl is not installed")
        self.pg_ctl = str(bindir / "pg_ctl")
        self.data = data
        owner = data.owner()
        self._as = ["runuser", "-u", owner, "--"] if os.geteuid() == 0 and owner != "root" else []
        self.options = server_options((data / "postmaster.opts").read_text())

    def _run(self, *args: str) -> None:
        done = subprocess.run(
            [*self._as, self.pg_ctl, "-D", str(self.data), *args],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
        if done.returncode != 0:
            raise RuntimeError(f"pg_ctl {args[-1]} failed: {done.stderr.strip()}")

    def halt(self) -> None:
        self._run("-m", "fast", "-w", "stop")

    def start(self) -> None:
        options = ["-o", self.options] if self.options else []
        # A log file of its own: without one the server would hold pg_ctl's output open.
        self._run(*options, "-l", str(self.data / "heatmpc-chaos.log"), "-w", "start")


def server_options(opts: str) -> str:
    """The server's options from ``postmaster.opts`` (its command line), its ``-D`` left out."""
    words = shlex.split(opts)[1:]
    kept: list[str] = []
    skip = False
    for word in words:
        if skip:
            skip = False
        elif word == "-D":
            skip = True
        else:
            kept.append(shlex.quote(word))
    return " ".join(kept)


def _dropped(client: httpx.Client) -> Counter[str]:
    """The payloads a replica has dropped so far, by reason (its ``/metrics``)."""
    out: Counter[str] = Counter()
    with contextlib.suppress(httpx.HTTPError):
        text = client.get("/metrics", timeout=5).text
        for family in text_string_to_metric_families(text):
            if family.name == "heatmpc_payloads_dropped":
                for s in family.samples:
                    if s.name.endswith("_total"):
                        out[s.labels["reason"]] += int(s.value)
    return out


@dataclass
class Pace:
    """When slot ``k``'s readings are due (monotonic seconds): the slots from ``first`` to
    ``last``, one every ``slot_s`` from ``t0``; each house's reading at its own moment of the
    slot. ``last`` is ``None`` until the run's end is known (a fault may outlast the minutes)."""

    t0: float
    slot_s: float
    first: int
    last: int | None

    def slots(self) -> Iterator[int]:
        k = self.first
        while self.last is None or k <= self.last:
            yield k
            k += 1

    def due(self, k: int, i: int = 0, of: int = 1) -> float:
        return self.t0 + (k - self.first + SPREAD * i / of) * self.slot_s


SPREAD = 0.8
"""The part of a slot over which its readings are put, house after house."""


def _reading(house: str, k: int) -> tuple[int, dict[str, Any]]:
    time_s = START_S + 900 * k
    row = {"time": from_s(time_s).isoformat(), "t_in_c": 20.0 + 0.01 * (k % 50)}
    row |= {"t_out_c": -2.0, "ghi_wm2": 0.0, "q_heat_w": 1500.0}
    return time_s, row


def _rest_ingest(replicas: list[Replica], houses: list[str], pace: Pace, tally: Tally) -> None:
    """Each slot, each house's reading posted at its moment, retried on another replica
    until acknowledged or the next slot is due."""
    clients = [
        httpx.Client(base_url=f"http://127.0.0.1:{r.port}", timeout=REST_TIMEOUT_S)
        for r in replicas
    ]

    def post(k: int, i: int) -> None:
        house = houses[i]
        time_s, row = _reading(house, k)
        _sleep_until(pace.due(k, i, len(houses)))
        give_up = pace.due(k + 1)
        attempt = i
        while time.monotonic() < give_up:
            client = clients[attempt % len(clients)]
            attempt += 1
            try:
                answer = client.post(f"/api/v1/houses/{house}/samples", json={"samples": [row]})
            except httpx.TransportError:
                time.sleep(0.1)  # the client's pace of retries on a refused connection
                continue
            with tally.guard:
                if answer.status_code >= 500:
                    tally.statuses[answer.status_code] += 1
                    if answer.status_code == 503 and "Retry-After" not in answer.headers:
                        tally.without_retry_after += 1
                if answer.status_code == 200:
                    tally.acknowledged.add((house, time_s))
                    return
            time.sleep(0.1)
        with tally.guard:
            tally.unacknowledged += 1

    try:
        with ThreadPoolExecutor(4) as pool:
            for k in pace.slots():
                list(pool.map(lambda i, k=k: post(k, i), range(len(houses))))
    finally:
        for client in clients:
            client.close()


def _zenoh_ingest(session: Any, houses: list[str], pace: Pace, tally: Tally) -> None:
    """Each slot, each house's reading put on the bus at its moment (never acknowledged)."""
    import zenoh

    block = zenoh.CongestionControl.BLOCK
    for k in pace.slots():
        for i, house in enumerate(houses):
            _sleep_until(pace.due(k, i, len(houses)))
            time_s, row = _reading(house, k)
            payload = json.dumps({"house": house, "samples": [row]})
            session.put(f"heatmpc/{house}/measurements", payload, congestion_control=block)
            with tally.guard:
                tally.published[(house, time_s)] = time.monotonic() - pace.t0


def _ingest(
    replicas: list[Replica],
    session: Any,
    houses: tuple[list[str], list[str]],
    pace: Pace,
    tally: Tally,
) -> list[threading.Thread]:
    """The REST and the Zenoh ingester, started."""
    threads = [
        threading.Thread(target=_rest_ingest, args=(replicas, houses[0], pace, tally), daemon=True),
        threading.Thread(target=_zenoh_ingest, args=(session, houses[1], pace, tally), daemon=True),
    ]
    for thread in threads:
        thread.start()
    return threads


def _sleep_until(at: float) -> None:
    time.sleep(max(0.0, at - time.monotonic()))


def run_chaos(options: ChaosOptions) -> Record:
    """The whole run: start, ingest the slots while the faults come, count."""
    import zenoh

    from service.bus.zenoh_bus import make_config

    options.check()
    rng = random.Random(options.seed)
    slots = max(2, int(options.minutes * 60 / options.slot_s))  # after the warm-up slot 0
    ids = [f"house-{i:05d}" for i in range(options.houses)]
    halves = (ids[0::2], ids[1::2])  # over REST, on Zenoh
    tally = Tally()
    injected: list[Injected] = []
    folder = Path(tempfile.mkdtemp(prefix="heatmpc-chaos-"))
    try:
        with database(options.db, folder) as (db_url, cluster):
            control: Cluster | _DataFolder | None = cluster
            if control is None and options.pg_data is not None:
                control = _DataFolder(options.pg_data)
            kinds, _ = fault_kinds(control is not None)
            router = _Router(folder)
            replicas = [Replica(folder, 0, db_url, lease_s=STEP_LEASE_S, connect=router.endpoint)]
            engine = make_engine(db_url)
            session: Any = None
            try:
                wait_healthy(replicas[0].client)  # the first migrates the database
                replicas += [
                    Replica(folder, i, db_url, lease_s=STEP_LEASE_S, connect=router.endpoint)
                    for i in range(1, options.replicas)
                ]
                for replica in replicas:
                    wait_healthy(replica.client)
                register(replicas, ids)
                history(engine, ids, 2 * slots + FORECAST_SPARE_SLOTS)
                session = zenoh.open(make_config("client", connect=[router.endpoint]))
                t0 = time.monotonic()

                def heard(sample: Any) -> None:
                    doc = json.loads(sample.payload.to_bytes())
                    with tally.guard:
                        tally.commands[(doc["house"], doc["slot"])] += 1
                        tally.heard_s[doc["house"]].append(time.monotonic() - t0)

                session.declare_subscriber("heatmpc/*/command", heard)
                probe = session.declare_publisher(f"heatmpc/{ids[1]}/measurements")
                time.sleep(1.0)  # the subscriptions reach the replicas through the router
                # Slot 0 is cold (each house's MPC built, its state estimated from the week):
                # a warm-up, ingested and stepped before the run's clock starts.
                warm = Pace(time.monotonic(), WARM_UP_S, first=0, last=0)
                for thread in _ingest(replicas, session, halves, warm, tally):
                    thread.join()
                _settle(engine, ids, 1)
                t0 = time.monotonic()
                pace = Pace(t0, options.slot_s, first=1, last=None)
                ingesters = _ingest(replicas, session, halves, pace, tally)
                end = pace.due(slots + 1)
                _sleep_until(pace.due(2))
                most = max(len(kinds), int((end - time.monotonic()) / GAP_S[0]) + 1)
                faults = iter(schedule(rng, kinds, len(replicas), most))
                # Every kind at least once, however short the run: the slots go on meanwhile.
                while time.monotonic() < end - options.slot_s or len(injected) < len(kinds):
                    fault = next(faults)
                    record = Injected(fault.kind, time.monotonic() - t0)
                    injected.append(record)
                    _inject(fault, replicas, router, control, tally, probe)
                    record.mended_s = time.monotonic() - t0
                    _sleep_until(min(end, time.monotonic() + fault.gap_s))
                slots = max(slots, 2 + int((time.monotonic() - t0) / options.slot_s))
                pace.last = slots
                for thread in ingesters:
                    thread.join()
                _settle(engine, ids, slots + 1)
                for replica in replicas:
                    tally.dropped.update(_dropped(replica.client))
                counted = _count(engine, ids, slots)
            finally:
                if session is not None:
                    session.close()
                for replica in replicas:
                    replica.stop()
                router.stop()
                engine.dispose()
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return _record(options, kinds, slots, tally, injected, counted, ids)


def _inject(
    fault: Fault,
    replicas: list[Replica],
    router: _Router,
    control: Cluster | _DataFolder | None,
    tally: Tally,
    probe: Any,
) -> None:
    """Do the fault, wait its down time, mend it, and wait until the part answers again
    (``probe``: a publisher on a house's readings, matched while a replica hears them)."""
    if fault.kind == "replica_kill":
        victim = replicas[fault.target]
        tally.dropped.update(_dropped(victim.client))  # its counters die with it
        victim.kill()
        time.sleep(fault.down_s)
        victim.restart()
        _wait_up(victim)
    elif fault.kind == "database_restart":
        assert control is not None
        control.halt()
        time.sleep(fault.down_s)
        control.start()
    else:
        router.kill()
        time.sleep(fault.down_s)
        router.restart()
        # Mended once the ingester's readings reach a replica again, not when the router
        # listens: the sessions reconnect with back-offs of their own.
        deadline = time.monotonic() + RESTART_TIMEOUT_S
        while not probe.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.1)


def _wait_up(replica: Replica) -> None:
    """Until the restarted replica answers ``/health``; if it cannot, why, from its log."""
    deadline = time.monotonic() + RESTART_TIMEOUT_S
    while time.monotonic() < deadline and replica.alive:
        with contextlib.suppress(httpx.TransportError):
            if replica.client.get("/health", timeout=5).status_code == 200:
                return
        time.sleep(0.2)
    tail = replica.log_path.read_text(errors="replace").splitlines()[-20:]
    state = "running" if replica.alive else f"exited with {replica.process.returncode}"
    raise RuntimeError(f"a restarted replica did not answer ({state}):\n" + "\n".join(tail))


def _settle(engine: Any, ids: list[str], slots: int) -> None:
    """Until every house-slot has its step, or nothing more is stepped for two leases."""
    want = len(ids) * slots
    last, since = -1, time.monotonic()
    while time.monotonic() - since < 2 * STEP_LEASE_S:
        with engine.connect() as connection:
            steps = int(
                connection.scalar(
                    select(func.count())
                    .select_from(ControlStep)
                    .where(ControlStep.slot_s >= START_S)
                )
                or 0
            )
        if steps >= want:
            return
        if steps != last:
            last, since = steps, time.monotonic()
        time.sleep(0.5)


def _count(engine: Any, ids: list[str], slots: int) -> dict[str, Any]:
    """The stored samples and steps of the run, read back from the database."""
    with engine.connect() as connection:
        samples = {
            (h, int(t))
            for h, t in connection.execute(
                select(Sample.house_id, Sample.time_s).where(Sample.time_s >= START_S)
            )
        }
        steps = Counter(
            (h, int(s))
            for h, s in connection.execute(
                select(ControlStep.house_id, ControlStep.slot_s).where(
                    ControlStep.slot_s >= START_S
                )
            )
        )
    missing = [
        (h, k) for k in range(1, slots + 1) for h in ids if (h, START_S + 900 * k) not in steps
    ]
    cold = sum(1 for h in ids if (h, START_S) not in steps)
    doubled = sum(n - 1 for n in steps.values())
    return {"samples": samples, "double_steps": doubled, "missing": missing, "cold": cold}


def _record(
    options: ChaosOptions,
    kinds: tuple[str, ...],
    slots: int,
    tally: Tally,
    injected: list[Injected],
    counted: dict[str, Any],
    ids: list[str],
) -> Record:
    stored: set[tuple[str, int]] = counted["samples"]
    acknowledged = tally.acknowledged
    published = tally.published
    bus_stored = sum(1 for key in published if key in stored)
    bus_dropped = sum(tally.dropped.values())
    # Bus readings put while the database was away (and nothing else was down).
    db_windows = [(f.started_s, f.mended_s) for f in injected if f.kind == "database_restart"]
    while_db_down = [
        key for key, at in published.items() if any(a <= at <= b for a, b in db_windows)
    ]
    unstored_reasons = {r: n for r, n in tally.dropped.items() if "database unavailable" in r}
    unstored: Counter[str] = Counter()
    for key, at in published.items():
        if key not in stored:
            during = [f.kind for f in injected if f.started_s <= at <= f.mended_s + STEP_LEASE_S]
            unstored[during[-1] if during else "none"] += 1
    missing: list[tuple[str, int]] = counted["missing"]
    owners = attribute([(k - 1) * options.slot_s for _, k in missing], injected, options.slot_s)
    by_kind: Counter[str] = Counter()
    per_fault: dict[int, Counter[str]] = defaultdict(Counter)
    for (house, _), owner in zip(missing, owners, strict=True):
        by_kind[injected[owner].kind if owner is not None else "none"] += 1
        if owner is not None:
            per_fault[owner][house] += 1
    most: dict[str, int] = dict.fromkeys(kinds, 0)
    for owner, houses in per_fault.items():
        kind = injected[owner].kind
        most[kind] = max(most[kind], max(houses.values()))
    faults = Counter(f.kind for f in injected)
    run_s = slots * options.slot_s
    gaps = {h: longest_gap(tally.heard_s.get(h, []), run_s) for h in ids}
    worst = max(gaps, key=lambda h: gaps[h]) if gaps else None
    result: Record = {
        "bench": "chaos",
        "houses": options.houses,
        "replicas": options.replicas,
        "minutes": options.minutes,
        "seed": options.seed,
        "slots": slots,
        "slot_s": options.slot_s,
        "step_lease_s": STEP_LEASE_S,
        "faults": {kind: faults[kind] for kind in kinds},
        "faults_total": sum(faults.values()),
        "faults_skipped": fault_kinds("database_restart" in kinds)[1],
        "acknowledged": len(acknowledged),
        "stored": len(acknowledged & stored),
        "acknowledged_lost": len(acknowledged - stored),
        "rest_unacknowledged": tally.unacknowledged,
        "bus": {
            "published": len(published),
            "stored": bus_stored,
            "dropped_counted": bus_dropped,
            "dropped_by_reason": dict(tally.dropped),
            "unaccounted": max(0, len(published) - bus_stored - bus_dropped),
            "unstored_by_fault": {kind: unstored[kind] for kind in [*kinds, "none"]},
        },
        "bus_while_database_down": {
            "published": len(while_db_down),
            "stored": sum(1 for key in while_db_down if key in stored),
            "dropped_counted": sum(unstored_reasons.values()),
        },
        "double_steps": counted["double_steps"],
        "commands_twice": sum(n - 1 for n in tally.commands.values() if n > 1),
        "warm_up_slot_missed": counted["cold"],
        "slots_missed": len(missing),
        "slots_missed_by_fault": {kind: by_kind[kind] for kind in [*kinds, "none"]},
        "slots_missed_per_fault": {
            kind: round(by_kind[kind] / faults[kind], 3) if faults[kind] else 0.0 for kind in kinds
        },
        "most_slots_a_house_missed_in_one_fault": most,
        "http_5xx": {str(code): n for code, n in sorted(tally.statuses.items())},
        "http_503_without_retry_after": tally.without_retry_after,
        "longest_without_command_s": round(gaps[worst], 1) if worst else None,
        "longest_without_command_slots": round(gaps[worst] / options.slot_s, 1) if worst else None,
        "longest_without_command_house": worst,
        "missed_by_slot": dict(sorted(Counter(k for _, k in missing).items())),
        "timeline_s": [[f.kind, round(f.started_s, 1), round(f.mended_s, 1)] for f in injected],
    }
    result["bars"] = {
        "faults_at_least_100": result["faults_total"] >= 100,
        "no_acknowledged_sample_lost": result["acknowledged_lost"] == 0,
        "no_double_step": result["double_steps"] == 0 and result["commands_twice"] == 0,
        "at_most_one_missed_slot_per_replica_kill": most.get("replica_kill", 0) <= 1,
        "no_500": tally.statuses.get(500, 0) == 0,
    }
    return result


def bench_chaos(runs: int, options: ChaosOptions | None = None) -> Iterator[Record]:
    """Faults injected into a fleet while it ingests: replicas, PostgreSQL, the router."""
    yield run_chaos(options or ChaosOptions())


BENCHES = {"chaos": bench_chaos}
