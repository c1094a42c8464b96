"""Re-identification jobs: persisted, run in a process pool, never on the event loop.

A job is a row first (``queued``), so that it survives a restart. Replicas
on one database share the queue: each claims a job with ``SELECT … FOR
UPDATE SKIP LOCKED`` and holds it by a lease (``JOB_LEASE_S``) that it renews
while the job runs. A job whose lease ran out (its replica died) is queued
again by whichever replica looks next; one replica on its own SQLite file
queues every ``running`` job again at start-up, since only it could have
left them. A result is recorded only under the claim that still holds the
job (the replica and the attempt), so a job is done once. ``workers`` jobs
run at once, each in its own process of the pool. The worker process
receives plain data (the parameter set and the training series) and
returns plain data; the result becomes a new parameter-set
version, ``accepted`` (and active from the next control step) or
``rejected`` with its reason. Either way the house's ErrorS window
restarts (see :mod:`service.core.adaptation`). A worker exits as soon as
the service that started it is gone, SIGKILLed or not
(:func:`exit_with_parent`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
import multiprocessing.connection
import os
import socket
import threading
import uuid
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from service.control import houses
from service.control.clock import Clock, WallClock
from service.control.data import comfort_schedule, series_from_rows
from service.control.membership import namespace_key
from service.core.adaptation import AdaptationSettings, MPCCheck, Strategy, reidentify
from service.core.controller import refit_seed
from service.core.mpc import MPCSettings
from service.core.series import Series
from service.io.params_json import params_from_dict, params_to_dict
from service.observability.logs import log_job
from service.observability.metrics import JobOutcome, record_job, record_version
from service.store import repo
from service.store.db import unavailable_cause
from service.store.models import House, Job

log = logging.getLogger(__name__)

# A running job's claim, renewed every third of it: a replica that dies leaves its
# jobs to the others within this time.
JOB_LEASE_S = 30
# How long an idle worker sleeps before it looks at the queue again (unless woken).
IDLE_POLL_S = 5.0
# A worker's exit status when it finds its service gone.
ORPHAN_EXIT = 70


def replica_id() -> str:
    """This process among the replicas: host, process id and a tag (≤ 64 characters): the
    pid namespace's key (:func:`~service.control.membership.namespace_key`), then random."""
    return f"{socket.gethostname()[:40]}:{os.getpid()}:{namespace_key()}{uuid.uuid4().hex[:4]}"


@dataclass(frozen=True)
class Claim:
    """A job as this replica claimed it: the attempt tells this claim from a later one."""

    job_id: int
    attempt: int


def exit_with_parent() -> None:
    """In a worker process, its initializer: a thread that ends the process once the parent
    is gone.

    The thread waits on the parent's sentinel that multiprocessing's spawn already
    keeps: the read end of a pipe whose only write end the parent holds, so it reads
    end-of-file when the parent exits, however it dies (SIGKILL, OOM), and at once if
    it died before this ran. Nothing polls; unlike ``PR_SET_PDEATHSIG`` it is not tied to
    the parent's thread that spawned the worker, nor to Linux.
    """
    parent = multiprocessing.parent_process()
    if parent is None:  # not started by multiprocessing: nothing to watch
        return
    sentinel = parent.sentinel

    def watch() -> None:
        multiprocessing.connection.wait([sentinel])
        os._exit(ORPHAN_EXIT)  # a fit in progress is lost with its service: its job is requeued

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def run_reidentification(payload: dict[str, Any]) -> dict[str, Any]:
    """In a worker process: fit and judge a candidate; plain data in and out."""
    params, _ = params_from_dict(payload["params"])
    series = Series(**{k: np.asarray(v) for k, v in payload["series"].items()})
    strategy: Strategy = "partial" if payload["strategy"] == "partial" else "full"
    settings = AdaptationSettings(strategy=strategy, window=payload["window"])
    house = payload["check"]  # the MPC of the house's steps, its clock and band
    check = MPCCheck(
        settings=MPCSettings(horizon=house["horizon_slots"], q_max_w=house["q_max_w"]),
        time_zone=house["time_zone"],
        schedule=comfort_schedule(house["comfort"]),
    )
    outcome = reidentify(settings, params, series, seed=payload["seed"], check=check)
    candidate = outcome.candidate
    return {
        "accepted": outcome.verdict.accepted,
        "reason": outcome.verdict.reason,
        "params": params_to_dict(candidate.params) if candidate else None,
        "fit": candidate.fit.as_dict() if candidate else None,
    }


class JobRunner:
    """Runs up to ``workers`` queued jobs at once; a result is written under the house's lock.

    ``house_lock`` is the control service's per-house lock, so that a result
    never lands in the middle of a control step of the same house here; the
    house's row is locked as well (PostgreSQL), for the other replicas.
    """

    def __init__(
        self,
        sessions: sessionmaker[Session],
        workers: int = 1,
        house_lock: Callable[[str], asyncio.Lock] | None = None,
        lease_s: int = JOB_LEASE_S,
        clock: Clock | None = None,
    ):
        self.sessions = sessions
        self.clock: Clock = WallClock() if clock is None else clock
        self.workers = workers
        self.lease_s = lease_s
        self.pool = self._new_pool()
        self.house_lock = house_lock
        self._wake = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.replica = replica_id()
        self.finished = 0
        self.failures = 0
        self._database_down: str | None = None  # why the queue cannot be read, while it cannot
        self._fits: set[Future[dict[str, Any]]] = set()  # the fits running in the pool

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=exit_with_parent,
        )

    def wake(self) -> None:
        """Safe from any thread: the runner looks at the queue now."""
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._wake.set)

    def requeue_interrupted(self) -> int:
        """At start-up: jobs that a stopped service left ``running`` go back to the queue.

        On SQLite every running job (this is the only replica); on a shared
        database only those whose lease ran out: the others run elsewhere.
        """
        with self.sessions.begin() as db:
            alone = db.get_bind().dialect.name == "sqlite"
            return repo.requeue_jobs(db, None if alone else self._now_s())

    async def run(self) -> None:
        """Forever, ``workers`` at once: claim, run, record."""
        self._loop = asyncio.get_running_loop()
        await asyncio.gather(*(self._work() for _ in range(self.workers)))

    async def _work(self) -> None:
        """One worker: claim, run, record. A failure ends the job, never the worker."""
        while True:
            claim = None
            try:
                claim = await asyncio.to_thread(self._claim)
                if self._database_down is not None:
                    log.warning("jobs: the database answers again; the queue runs")
                    self._database_down = None
                if claim is None:
                    self._wake.clear()
                    await self._idle()
                    continue
                await self._run_one(claim)
            except asyncio.CancelledError:
                raise
            except Exception as err:
                cause = unavailable_cause(err)
                if claim is None and cause is not None:  # the queue could not be read
                    if self._database_down is None:  # once an outage, not every second
                        log.error("jobs: the database is unavailable: %s; the queue waits", cause)
                    self._database_down = cause
                    await asyncio.sleep(1.0)
                    continue
                self.failures += 1
                log.exception("job %s could not be run or recorded", claim and claim.job_id)
                if claim is not None:
                    with contextlib.suppress(Exception):
                        await asyncio.to_thread(self._fail, claim, f"{type(err).__name__}: {err}")
                await self.clock.sleep(1.0)

    async def _idle(self) -> None:
        """Until woken (a step queued a job) or :data:`IDLE_POLL_S` on (another replica's)."""
        woken = asyncio.create_task(self._wake.wait())
        polled = asyncio.create_task(self.clock.sleep(IDLE_POLL_S))
        try:
            await asyncio.wait({woken, polled}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            woken.cancel()
            polled.cancel()

    async def _run_one(self, claim: Claim) -> None:
        payload = await asyncio.to_thread(self._payload, claim.job_id)
        pool = self.pool
        renewal = asyncio.create_task(self._keep_lease(claim))
        try:
            fit = pool.submit(run_reidentification, payload)
            self._fits.add(fit)
            fit.add_done_callback(self._fits.discard)
            result = await asyncio.wrap_future(fit)
        except BrokenProcessPool as err:  # a worker died: a new pool for the next jobs
            if self.pool is pool:  # once, whichever of the jobs in it noticed first
                pool.shutdown(wait=False, cancel_futures=True)
                self.pool = self._new_pool()
            await asyncio.to_thread(self._fail, claim, f"the worker process died: {err}")
            return
        except Exception as err:  # the fit itself failed: the job says why
            log.exception("job %s failed", claim.job_id)
            await asyncio.to_thread(self._fail, claim, f"{type(err).__name__}: {err}")
            return
        finally:
            renewal.cancel()
        lock = self.house_lock(payload["house"]) if self.house_lock else contextlib.nullcontext()
        async with lock:
            outcome = await asyncio.to_thread(self._finish, claim, result, payload["parent"])
        if outcome is not None:
            self.finished += 1
            _report(payload["house"], claim.job_id, *outcome)

    async def _keep_lease(self, claim: Claim) -> None:
        """While the job runs: renew its lease every third of it (a lost lease is logged once)."""
        while True:
            await self.clock.sleep(self.lease_s / 3)
            if not await asyncio.to_thread(self._renew, claim):
                log.warning("job %s: its lease ran out and passed on", claim.job_id)
                return

    def _renew(self, claim: Claim) -> bool:
        with self.sessions.begin() as db:
            until_s = self._now_s() + self.lease_s
            return repo.renew_job_lease(db, claim.job_id, self.replica, claim.attempt, until_s)

    def _claim(self) -> Claim | None:
        """Queue again the jobs of replicas that died, then claim the oldest queued job."""
        with self.sessions.begin() as db:
            requeued = repo.requeue_jobs(db, self._now_s())
            if requeued:
                log.info("re-queued %d job(s) whose lease ran out", requeued)
        with self.sessions.begin() as db:
            job = repo.next_queued_job(db)
            if job is None:
                return None
            repo.claim_job(db, job, self.replica, self._now_s(), self.lease_s)
            return Claim(job.id, job.attempts)

    def _now_s(self) -> int:
        return int(self.clock.now())

    def _payload(self, job_id: int) -> dict[str, Any]:
        with self.sessions() as db:
            job = db.get(Job, job_id)
            assert job is not None
            house = db.get(House, job.house_id)
            assert house is not None
            assert house.active_version is not None
            active = repo.parameter_set(db, house.id, house.active_version)
            assert active is not None
            rows = repo.samples_between(db, house.id, job.training_start_s, job.training_end_s)
            steps = repo.steps_between(db, house.id, job.training_start_s, job.training_end_s)
            series = series_from_rows(house, rows, steps, job.training_start_s, job.training_end_s)
            return {
                "house": house.id,
                "params": active.params,
                "parent": house.active_version,
                "strategy": job.strategy,
                "window": house.error_window,  # what a candidate is judged on
                "check": {
                    "horizon_slots": house.horizon_slots,
                    "q_max_w": house.q_max_w,
                    "time_zone": house.time_zone,
                    "comfort": house.comfort,
                },
                "seed": refit_seed(repo.jobs_before(db, house.id, job.id, trigger=job.trigger)),
                "series": {
                    "time_s": series.time_s.tolist(),
                    "t_in_c": series.t_in_c.tolist(),
                    "t_out_c": series.t_out_c.tolist(),
                    "ghi_wm2": series.ghi_wm2.tolist(),
                    "q_heat_w": series.q_heat_w.tolist(),
                    "q_int_w": series.q_int_w.tolist(),
                },
            }

    def _finish(
        self, claim: Claim, result: dict[str, Any], parent: int
    ) -> tuple[JobOutcome, str] | None:
        """Record the result if the claim still holds: the outcome and why; ``None`` (and
        nothing written) if not."""
        with self.sessions.begin() as db:
            job = repo.owned_job(db, claim.job_id, self.replica, claim.attempt)
            if job is None:
                log.warning("job %s: claimed anew since; this result is dropped", claim.job_id)
                return None
            house = db.get(House, job.house_id, with_for_update=True)
            assert house is not None
            job.finished_s = repo.now_s()
            houses.restart_error_window(db, house)
            if result["params"] is None:
                job.status = "done"
                job.error = result["reason"]
                return "no_candidate", job.error
            accepted = bool(result["accepted"])
            reason = result["reason"]
            if accepted and house.active_version != parent:
                accepted = False
                reason = (
                    f"superseded: version {house.active_version} was activated while the job "
                    f"judged against version {parent} ({reason})"
                )
            row = houses.add_parameter_set(
                db,
                house,
                params=result["params"],
                status="accepted" if accepted else "rejected",
                parent_version=parent,
                trigger=job.trigger,
                reason=reason,
                training_start_s=job.training_start_s,
                training_end_s=job.training_end_s,
                fit=result["fit"],
            )
            if accepted:
                houses.adopt_identified(db, house, row.version)
            job.status = "done"
            job.result_version = row.version
            return ("accepted" if accepted else "rejected"), reason

    def _fail(self, claim: Claim, error: str) -> None:
        with self.sessions.begin() as db:
            job = repo.owned_job(db, claim.job_id, self.replica, claim.attempt)
            if job is None:
                return  # re-queued for another replica, whose outcome counts
            job.status = "failed"
            job.error = error
            job.finished_s = repo.now_s()
            house_id = job.house_id
            house = db.get(House, house_id)
            if house is not None:
                houses.restart_error_window(db, house)
        _report(house_id, claim.job_id, "failed", error)

    def close(self) -> None:
        """Stop the pool. Idle, its workers are waited for, so that they release their
        semaphores; a fit still running is not (its job is queued again)."""
        self.pool.shutdown(wait=not self._fits, cancel_futures=True)


def _report(house_id: str, job_id: int, outcome: JobOutcome, reason: str) -> None:
    """Once the job's end is committed: its metrics and its log line."""
    record_job(outcome)
    if outcome in ("accepted", "rejected"):
        record_version(outcome == "accepted")
    log_job(house_id, job_id, outcome, reason)
