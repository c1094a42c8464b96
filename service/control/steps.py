"""The step batch: claim → load → decide → persist in one transaction → release.

The control steps of slot k for a batch of houses::

    claim the batch's steps (shared: a transaction of its own, committed at once)
    → one transaction: load what the batch needs in a few queries
      (:mod:`service.control.loader`) → for each house :meth:`StepBatch._decide`
      (the house's controller, :mod:`service.core.controller`) → the steps in one INSERT, and the
      jobs they ask for → release the claims
    → the outcomes, by house (published by :mod:`service.control.publication`)

The decision itself is the house's controller's (:func:`service.core.controller.step`),
the same the in-process closed loop runs; this module only claims, loads
and stores. The houses' MPCs are cached here, one per active version
(:meth:`StepBatch.version_of`). The numerical work runs in a worker thread,
off the event loop; while it runs, the claims are renewed every third of
the lease. The houses' locks (:class:`HouseLocks`) are the caller's.

Replicas (PostgreSQL): the claims (``step_claims``, leases: docs/replicas.md)
are released with the steps they led to, in the same transaction, so a
claim left behind is one whose replica died. On SQLite there is one replica
and nothing to claim.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import importlib.metadata
import threading
from collections import defaultdict
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from service.control.backoffs import learn, row_of
from service.control.clock import Clock
from service.control.data import command_of, step_row
from service.control.houses import queue_job
from service.control.loader import (
    Resident,
    SlotData,
    house_inputs,
    house_state,
    load_slot,
    needs_prior,
)
from service.core import controller
from service.core.controller import ControllerState
from service.core.mpc import MPC, CheckVerdict, MPCSettings, check_key
from service.core.readings import SensorRules
from service.core.series import SLOT_S
from service.core.step import Decision, ModelVersion
from service.io.params_json import params_from_dict
from service.schemas.bus import CommandMessage
from service.settings import Settings
from service.store import backoffs, repo
from service.store.models import House

STEP_BATCH = 200
"""Houses stepped in one transaction: one commit (one fsync) for all of them."""


@dataclass(frozen=True, slots=True)
class StepResult:
    house_id: str
    slot_s: int
    command: CommandMessage | None
    plan: dict[str, Any] | None
    job_id: int | None
    decision: Decision
    learn_backoff: bool = False
    """Its margins are due for the next slot (:func:`~service.core.controller.relearn_due`):
    learned after publishing (:mod:`service.control.backoffs`)."""


Outcome = StepResult | Exception
"""A house's step in a batch: its result, or why it could not be decided."""


def verdict_key(settings: MPCSettings) -> str:
    """What a stored check verdict holds for: this code's version and the MPC's settings."""
    return f"{heatmpc_version()}/{check_key(settings)}"


@functools.cache
def heatmpc_version() -> str:
    return importlib.metadata.version("heatmpc")


def batches(items: Sequence[str], size: int = STEP_BATCH) -> Iterator[list[str]]:
    for i in range(0, len(items), size):
        yield list(items[i : i + size])


class HouseLocks:
    """A lock per house: its steps, and the recording of its job results, one at a time."""

    def __init__(self) -> None:
        self._locks: defaultdict[str, asyncio.Lock] = defaultdict(asyncio.Lock)

    def lock(self, house_id: str) -> asyncio.Lock:
        return self._locks[house_id]

    @contextlib.asynccontextmanager
    async def locked(self, house_ids: Sequence[str]) -> AsyncIterator[None]:
        """The locks of ``house_ids``, taken in id order (two batches never deadlock)."""
        async with contextlib.AsyncExitStack() as stack:
            for house_id in sorted(house_ids):
                await stack.enter_async_context(self._locks[house_id])
            yield


class StepBatch:
    """Steps batches of houses of one slot; their locks are held by the caller."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        settings: Settings,
        clock: Clock,
        *,
        replica: str,
        shared: bool,
    ):
        self.sessions = sessions
        self.settings = settings
        self.clock = clock
        self.replica = replica
        self.shared = shared  # replicas claim their steps only where there can be several
        self.sensor = SensorRules(
            spike_k=settings.sensor_spike_k,
            silent_limit_slots=round(settings.sensor_silent_limit_s / SLOT_S),
        )
        self._versions: dict[tuple[str, int], ModelVersion] = {}
        self._versions_guard = threading.Lock()  # batches run in worker threads
        self.resident = Resident()
        """Each stepped house's controller state, kept between its slots."""

    async def run(self, slot_s: int, house_ids: Sequence[str]) -> dict[str, Outcome]:
        """Claim the steps of ``slot_s`` (shared), step those claimed; their outcomes.

        A batch whose transaction failed is that error for each of its houses.
        """
        mine = await asyncio.to_thread(self.claim, slot_s, house_ids) if self.shared else house_ids
        if not mine:
            return {}
        renewing = asyncio.create_task(self._keep_claims(slot_s, mine)) if self.shared else None
        try:
            return await asyncio.to_thread(self._step_batch, slot_s, mine)
        except Exception as err:  # the batch's transaction failed: nothing of it is stored
            return {house_id: err for house_id in mine}
        finally:
            if renewing is not None:
                renewing.cancel()

    def forget(self, keep: Callable[[str], bool]) -> None:
        """Drop the cached MPCs and controller states of the houses not to ``keep`` (those
        another replica owns now)."""
        with self._versions_guard:
            for key in [k for k in self._versions if not keep(k[0])]:
                del self._versions[key]
        self.resident.retain(keep)

    def cached(self) -> list[tuple[str, int]]:
        """The (house, version) pairs whose MPC is cached."""
        with self._versions_guard:
            return sorted(self._versions)

    # --- the claims (shared) ---------------------------------------------

    def claim(self, slot_s: int, house_ids: Sequence[str]) -> list[str]:
        """Claim the steps in a transaction of its own: the others see the claim at once."""
        with self.sessions.begin() as db:
            return repo.claim_steps(
                db, slot_s, house_ids, self.replica, self._now_s(), self.settings.step_lease_s
            )

    def renew(self, slot_s: int, house_ids: Sequence[str]) -> None:
        until_s = self._now_s() + self.settings.step_lease_s
        with self.sessions.begin() as db:
            repo.renew_steps(db, slot_s, house_ids, self.replica, until_s)

    async def _keep_claims(self, slot_s: int, house_ids: Sequence[str]) -> None:
        """While a batch steps (a cold one, a loaded machine): renew its claims every third
        of the lease, so that no other replica takes them over meanwhile."""
        while True:
            await self.clock.sleep(self.settings.step_lease_s / 3)
            await asyncio.to_thread(self.renew, slot_s, house_ids)

    def _now_s(self) -> int:
        return int(self.clock.now())

    # --- the batch's transaction (in a worker thread) --------------------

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
            cap = self.settings.mpc_resident_houses
            with self._versions_guard:  # past the cap, a house keeps its working set alone
                resident = cap is None or cap > sum(
                    v.mpc.settings.resident for k, v in self._versions.items() if k[0] != house.id
                )
            settings = MPCSettings(
                horizon=house.horizon_slots,
                q_max_w=house.q_max_w,
                time_limit_s=self.settings.mpc_time_limit_s,
                resident=resident,
            )
            held_for = verdict_key(settings)
            stored_verdict = (stored.mpc_checks or {}).get(held_for)
            built = MPC(
                params,
                settings,
                version=house.active_version,
                verdict=None if stored_verdict is None else CheckVerdict.from_dict(stored_verdict),
            )
            if built.checked_now and built.judged:  # the next build needs no reference
                checks = {**(stored.mpc_checks or {}), held_for: built.verdict.as_dict()}
                stored.mpc_checks = checks
            fitted = None
            te0_c = (stored.fit or {}).get("te0_c")
            start_s, end_s = stored.training_start_s, stored.training_end_s
            if start_s is not None and end_s is not None and isinstance(te0_c, int | float):
                fitted = (start_s, end_s, float(te0_c))
            version = ModelVersion.of(house.active_version, params, built, fitted)
            with self._versions_guard:
                for stale in [k for k in self._versions if k[0] == house.id]:
                    del self._versions[stale]
                self._versions[key] = version
        assert version is not None
        return version

    def _step_batch(self, slot_s: int, house_ids: Sequence[str]) -> dict[str, Outcome]:
        """Load → :func:`~service.core.step.control_step` each → persist, in one transaction.

        A house whose step of the slot is stored already, or without a
        model, is left out. A house whose step raises is left out of the
        transaction, with its error. A step that another replica stored
        meanwhile (its lease ended while it ran) fails the commit: the
        batch is read and decided again, without it.
        """
        try:
            return self._try_batch(slot_s, house_ids)
        except IntegrityError:
            return self._try_batch(slot_s, house_ids)

    def _try_batch(self, slot_s: int, house_ids: Sequence[str]) -> dict[str, Outcome]:
        outcomes: dict[str, Outcome] = {}
        rows: list[dict[str, Any]] = []
        kept: list[tuple[str, int, ControllerState]] = []
        with self.sessions.begin() as db:
            data = load_slot(
                db, house_ids, slot_s, self.sensor, lock=self.shared, resident=self.resident
            )
            for house_id in data.configs:
                try:
                    outcomes[house_id] = self._decide(db, data, data.houses[house_id], rows, kept)
                except Exception as err:  # this house's data or model: the others go on
                    outcomes[house_id] = err
            repo.insert_steps(db, rows)  # the batch's steps in one statement
            if self.shared:  # the steps are the proof now; what is left is a dead replica's
                repo.release_steps(db, slot_s, house_ids, self.replica)
        for house_id, version, state in kept:  # committed: what the next slot resumes from
            self.resident.keep(house_id, slot_s, version, state)
        return outcomes

    def _decide(
        self,
        db: Session,
        data: SlotData,
        house: House,
        rows: list[dict[str, Any]],
        kept: list[tuple[str, int, ControllerState]],
    ) -> StepResult:
        """One house's step by its controller (:mod:`service.core.controller`); its row is
        appended to ``rows``, stored with the batch's, and its state to ``kept``."""
        slot_s, config = data.slot_s, data.configs[house.id]
        version = self.version_of(db, house)
        state, reading = house_state(data, house, version)
        if needs_prior(data, house) and state.margins is not None:
            # Learned at the house's phase of the day, not all at once.
            backoffs.store_missing(db, [row_of(house, config, state.margins, 0)])
        elif controller.relearn_due(config, state, version.version, slot_s):
            # A version adopted since the last step: its own margins before its first step.
            margins, readings = learn(db, house, config, version, slot_s)
            backoffs.store(db, [row_of(house, config, margins, readings)])
            state = replace(state, margins=margins)
        inputs = house_inputs(data, house, state)
        state, decision = controller.step(config, state, reading, inputs, version)
        plan = None if decision.plan is None else decision.plan.as_dict()  # stored, published
        job_id = None
        if decision.reidentify:
            job = queue_job(db, house, slot_s + SLOT_S, trigger="error_s", strategy=house.strategy)
            job_id = None if job is None else job.id  # None: REST opened one meanwhile
        command = command_of(
            house,
            slot_s,
            house.mode,
            decision.command_w,
            decision.setpoint_c,
            decision.status,
            version.version,
        )
        plan_doc = None
        if plan is not None:
            plan_doc = {"schema_version": 1, "house": house.id, **plan}
        due = controller.relearn_due(config, state, version.version, slot_s + SLOT_S)
        # Last: a house whose step raised before here leaves nothing in the batch.
        rows.append(step_row(house, decision, plan))
        kept.append((house.id, version.version, state))
        return StepResult(house.id, slot_s, command, plan_doc, job_id, decision, due)
