"""The control step of each house, under the wall or the simulated clock.

A control step for slot k, in one transaction::

    state x[k|k−1] (carried from the last step through any slots since)
    → take in y[k] → ErrorS → plan (MPC) → persist the step → (commit)
    → publish command and plan → ask for a re-identification if the rule says so

One step at a time per house (an asyncio lock), never two for a slot (the
step's primary key), the command published only once the step is on disk.
A restart resumes from the stored steps: the state is carried from the last
step through the samples recorded since, so nothing is skipped or doubled.
The numerical work runs in a worker thread, off the event loop.

Clocks. ``sim``: a step runs as soon as the sample of its slot arrives,
with an indoor reading or without (a batch of history steps only its
newest slot; the older ones inform the state). ``wall``: a scheduler fires
at every slot boundary and runs each house's step when its sample arrives,
or after ``grace_s`` without it. Without a believed indoor reading the
predictor runs open loop and the plan says why (see
:mod:`service.control.readings`); past ``sensor_silent_limit_s`` the step
commands the safe fallback power.
Nothing else knows which clock runs.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections import defaultdict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from service.control.data import comfort_schedule, gains_profile, series_from_rows
from service.control.readings import (
    MISSING,
    OK,
    SENSOR_LIMIT,
    Recent,
    SensorRules,
    judge_reading,
    silent_slots,
)
from service.core.adaptation import (
    AdaptationSettings,
    ErrorMode,
    Monitor,
    StepRecord,
    Strategy,
    wants_update,
)
from service.core.comfort import Override as CoreOverride
from service.core.horizon import Forecast, build_inputs
from service.core.identify import IdentificationError, estimate_te0
from service.core.kalman import SeriesFilter, correct, predict
from service.core.model import DiscreteModel, Params3R2C
from service.core.mpc import MPC, SAFE_COMMAND, MPCSettings, fallback_power_w
from service.io.params_json import params_from_dict
from service.schemas import CommandMessage, from_s
from service.settings import Settings
from service.store import repo
from service.store.models import ControlStep, House, Job

log = logging.getLogger(__name__)

SLOT_S = 900
DAY_S = 86400
NO_MEASUREMENT = "no_measurement"


@dataclass(frozen=True, slots=True)
class StepResult:
    house_id: str
    slot_s: int
    command: CommandMessage | None
    plan: dict[str, Any] | None
    job_id: int | None


Publisher = Callable[[StepResult], Awaitable[None]]


class ControlService:
    def __init__(
        self,
        sessions: sessionmaker[Session],
        settings: Settings,
        publish: Publisher | None = None,
        job_queued: Callable[[], None] | None = None,
    ):
        self.sessions = sessions
        self.settings = settings
        self.publish = publish
        self.job_queued = job_queued
        self._locks: defaultdict[str, asyncio.Lock] = defaultdict(asyncio.Lock)
        self._mpc: dict[tuple[str, int], MPC] = {}
        self._mpc_guard = threading.Lock()  # steps of different houses run in parallel threads
        self._waiting: dict[str, int] = {}  # wall clock: house → slot awaiting its sample
        self.rules = SensorRules(
            spike_k=settings.sensor_spike_k,
            silent_limit_slots=round(settings.sensor_silent_limit_s / SLOT_S),
        )
        self.failures = 0

    # --- triggers ---------------------------------------------------------

    def lock(self, house_id: str) -> asyncio.Lock:
        """The house's lock: its steps, and the recording of its job results, one at a time."""
        return self._locks[house_id]

    async def samples_arrived(self, house_id: str, newest_s: int) -> None:
        """Called after a batch of samples is committed; never raises."""
        try:
            if self.settings.clock == "sim":
                await self.run_newest(house_id)
            elif self._waiting.get(house_id) == newest_s and await asyncio.to_thread(
                self._has_reading, house_id, newest_s
            ):
                await self.step(house_id, newest_s)
        except Exception:
            self.failures += 1
            log.exception("control of %s after new samples failed", house_id)

    async def run_newest(self, house_id: str) -> StepResult | None:
        """Step the newest measured slot not yet stepped (sim clock)."""
        async with self._locks[house_id]:
            slot = await asyncio.to_thread(self._newest_pending, house_id)
            if slot is None:
                return None
            return await self._step_locked(house_id, slot)

    async def step(self, house_id: str, slot_s: int) -> StepResult | None:
        async with self._locks[house_id]:
            return await self._step_locked(house_id, slot_s)

    async def _step_locked(self, house_id: str, slot_s: int) -> StepResult | None:
        self._waiting.pop(house_id, None)
        try:
            result = await asyncio.to_thread(self._step, house_id, slot_s)
        except Exception:
            self.failures += 1
            log.exception("control step of %s at %s failed", house_id, from_s(slot_s))
            return None
        if result is not None and self.publish is not None:
            try:
                await self.publish(result)
            except Exception:  # the step is stored; the bus will carry the next one
                self.failures += 1
                log.exception("publishing the step of %s at %s failed", house_id, from_s(slot_s))
        if result is not None and result.job_id is not None and self.job_queued is not None:
            self.job_queued()
        return result

    async def wall_clock(self) -> None:
        """Fire every slot boundary: each house's step on its sample or after the grace."""
        while True:
            now = time.time()
            boundary = int(now // SLOT_S + 1) * SLOT_S
            await asyncio.sleep(boundary - now)
            try:
                houses = await asyncio.to_thread(self._house_ids)
                for house_id in houses:
                    self._waiting[house_id] = boundary
                    if await asyncio.to_thread(self._has_reading, house_id, boundary):
                        await self.step(house_id, boundary)
                await asyncio.sleep(self.settings.grace_s)
                for house_id, slot in list(self._waiting.items()):
                    if slot == boundary:
                        await self.step(house_id, boundary)
            except asyncio.CancelledError:
                raise
            except Exception:
                self.failures += 1
                log.exception("the slot at %s failed", from_s(boundary))

    # --- the step, in a worker thread -------------------------------------

    def _house_ids(self) -> list[str]:
        with self.sessions() as db:
            return [h.id for h in repo.houses(db)]

    def _has_reading(self, house_id: str, slot_s: int) -> bool:
        """Wall clock: the slot's indoor reading is in (weather alone waits for the grace)."""
        with self.sessions() as db:
            rows = repo.samples_between(db, house_id, slot_s, slot_s + SLOT_S)
            return bool(rows and rows[0].t_in_c is not None)

    def _newest_pending(self, house_id: str) -> int | None:
        with self.sessions() as db:
            last = repo.last_step(db, house_id)
            slots = repo.pending_slots(db, house_id, last.slot_s if last else 0)
            return slots[-1] if slots else None

    def mpc_for(self, house: House, version: int, params: Params3R2C) -> MPC:
        key = (house.id, version)
        with self._mpc_guard:
            mpc = self._mpc.get(key)
        if mpc is None or mpc.settings.q_max_w != house.q_max_w:
            settings = MPCSettings(
                q_max_w=house.q_max_w, time_limit_s=self.settings.mpc_time_limit_s
            )
            mpc = MPC(params, settings, version=str(version))
            with self._mpc_guard:
                for stale in [k for k in self._mpc if k[0] == house.id]:
                    del self._mpc[stale]
                self._mpc[key] = mpc
        return mpc

    def _step(self, house_id: str, slot_s: int) -> StepResult | None:
        with self.sessions.begin() as db:
            house = db.get(House, house_id)
            if house is None or house.active_version is None:
                return None
            if db.get(ControlStep, (house_id, slot_s)) is not None:
                return None  # never two steps for a slot
            version = house.active_version
            stored = repo.parameter_set(db, house_id, version)
            assert stored is not None
            params, _ = params_from_dict(stored.params)
            model = params.discretise()
            previous = repo.last_step(db, house_id, before_s=slot_s)
            sample = repo.samples_between(db, house_id, slot_s, slot_s + SLOT_S)
            raw = float("nan")
            if sample and sample[0].t_in_c is not None:
                raw = float(sample[0].t_in_c)
            x_pred = self._state_at(db, house, params, model, previous, slot_s, version)
            recent = self._recent(db, house, slot_s, raw)
            reading = judge_reading(raw, x_pred, recent, model, self.rules)
            y = raw if reading == OK else float("nan")  # only a believed reading corrects
            x_filt, error = correct(x_pred, y, model)
            error_s = self._error_s(db, house, model, slot_s, y, x_filt)
            first_sample = repo.first_sample_s(db, house_id)

            plan_doc, status, command_w, solve_time = None, "manual", None, None
            flags: list[str] = []
            if house.mode != "manual":
                inputs = self._inputs(db, house, slot_s, first_sample is not None)
                plan = self.mpc_for(house, version, params).solve(x_filt, inputs)
                plan_doc = plan.as_dict()
                flags = list(plan.fallbacks)
                if reading != OK:
                    flags.append(NO_MEASUREMENT if reading == MISSING else f"reading_{reading}")
                power = plan.command_w
                if silent_slots(reading, recent.verdicts) > self.rules.silent_limit_slots:
                    # Open loop for too long to plan on: the model's steady-state power instead.
                    power = fallback_power_w(params, float("nan"), inputs, house.q_max_w)
                    flags += [SENSOR_LIMIT, SAFE_COMMAND]
                    plan_doc["q_heat_w"][0] = power
                plan_doc["fallbacks"] = flags
                status, solve_time = plan.status, plan.solve_time_s
                command_w = power if house.mode == "mpc" else None
            db.add(
                ControlStep(
                    house_id=house_id,
                    slot_s=slot_s,
                    t_in_c=y if np.isfinite(y) else None,
                    predicted_c=float(x_pred[0]),
                    error_c=float(error) if np.isfinite(error) else None,
                    error_s=error_s,
                    ti_filt_c=float(x_filt[0]),
                    te_filt_c=float(x_filt[1]),
                    command_w=command_w,
                    mode=house.mode,
                    status=status,
                    plan=plan_doc,
                    version=version,
                    solve_time_s=solve_time,
                    created_s=repo.now_s(),
                    reading=reading,
                    flags=",".join(dict.fromkeys(flags)) or None,
                )
            )
            job_id = self._maybe_queue_job(db, house, slot_s, error_s, first_sample)
            command = None
            if house.mode in ("mpc", "manual"):
                command = CommandMessage(
                    house=house_id,
                    slot=from_s(slot_s),
                    valid_until=from_s(slot_s + SLOT_S),
                    mode=house.mode,
                    q_heat_w=command_w,
                    setpoint_c=house.manual_setpoint_c if house.mode == "manual" else None,
                    status=status,
                    parameter_version=version,
                )
        if plan_doc is not None:
            plan_doc = {"schema_version": 1, "house": house_id, **plan_doc}
        return StepResult(house_id, slot_s, command, plan_doc, job_id)

    def _recent(self, db: Session, house: House, slot_s: int, y: float) -> Recent:
        """The slots before ``slot_s`` that the verdict on its reading ``y`` looks at."""
        rules = self.rules
        n = max(rules.stuck_slots, rules.resync_slots, rules.silent_limit_slots + 1) - 1
        start = slot_s - n * SLOT_S
        rows = repo.samples_between(db, house.id, start, slot_s)
        steps = repo.steps_between(db, house.id, start, slot_s)
        raw = np.full(n, np.nan)
        for row in rows:
            if row.t_in_c is not None:
                raw[(row.time_s - start) // SLOT_S] = row.t_in_c
        verdicts: list[str | None] = [None] * n
        for step in steps:
            verdicts[(step.slot_s - start) // SLOT_S] = step.reading or OK
        # The open-loop run of the stuck rule, only when the readings are frozen at ``y``.
        window = rules.stuck_slots - 1
        origin_s = slot_s - window * SLOT_S
        first = next((step for step in steps if step.slot_s == origin_s), None)
        frozen = first is not None and bool(np.all(raw[-window:] == y))
        return Recent(
            raw=raw.tolist(),
            verdicts=verdicts,
            record=series_from_rows(house, rows, steps, start, slot_s) if frozen else None,
            x_start=(first.ti_filt_c, first.te_filt_c) if first and frozen else None,
        )

    def _state_at(
        self,
        db: Session,
        house: House,
        params: Params3R2C,
        model: DiscreteModel,
        previous: ControlStep | None,
        slot_s: int,
        version: int,
    ) -> np.ndarray:
        """``x[k|k−1]``: carried from the last step, or re-estimated from a week of history."""
        if (
            previous is not None
            and previous.version == version
            and slot_s - previous.slot_s <= DAY_S
        ):
            rows = repo.samples_between(db, house.id, previous.slot_s, slot_s)
            steps = repo.steps_between(db, house.id, previous.slot_s, slot_s)
            record = series_from_rows(house, rows, steps, previous.slot_s, slot_s)
            x = np.array([previous.ti_filt_c, previous.te_filt_c])
            if previous.t_in_c is None and np.isfinite(record.y[0]):
                # The sample came after its step ran open loop: take it in now.
                x, _ = correct(x, float(record.y[0]), model)
            x = predict(x, record.u[0], model)
            for k in range(1, len(record)):
                x, _ = correct(x, float(record.y[k]), model)
                x = predict(x, record.u[k], model)
            return x
        start = slot_s - 7 * DAY_S
        rows = repo.samples_between(db, house.id, start, slot_s)
        record = series_from_rows(
            house, rows, repo.steps_between(db, house.id, start, slot_s), start, slot_s
        )
        measured = np.flatnonzero(np.isfinite(record.y))
        if measured.size < 2 * 96:
            ti = float(record.y[measured[-1]]) if measured.size else 20.0
            t_out = float(record.t_out_c[-1]) if rows else 5.0
            te = (params.UAie * ti + params.UAea * t_out) / (params.UAie + params.UAea)
            return np.array([ti, te])
        try:
            te0 = estimate_te0(params, record)
        except IdentificationError:
            te0 = float(record.y[measured[0]])
        result = SeriesFilter(record.y, record.u).run(model, np.array([record.y[measured[0]], te0]))
        return np.asarray(result.x_pred[-1])

    def _error_s(
        self,
        db: Session,
        house: House,
        model: DiscreteModel,
        slot_s: int,
        y: float,
        x_filt: np.ndarray,
    ) -> float | None:
        window = house.error_window
        start = max(house.window_start_s + SLOT_S, slot_s - window * SLOT_S)
        steps = repo.steps_between(db, house.id, start, slot_s)
        if len(steps) < window or steps[0].slot_s != slot_s - window * SLOT_S:
            return None  # the window is not full of consecutive steps
        rows = repo.samples_between(db, house.id, steps[0].slot_s, slot_s)
        record = series_from_rows(house, rows, steps, steps[0].slot_s, slot_s)
        monitor = Monitor()
        for k, step in enumerate(steps):
            u = record.u[k]
            monitor = monitor.push(
                StepRecord(
                    step.t_in_c if step.t_in_c is not None else float("nan"),
                    (step.ti_filt_c, step.te_filt_c),
                    (float(u[0]), float(u[1]), float(u[2]), float(u[3])),
                ),
                window,
            )
        monitor = monitor.push(
            StepRecord(y, (float(x_filt[0]), float(x_filt[1])), (0.0, 0.0, 0.0, 0.0)), window
        )
        return monitor.error_s(
            model, "open_loop" if house.error_mode == "open_loop" else "one_step", window
        )

    def _inputs(self, db: Session, house: House, slot_s: int, has_history: bool) -> Any:
        horizon_end = slot_s + 96 * SLOT_S
        points = repo.forecast_from(db, house.id, slot_s - SLOT_S, horizon_end)
        forecast = None
        if points:
            forecast = Forecast(
                time_s=np.array([p.time_s for p in points], dtype=np.int64),
                t_out_c=np.array([p.t_out_c for p in points]),
                ghi_wm2=np.array([p.ghi_wm2 for p in points]),
                q_int_w=(
                    np.array([p.q_int_w for p in points])
                    if all(p.q_int_w is not None for p in points)
                    else None
                ),
            )
        history = None
        covered = forecast is not None and forecast.time_s[-1] >= horizon_end - SLOT_S
        if has_history and not covered:  # persistence needs the last days' weather
            start = slot_s - 2 * DAY_S
            rows = repo.samples_between(db, house.id, start, slot_s)
            history = series_from_rows(house, rows, [], start, slot_s)
        overrides = [
            CoreOverride(o.start_s, o.end_s, o.low_c, o.high_c)
            for o in repo.overrides_over(db, house.id, slot_s, horizon_end + SLOT_S)
        ]
        return build_inputs(
            slot_s,
            96,
            time_zone=house.time_zone,
            schedule=comfort_schedule(house.comfort),
            overrides=overrides,
            forecast=forecast,
            history=history,
            gains=gains_profile(house),
        )

    def _maybe_queue_job(
        self, db: Session, house: House, slot_s: int, error_s: float | None, first: int | None
    ) -> int | None:
        settings = AdaptationSettings(
            strategy=cast(Strategy, house.strategy),
            error_mode=cast(ErrorMode, house.error_mode),
            window=house.error_window,
            threshold_k=house.error_threshold_k,
        )
        history_slots = 0 if first is None else (slot_s - first) // SLOT_S + 1
        running = repo.open_job(db, house.id) is not None
        if not wants_update(settings, error_s, history_slots, running):
            return None
        job = queue_job(db, house, slot_s + SLOT_S, trigger="error_s", strategy=house.strategy)
        return job.id


def queue_job(db: Session, house: House, end_s: int, *, trigger: str, strategy: str) -> Job:
    """Persist a re-identification job on the 7 days before ``end_s``."""
    job = Job(
        house_id=house.id,
        kind="identify",
        trigger=trigger,
        strategy=strategy,
        status="queued",
        training_start_s=end_s - 7 * DAY_S,
        training_end_s=end_s,
        requested_s=repo.now_s(),
        error="",
        attempts=0,
    )
    db.add(job)
    db.flush()
    return job
