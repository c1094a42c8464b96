"""The control step of each house, under the wall or the simulated clock.

A control step for slot k, in one transaction::

    load the house's state (x[k|k−1] carried from the last step through any
    slots since; the slots before k) → core.step.control_step → persist the
    step, and the job it asks for → (commit) → publish command and plan

The decision itself is :func:`service.core.step.control_step`, the same
function the in-process closed loop runs; this module only loads, stores
and publishes. A failure is logged once when it starts and once when it
clears (:mod:`service.control.incidents`).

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
:mod:`service.core.readings`); past ``sensor_silent_limit_s`` the step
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
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from service.control.data import (
    comfort_schedule,
    gains_profile,
    recent_slots,
    series_from_rows,
    step_row,
    step_rules,
)
from service.control.houses import queue_job
from service.control.incidents import Incidents
from service.core.comfort import Override as CoreOverride
from service.core.horizon import Forecast, HorizonInputs, build_inputs
from service.core.mpc import INACCURATE, MPC, OPTIMAL, MPCSettings
from service.core.readings import SensorRules
from service.core.step import (
    MANUAL,
    Decision,
    HouseState,
    ModelVersion,
    StepRules,
    carried,
    control_step,
    initial_state,
)
from service.io.params_json import params_from_dict
from service.observability.logs import log_step
from service.observability.metrics import record_step
from service.schemas import CommandMessage, from_s
from service.settings import Settings
from service.store import repo
from service.store.models import ControlStep, House

log = logging.getLogger(__name__)

SLOT_S = 900
DAY_S = 86400
STATE_HISTORY_DAYS = 7
"""The history a new version's state is estimated from."""


@dataclass(frozen=True, slots=True)
class StepResult:
    house_id: str
    slot_s: int
    command: CommandMessage | None
    plan: dict[str, Any] | None
    job_id: int | None
    decision: Decision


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
        self._versions: dict[tuple[str, int], ModelVersion] = {}
        self._versions_guard = threading.Lock()  # steps of different houses run in threads
        self._waiting: dict[str, int] = {}  # wall clock: house → slot awaiting its sample
        self.sensor = SensorRules(
            spike_k=settings.sensor_spike_k,
            silent_limit_slots=round(settings.sensor_silent_limit_s / SLOT_S),
        )
        self.incidents = Incidents(log)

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
        except Exception as err:
            self.incidents.failed(
                f"samples:{house_id}",
                f"control of {house_id} after new samples",
                from_s(newest_s).isoformat(),
                _cause(err),
                exc=err,
            )

    async def run_newest(self, house_id: str) -> StepResult | None:
        """Step the newest measured slot not yet stepped (sim clock)."""
        async with self._locks[house_id]:
            slot = await asyncio.to_thread(self._newest_pending, house_id)
            if slot is None:
                return None
            return await self._step_locked(house_id, slot)

    async def plan_now(self, house_id: str) -> int | None:
        """Step the current slot now, if it has not been: the wall clock's slot now, the
        sim clock's newest sample's. Returns the slot, ``None`` if there is none yet."""
        async with self._locks[house_id]:
            slot = await asyncio.to_thread(self._current_slot, house_id)
            if slot is not None:
                await self._step_locked(house_id, slot)
            return slot

    async def step(self, house_id: str, slot_s: int) -> StepResult | None:
        async with self._locks[house_id]:
            return await self._step_locked(house_id, slot_s)

    async def _step_locked(self, house_id: str, slot_s: int) -> StepResult | None:
        self._waiting.pop(house_id, None)
        at = from_s(slot_s).isoformat()
        try:
            result = await asyncio.to_thread(self._step, house_id, slot_s)
        except Exception as err:
            what = f"control step of {house_id}"
            self.incidents.failed(f"step:{house_id}", what, at, _cause(err), exc=err)
            return None
        self.incidents.cleared(f"step:{house_id}", at)
        self.incidents.cleared(f"samples:{house_id}", at)
        if result is None:
            return None
        decision = result.decision
        solve_time_s = None if decision.plan is None else decision.plan.solve_time_s
        record_step(house_id, decision.status, decision.flags, solve_time_s, decision.error_s)
        log_step(house_id, at, decision.status, decision.command_w, decision.error_s, solve_time_s)
        if decision.status in (OPTIMAL, INACCURATE, MANUAL):
            self.incidents.cleared(f"mpc:{house_id}", at)
        else:
            detail = decision.plan.detail if decision.plan is not None else ""
            cause = f"{decision.status} ({detail})" if detail else decision.status
            self.incidents.failed(f"mpc:{house_id}", f"the MPC of {house_id}", at, cause)
        if self.publish is not None:
            try:
                await self.publish(result)
            except Exception as err:  # the step is stored; the bus will carry the next one
                what = f"publishing the steps of {house_id}"
                self.incidents.failed(f"publish:{house_id}", what, at, _cause(err), exc=err)
            else:
                self.incidents.cleared(f"publish:{house_id}", at)
        if result.job_id is not None and self.job_queued is not None:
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
            except Exception as err:
                at = from_s(boundary).isoformat()
                self.incidents.failed("slot", "the wall-clock slot", at, _cause(err), exc=err)
            else:
                self.incidents.cleared("slot", from_s(boundary).isoformat())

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

    def _current_slot(self, house_id: str) -> int | None:
        if self.settings.clock == "wall":
            return int(time.time()) // SLOT_S * SLOT_S
        with self.sessions() as db:
            samples = repo.samples_between(db, house_id, 0, 2**62, newest=1)
            return samples[0].time_s if samples else None

    def version_of(self, db: Session, house: House) -> ModelVersion:
        """The house's active version as the step uses it, built once per version."""
        assert house.active_version is not None
        key = (house.id, house.active_version)
        with self._versions_guard:
            version = self._versions.get(key)
        mpc = None if version is None else version.mpc.settings
        if mpc is None or mpc.q_max_w != house.q_max_w or mpc.horizon != house.horizon_slots:
            stored = repo.parameter_set(db, house.id, house.active_version)
            assert stored is not None
            params, _ = params_from_dict(stored.params)
            settings = MPCSettings(
                horizon=house.horizon_slots,
                q_max_w=house.q_max_w,
                time_limit_s=self.settings.mpc_time_limit_s,
            )
            version = ModelVersion.of(
                house.active_version, params, MPC(params, settings, version=house.active_version)
            )
            with self._versions_guard:
                for stale in [k for k in self._versions if k[0] == house.id]:
                    del self._versions[stale]
                self._versions[key] = version
        assert version is not None
        return version

    def _step(self, house_id: str, slot_s: int) -> StepResult | None:
        """Load → :func:`~service.core.step.control_step` → persist; published by the caller."""
        with self.sessions.begin() as db:
            house = db.get(House, house_id)
            if house is None or house.active_version is None:
                return None
            if db.get(ControlStep, (house_id, slot_s)) is not None:
                return None  # never two steps for a slot
            version = self.version_of(db, house)
            rules = step_rules(house, self.sensor)
            first_sample = repo.first_sample_s(db, house_id)
            state, reading = self._load_state(db, house, version, rules, slot_s, first_sample)
            inputs = self._inputs(db, house, slot_s, first_sample is not None)
            _, decision = control_step(state, reading, inputs, version, rules)
            db.add(step_row(house, decision))
            job_id = None
            if decision.reidentify:
                job = queue_job(
                    db, house, slot_s + SLOT_S, trigger="error_s", strategy=house.strategy
                )
                job_id = None if job is None else job.id  # None: REST opened one meanwhile
            command = None
            if house.mode in ("mpc", "manual"):
                command = CommandMessage(
                    house=house_id,
                    slot=from_s(slot_s),
                    valid_until=from_s(slot_s + SLOT_S),
                    mode=house.mode,
                    q_heat_w=decision.command_w,
                    setpoint_c=house.manual_setpoint_c if house.mode == "manual" else None,
                    status=decision.status,
                    parameter_version=version.version,
                )
        plan_doc = None
        if decision.plan is not None:
            plan_doc = {"schema_version": 1, "house": house_id, **decision.plan.as_dict()}
        return StepResult(house_id, slot_s, command, plan_doc, job_id, decision)

    def _load_state(
        self,
        db: Session,
        house: House,
        version: ModelVersion,
        rules: StepRules,
        slot_s: int,
        first_sample_s: int | None,
    ) -> tuple[HouseState, float]:
        """The house's :class:`HouseState` at ``slot_s`` and the slot's indoor reading.

        ``x[k|k−1]`` is carried from the last step of the same version
        through the samples recorded since; after a gap of more than a day,
        or for a new version, it is re-estimated from a week of history.
        """
        previous = repo.last_step(db, house.id, before_s=slot_s)
        carry = (
            previous is not None
            and previous.version == version.version
            and slot_s - previous.slot_s <= DAY_S
        )
        start = slot_s - rules.memory_slots * SLOT_S
        if carry:
            assert previous is not None
            start = min(start, previous.slot_s)
        else:
            start = min(start, slot_s - STATE_HISTORY_DAYS * DAY_S)
        rows = repo.samples_between(db, house.id, start, slot_s + SLOT_S)
        reading = float("nan")
        if rows and rows[-1].time_s == slot_s:
            reading = float("nan") if rows[-1].t_in_c is None else float(rows[-1].t_in_c)
            rows = rows[:-1]
        steps = repo.steps_between(db, house.id, start, slot_s)
        record = series_from_rows(house, rows, steps, start, slot_s)
        x_pred: np.ndarray | None
        if carry:
            assert previous is not None
            since = record.slice((previous.slot_s - start) // SLOT_S, len(record))
            x_filt = np.array([previous.ti_filt_c, previous.te_filt_c])
            x_pred = carried(x_filt, since, version.model, take_first=previous.t_in_c is None)
        else:
            x_pred = initial_state(version.params, record)
        state = HouseState(
            x_pred=None if x_pred is None else (float(x_pred[0]), float(x_pred[1])),
            recent=recent_slots(record, rows, steps, rules.memory_slots),
            window_start_s=house.window_start_s,
            history_slots=0 if first_sample_s is None else (slot_s - first_sample_s) // SLOT_S,
            job_open=repo.open_job(db, house.id) is not None,
        )
        return state, reading

    def _inputs(self, db: Session, house: House, slot_s: int, has_history: bool) -> HorizonInputs:
        horizon_end = slot_s + house.horizon_slots * SLOT_S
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
            house.horizon_slots,
            time_zone=house.time_zone,
            schedule=comfort_schedule(house.comfort),
            overrides=overrides,
            forecast=forecast,
            history=history,
            gains=gains_profile(house),
        )


def _cause(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"
