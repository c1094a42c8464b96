"""Re-identification jobs: persisted, run in a process pool, never on the event loop.

A job is a row first (``queued``), so that it survives a restart: at
start-up a job found ``running`` was interrupted and is queued again. The
worker process receives plain data (the parameter set and the training
series) and returns plain data; the result becomes a new parameter-set
version, ``accepted`` (and active from the next control step) or
``rejected`` with its reason. Either way the house's ErrorS window
restarts (see :mod:`service.core.adaptation`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from service.control import houses
from service.control.data import series_from_rows
from service.core.adaptation import AdaptationSettings, Strategy, reidentify
from service.core.series import Series
from service.io.params_json import params_from_dict, params_to_dict
from service.store import repo
from service.store.models import House, Job

log = logging.getLogger(__name__)


def run_reidentification(payload: dict[str, Any]) -> dict[str, Any]:
    """In a worker process: fit and judge a candidate; plain data in and out."""
    params, _ = params_from_dict(payload["params"])
    series = Series(**{k: np.asarray(v) for k, v in payload["series"].items()})
    strategy: Strategy = "partial" if payload["strategy"] == "partial" else "full"
    outcome = reidentify(
        AdaptationSettings(strategy=strategy), params, series, seed=payload["seed"]
    )
    candidate = outcome.candidate
    return {
        "accepted": outcome.verdict.accepted,
        "reason": outcome.verdict.reason,
        "params": params_to_dict(candidate.params) if candidate else None,
        "fit": candidate.fit.as_dict() if candidate else None,
    }


class JobRunner:
    """Runs queued jobs one after another; a job's result is written under the house's lock.

    ``house_lock`` is the control service's per-house lock, so that a result
    never lands in the middle of a control step of the same house.
    """

    def __init__(
        self,
        sessions: sessionmaker[Session],
        workers: int = 1,
        house_lock: Callable[[str], asyncio.Lock] | None = None,
    ):
        self.sessions = sessions
        self.workers = workers
        self.pool = self._new_pool()
        self.house_lock = house_lock
        self._wake = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.finished = 0
        self.failures = 0

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"))

    def wake(self) -> None:
        """Safe from any thread: the runner looks at the queue now."""
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._wake.set)

    def requeue_interrupted(self) -> int:
        """Jobs left ``running`` by a stopped service go back to the queue."""
        with self.sessions.begin() as db:
            jobs = list(db.query(Job).filter(Job.status == "running"))
            for job in jobs:
                job.status = "queued"
                job.started_s = None
            return len(jobs)

    async def run(self) -> None:
        """Forever: claim, run, record. A failure ends the job, never the runner."""
        self._loop = asyncio.get_running_loop()
        while True:
            job_id = None
            try:
                job_id = await asyncio.to_thread(self._claim)
                if job_id is None:
                    self._wake.clear()
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(self._wake.wait(), timeout=5.0)
                    continue
                await self._run_one(job_id)
            except asyncio.CancelledError:
                raise
            except Exception as err:
                self.failures += 1
                log.exception("job %s could not be run or recorded", job_id)
                if job_id is not None:
                    with contextlib.suppress(Exception):
                        await asyncio.to_thread(self._fail, job_id, f"{type(err).__name__}: {err}")
                await asyncio.sleep(1.0)

    async def _run_one(self, job_id: int) -> None:
        payload = await asyncio.to_thread(self._payload, job_id)
        try:
            loop = asyncio.get_running_loop()
            result = await loop.run_in_executor(self.pool, run_reidentification, payload)
        except BrokenProcessPool as err:  # a worker died: a new pool for the next job
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = self._new_pool()
            await asyncio.to_thread(self._fail, job_id, f"the worker process died: {err}")
            return
        except Exception as err:  # the fit itself failed: the job says why
            log.exception("job %s failed", job_id)
            await asyncio.to_thread(self._fail, job_id, f"{type(err).__name__}: {err}")
            return
        lock = self.house_lock(payload["house"]) if self.house_lock else contextlib.nullcontext()
        async with lock:
            await asyncio.to_thread(self._finish, job_id, result, payload["parent"])
        self.finished += 1

    def _claim(self) -> int | None:
        with self.sessions.begin() as db:
            job = repo.next_queued_job(db)
            if job is None:
                return None
            job.status = "running"
            job.started_s = repo.now_s()
            job.attempts += 1
            return job.id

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
                "seed": job.id,
                "series": {
                    "time_s": series.time_s.tolist(),
                    "t_in_c": series.t_in_c.tolist(),
                    "t_out_c": series.t_out_c.tolist(),
                    "ghi_wm2": series.ghi_wm2.tolist(),
                    "q_heat_w": series.q_heat_w.tolist(),
                    "q_int_w": series.q_int_w.tolist(),
                },
            }

    def _finish(self, job_id: int, result: dict[str, Any], parent: int) -> None:
        with self.sessions.begin() as db:
            job = db.get(Job, job_id)
            assert job is not None
            house = db.get(House, job.house_id)
            assert house is not None
            job.finished_s = repo.now_s()
            houses.restart_error_window(db, house)
            if result["params"] is None:
                job.status = "done"
                job.error = result["reason"]
                return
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

    def _fail(self, job_id: int, error: str) -> None:
        with self.sessions.begin() as db:
            job = db.get(Job, job_id)
            assert job is not None
            job.status = "failed"
            job.error = error
            job.finished_s = repo.now_s()
            house = db.get(House, job.house_id)
            if house is not None:
                houses.restart_error_window(db, house)

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
