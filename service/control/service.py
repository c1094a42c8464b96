"""The control steps of the houses, under the wall or the simulated clock, on one replica or many.

The control steps of slot k for a batch of houses, in one transaction::

    load what the batch needs in a few queries (:mod:`service.control.loader`)
    → for each house: core.step.control_step → persist the step, and the job
    it asks for → (commit) → for each house: incidents, publish command and plan

The decision itself is :func:`service.core.step.control_step`, the same
function the in-process closed loop runs; this module only loads, stores
and publishes. A single house's step is the batch of one. A failure is
logged once when it starts and once when it clears
(:mod:`service.control.incidents`).

One step at a time per house (an asyncio lock), never two for a slot (the
step's primary key), the command published only once the step is on disk.
A restart resumes from the stored steps: the state is carried from the last
step through the samples recorded since, so nothing is skipped or doubled.
The numerical work runs in a worker thread, off the event loop.

Replicas. On PostgreSQL any number of replicas share the houses: a step
of a slot is claimed first (``step_claims``, a lease: docs/replicas.md),
in a short transaction, by batches; the claims are released with the steps
they led to, in the same transaction, so a claim left behind is one whose
replica died. On SQLite there is one replica and nothing to claim.

Clocks. ``sim``: a step runs as soon as the sample of its slot arrives,
with an indoor reading or without (a batch of history steps only its
newest slot; the older ones inform the state). Arrivals are gathered into
batches; every replica hears every Zenoh sample and tries, the claim makes
one of them step, and a sweep every third of the lease steps the houses
of claims that a dead replica left. ``wall``: at every slot boundary the
houses whose sample is in are stepped, the others when their sample comes
or after ``grace_s``; then, until the slot's end, the houses still without
a step and without a live claim (a dead replica's) are taken in batches.
Without a believed indoor reading the predictor runs open loop and the plan
says why (see :mod:`service.core.readings`); past
``sensor_silent_limit_s`` the step commands the safe fallback power.
Nothing else knows which clock runs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections import defaultdict
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

from sqlalchemy import insert
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from service.control.backoffs import learn, learn_after_steps, row_of
from service.control.data import step_row
from service.control.houses import queue_job
from service.control.incidents import Incidents
from service.control.ingest import store_messages
from service.control.loader import SlotData, house_inputs, house_state, load_slot, needs_prior
from service.control.membership import Held, gone_from_this_host, owned, owner_of
from service.core import controller
from service.core.mpc import INACCURATE, MPC, OPTIMAL, MPCSettings
from service.core.readings import SensorRules
from service.core.series import SLOT_S
from service.core.step import MANUAL, Decision, ModelVersion
from service.io.params_json import params_from_dict
from service.observability.logs import log_step
from service.observability.metrics import record_step
from service.schemas.bus import BusMessage, CommandMessage, MeasurementMessage, PriceMessage
from service.schemas.common import from_s
from service.settings import Settings
from service.store import backoffs, repo
from service.store.db import dialect_of
from service.store.models import ControlStep, House

log = logging.getLogger(__name__)

STEP_BATCH = 200
"""Houses stepped in one transaction: one commit (one fsync) for all of them."""
SLOT_MARGIN_S = 30
"""The wall clock stops taking the slot's steps this long before the slot ends."""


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


Publisher = Callable[[StepResult], Awaitable[None]]
Outcome = StepResult | Exception
"""A house's step in a batch: its result, or why it could not be decided."""


def batches(items: Sequence[str], size: int = STEP_BATCH) -> Iterator[list[str]]:
    for i in range(0, len(items), size):
        yield list(items[i : i + size])


class ControlService:
    def __init__(
        self,
        sessions: sessionmaker[Session],
        settings: Settings,
        publish: Publisher | None = None,
        job_queued: Callable[[], None] | None = None,
        replica: str = "",
    ):
        self.sessions = sessions
        self.settings = settings
        self.publish = publish
        self.job_queued = job_queued
        self.replica = replica
        # Replicas claim their steps only where there can be several (PostgreSQL).
        self.shared = dialect_of(settings.db_url) != "sqlite"
        self._locks: defaultdict[str, asyncio.Lock] = defaultdict(asyncio.Lock)
        self._versions: dict[tuple[str, int], ModelVersion] = {}
        self._versions_guard = threading.Lock()  # batches run in worker threads
        self._waiting: dict[str, int] = {}  # wall clock: house → slot awaiting its sample
        self._arrived: dict[str, list[asyncio.Future[None]]] = {}  # sim clock: to step
        self._gathering: asyncio.Task[None] | None = None
        # Replicas (shared): the live ones, as this one last read them; until it has
        # joined, it owns every house (the claims keep a step single meanwhile).
        self.live: tuple[str, ...] = ()
        self.held: Held[tuple[int, BusMessage]] = Held(3 * settings.step_lease_s)
        self._known: set[str] | None = None  # the houses' ids as of the last renewal
        self._takeovers: set[asyncio.Task[list[StepResult]]] = set()
        self.sensor = SensorRules(
            spike_k=settings.sensor_spike_k,
            silent_limit_slots=round(settings.sensor_silent_limit_s / SLOT_S),
        )
        self.incidents = Incidents(log)

    # --- triggers ---------------------------------------------------------

    def lock(self, house_id: str) -> asyncio.Lock:
        """The house's lock: its steps, and the recording of its job results, one at a time."""
        return self._locks[house_id]

    # --- the houses this replica owns (shared: docs/replicas.md) -----------

    def owns(self, house_id: str) -> bool:
        """Whether ``house_id`` is this replica's to ingest (Zenoh), cache and step."""
        if not self.shared or not self.live:
            return True
        return owner_of(house_id, self.live) == self.replica

    def mine(self, house_ids: Sequence[str]) -> list[str]:
        if not self.shared or not self.live:
            return list(house_ids)
        return owned(house_ids, self.replica, self.live)

    def hold(self, message: BusMessage) -> None:
        """A Zenoh message of another replica's house: kept, for a takeover, not stored.

        Only of a house known at the last renewal: ids that name no house
        are the owner's to count as dropped, not everyone's to keep.
        """
        if self._known is None or message.house in self._known:
            self.held.hold(message.house, (repo.now_s(), message))

    async def join(self) -> None:
        """Write this replica's lease and read the live replicas (once, at start-up)."""
        if self.shared and not self.live:
            await self._membership()

    async def membership(self) -> None:
        """Every third of the lease: renew this replica's lease, read who is live; the
        houses it gains are taken over (:meth:`_membership`). On the way out, its row
        goes, so that the others take its houses at once."""
        try:
            while True:
                try:
                    await self._membership()
                except asyncio.CancelledError:
                    raise
                except Exception as err:
                    self.incidents.failed("replicas", "the replicas' leases", "", _cause(err))
                else:
                    self.incidents.cleared("replicas", "")
                await asyncio.sleep(self.settings.step_lease_s / 3)
        finally:
            for task in list(self._takeovers):
                task.cancel()
            with contextlib.suppress(Exception):
                await asyncio.to_thread(self._leave)

    async def _membership(self) -> asyncio.Task[list[StepResult]] | None:
        """Renew the lease, read the live replicas; the takeover of the houses gained, if
        any, runs as a task of its own (a cold batch of them can outlast a lease, which
        must be renewed meanwhile)."""
        if not self.shared:
            return None
        live = tuple(await asyncio.to_thread(self._renew_replica))
        before = self.live
        self.held.prune()
        if live == before:
            return None
        self.live = live
        log.info("replicas live: %d (%s)", len(live), ", ".join(live))
        if not before:
            return None  # joining: its houses' samples are stored already, or held by others
        ids = await asyncio.to_thread(self._house_ids)
        gained = [h for h in self.mine(ids) if owner_of(h, before) != self.replica]
        # What it held of a departed replica's houses, whoever owns them now (a replica
        # joining in its place holds nothing of them): stored here, with the takeover.
        departed = set(before) - set(live)
        orphaned = [
            h for h in self.held.houses() if owner_of(h, before) in departed and not self.owns(h)
        ]
        with self._versions_guard:  # the houses it lost: their MPCs go with them
            for key in [k for k in self._versions if not self.owns(k[0])]:
                del self._versions[key]
        if not gained and not orphaned:
            return None
        log.info("taking over %d house(s)", len(gained))
        task = asyncio.create_task(self.take_over(gained, orphaned))
        self._takeovers.add(task)
        task.add_done_callback(self._takeovers.discard)
        return task

    async def take_over(
        self, house_ids: Sequence[str], orphaned: Sequence[str] = ()
    ) -> list[StepResult]:
        """Houses that passed to this replica: store what it held of theirs (and of the
        ``orphaned``, a departed replica's houses that passed to another), then (sim
        clock) step their newest sampled slots; the wall clock's slot offers them by
        itself."""
        try:
            held = self.held.take([*house_ids, *orphaned])
            if held:
                await asyncio.to_thread(self._store_held, held)
            if self.settings.clock != "sim":
                return []
            results = await self.step_newest(house_ids)
        except asyncio.CancelledError:
            raise
        except Exception as err:  # the sweep and the next slot's arrivals step them still
            self.incidents.failed("takeover", "the takeover of houses", "", _cause(err), exc=err)
            return []
        self.incidents.cleared("takeover", "")
        return results

    @contextlib.asynccontextmanager
    async def _locked(self, house_ids: Sequence[str]) -> AsyncIterator[None]:
        """The locks of ``house_ids``, taken in id order (two batches never deadlock)."""
        async with contextlib.AsyncExitStack() as stack:
            for house_id in sorted(house_ids):
                await stack.enter_async_context(self._locks[house_id])
            yield

    async def samples_arrived(self, house_id: str, newest_s: int) -> None:
        """Called after a batch of samples is committed; never raises.

        Sim clock: returns once the house's newest slot is stepped (in a
        batch with the others that arrived meanwhile) or claimed by another
        replica.
        """
        try:
            if self.settings.clock == "sim":
                done = asyncio.get_running_loop().create_future()
                self._arrived.setdefault(house_id, []).append(done)
                if self._gathering is None or self._gathering.done():
                    self._gathering = asyncio.create_task(self._step_arrivals())
                await done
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

    async def _step_arrivals(self) -> None:
        """Step the houses whose samples arrived, a batch at a time, until none are left."""
        while self._arrived:
            ids = list(self._arrived)[:STEP_BATCH]
            waiters = [w for h in ids for w in self._arrived.pop(h)]
            try:
                await self.step_newest(ids)
            except Exception as err:
                for w in waiters:
                    if not w.done():
                        w.set_exception(err)
            else:
                for w in waiters:
                    if not w.done():
                        w.set_result(None)

    async def step_newest(self, house_ids: Sequence[str]) -> list[StepResult]:
        """Step each house's newest sampled slot that has no step yet (sim clock), by batches."""
        results: list[StepResult] = []
        for batch in batches(house_ids):
            async with self._locked(batch):
                newest = await asyncio.to_thread(self._newest_pending, batch)
                by_slot: dict[int, list[str]] = defaultdict(list)
                for house_id, slot_s in newest.items():
                    by_slot[slot_s].append(house_id)
                for slot_s, ids in by_slot.items():
                    results += await self._claim_and_step(slot_s, ids)
        return results

    async def catch_up(self) -> None:
        """Sim clock, at start-up: the slots whose samples arrived while the service was down
        (of its own houses, once it has joined the replicas)."""
        await self.join()
        ids = await asyncio.to_thread(self._house_ids)
        await self.step_newest(self.mine(ids))

    async def plan_now(self, house_id: str) -> int | None:
        """Step the current slot now, if it has not been: the wall clock's slot now, the
        sim clock's newest sample's. Returns the slot, ``None`` if there is none yet."""
        async with self._locks[house_id]:
            slot = await asyncio.to_thread(self._current_slot, house_id)
            if slot is not None:
                await self._claim_and_step(slot, [house_id])
            return slot

    async def step(self, house_id: str, slot_s: int) -> StepResult | None:
        async with self._locks[house_id]:
            results = await self._claim_and_step(slot_s, [house_id])
        return results[0] if results else None

    async def step_houses(self, slot_s: int, house_ids: Sequence[str]) -> list[StepResult]:
        """Step ``house_ids`` at ``slot_s`` (those this replica can claim), by batches."""
        results: list[StepResult] = []
        for batch in batches(house_ids):
            async with self._locked(batch):
                results += await self._claim_and_step(slot_s, batch)
        return results

    async def _claim_and_step(self, slot_s: int, house_ids: Sequence[str]) -> list[StepResult]:
        """The houses' locks are held: claim their steps of ``slot_s`` (shared), then step."""
        if not self.shared:
            return await self._step_locked(slot_s, house_ids)
        mine = await asyncio.to_thread(self._claim, slot_s, house_ids)
        if not mine:
            return []
        renewing = asyncio.create_task(self._keep_claims(slot_s, mine))
        try:
            return await self._step_locked(slot_s, mine)
        finally:
            renewing.cancel()

    async def _keep_claims(self, slot_s: int, house_ids: Sequence[str]) -> None:
        """While a batch steps (a cold one, a loaded machine): renew its claims every third
        of the lease, so that no other replica takes them over meanwhile."""
        while True:
            await asyncio.sleep(self.settings.step_lease_s / 3)
            await asyncio.to_thread(self._renew, slot_s, house_ids)

    async def _step_locked(self, slot_s: int, house_ids: Sequence[str]) -> list[StepResult]:
        """Step the claimed ``house_ids`` (their locks held); each result handled here, once."""
        for house_id in house_ids:
            self._waiting.pop(house_id, None)
        at = from_s(slot_s).isoformat()
        try:
            outcomes = await asyncio.to_thread(self._step_batch, slot_s, house_ids)
        except Exception as err:  # the batch's transaction failed: nothing of it is stored
            outcomes = {house_id: err for house_id in house_ids}
        results: list[StepResult] = []
        for house_id, outcome in outcomes.items():
            if isinstance(outcome, Exception):
                what = f"control step of {house_id}"
                self.incidents.failed(f"step:{house_id}", what, at, _cause(outcome), exc=outcome)
                continue
            self.incidents.cleared(f"step:{house_id}", at)
            self.incidents.cleared(f"samples:{house_id}", at)
            decision = outcome.decision
            solve_time_s = None if decision.plan is None else decision.plan.solve_time_s
            record_step(house_id, decision.status, decision.flags, solve_time_s, decision.error_s)
            log_step(
                house_id, at, decision.status, decision.command_w, decision.error_s, solve_time_s
            )
            if decision.status in (OPTIMAL, INACCURATE, MANUAL):
                self.incidents.cleared(f"mpc:{house_id}", at)
            else:
                detail = decision.plan.detail if decision.plan is not None else ""
                cause = f"{decision.status} ({detail})" if detail else decision.status
                self.incidents.failed(f"mpc:{house_id}", f"the MPC of {house_id}", at, cause)
            if self.publish is not None:
                try:
                    await self.publish(outcome)
                except Exception as err:  # the step is stored; the bus will carry the next one
                    what = f"publishing the steps of {house_id}"
                    self.incidents.failed(f"publish:{house_id}", what, at, _cause(err), exc=err)
                else:
                    self.incidents.cleared(f"publish:{house_id}", at)
            results.append(outcome)
        if any(r.job_id is not None for r in results) and self.job_queued is not None:
            self.job_queued()
        learning = [r.house_id for r in results if r.learn_backoff]
        if learning:  # after the commands are out; the houses' locks are still held
            try:
                failed = await asyncio.to_thread(
                    learn_after_steps,
                    self.sessions,
                    self.version_of,
                    self.sensor,
                    slot_s + SLOT_S,
                    learning,
                )
            except Exception as err:  # the steps go on with the back-off they had
                failed = dict.fromkeys(learning, err)
            for house_id in learning:
                key, error = f"backoff:{house_id}", failed.get(house_id)
                if error is None:
                    self.incidents.cleared(key, at)
                else:
                    what = f"learning the back-off of {house_id}"
                    self.incidents.failed(key, what, at, _cause(error), exc=error)
        return results

    async def run(self) -> None:
        """The clock's own loop: the wall clock's slots, or the sim clock's sweep (shared);
        shared, beside it, the replica's lease and the membership."""
        if not self.shared:
            await (self.wall_clock() if self.settings.clock == "wall" else self.sweep())
            return
        try:
            try:
                await self.join()
            except Exception as err:  # the database not up yet, say: the renewals retry
                self.incidents.failed("replicas", "the replicas' leases", "", _cause(err))
            clock = self.wall_clock() if self.settings.clock == "wall" else self.sweep()
            await asyncio.gather(self.membership(), clock)
        finally:  # stopped (even while joining): the others take its houses at once
            with contextlib.suppress(Exception):
                await asyncio.to_thread(self._leave)

    async def sweep(self) -> None:
        """Sim clock, shared: every third of the lease, step what dead replicas' claims left."""
        while True:
            await asyncio.sleep(self.settings.step_lease_s / 3)
            try:
                ids = await asyncio.to_thread(self._abandoned)
                if ids:
                    log.info("taking over the steps of %d house(s) left by a replica", len(ids))
                    await self.step_newest(ids)
            except asyncio.CancelledError:
                raise
            except Exception as err:
                self.incidents.failed("sweep", "the sweep of abandoned steps", "", _cause(err))
            else:
                self.incidents.cleared("sweep", "")

    async def wall_clock(self) -> None:
        """Fire every slot boundary: each house's step on its sample or after the grace."""
        while True:
            now = time.time()
            boundary = int(now // SLOT_S + 1) * SLOT_S
            await asyncio.sleep(boundary - now)
            try:
                await self.wall_slot(boundary, boundary + SLOT_S - SLOT_MARGIN_S)
            except asyncio.CancelledError:
                raise
            except Exception as err:
                at = from_s(boundary).isoformat()
                self.incidents.failed("slot", "the wall-clock slot", at, _cause(err), exc=err)
            else:
                self.incidents.cleared("slot", from_s(boundary).isoformat())

    async def wall_slot(self, slot_s: int, deadline_s: float) -> None:
        """One wall-clock slot: the houses with their reading in, the others after the grace,
        then what is left (a dead replica's houses, once their claims' leases end) until
        ``deadline_s``."""
        houses = self.mine(await asyncio.to_thread(self._house_ids))
        for house_id in houses:
            self._waiting[house_id] = slot_s
        with_reading = self.mine(await asyncio.to_thread(self._with_reading, slot_s))
        await self.step_houses(slot_s, with_reading)
        await asyncio.sleep(max(0.0, slot_s + self.settings.grace_s - time.time()))
        while time.time() < deadline_s:
            offered = self.mine(await asyncio.to_thread(self._to_step, slot_s))
            if not offered:
                if not await asyncio.to_thread(self._unstepped, slot_s):
                    break  # every house has its step
                # Others own or hold the rest; a dead one's pass to this replica with
                # the membership, or are offered here once their claims' leases end.
                await asyncio.sleep(self.settings.step_lease_s / 3)
                continue
            await self.step_houses(slot_s, offered[:STEP_BATCH])
        for house_id, waiting in list(self._waiting.items()):
            if waiting == slot_s:
                del self._waiting[house_id]

    # --- in worker threads ------------------------------------------------

    def _house_ids(self) -> list[str]:
        with self.sessions() as db:
            return [h.id for h in repo.houses(db)]

    def _has_reading(self, house_id: str, slot_s: int) -> bool:
        """Wall clock: the slot's indoor reading is in (weather alone waits for the grace)."""
        with self.sessions() as db:
            rows = repo.samples_between(db, house_id, slot_s, slot_s + SLOT_S)
            return bool(rows and rows[0].t_in_c is not None)

    def _with_reading(self, slot_s: int) -> list[str]:
        with self.sessions() as db:
            return repo.houses_with_reading(db, slot_s)

    def _to_step(self, slot_s: int) -> list[str]:
        with self.sessions() as db:  # every candidate: this replica's are picked from them
            return repo.houses_to_step(db, slot_s, repo.now_s(), 2**31)

    def _unstepped(self, slot_s: int) -> bool:
        """Some house with a model has no step at ``slot_s``, claimed or not."""
        with self.sessions() as db:
            return bool(repo.houses_to_step(db, slot_s, 2**62, 1))

    def _renew_replica(self) -> list[str]:
        now = repo.now_s()
        lease_s = self.settings.step_lease_s
        with self.sessions.begin() as db:
            repo.prune_replicas(db, now - 10 * lease_s)
            live = repo.renew_replica(db, self.replica, now, lease_s)
            self._known = set(repo.house_ids(db))
            if not self.live:  # joining: a predecessor killed on this host passes on now
                gone = gone_from_this_host(live, self.replica)
                for name in gone:
                    log.info("replica %s of this host is gone: its houses pass on", name)
                    repo.remove_replica(db, name)
                live = [name for name in live if name not in gone]
        return live

    def _leave(self) -> None:
        with self.sessions.begin() as db:
            repo.remove_replica(db, self.replica)

    def _store_held(self, held: dict[str, list[tuple[int, BusMessage]]]) -> None:
        """Store the messages held of houses taken over: the samples all (their upsert
        makes a repeat harmless), a forecast or prices only if nothing of that house was
        stored since it came (a correction over REST, say, is not overwritten)."""
        with self.sessions.begin() as db:
            messages = [
                message
                for entries in held.values()
                for received_s, message in entries
                if isinstance(message, MeasurementMessage)
                or not repo.stored_since(db, message.house, _kind_of(message), received_s)
            ]
            stored = store_messages(db, messages)
        for i in stored.unknown:  # its house deleted meanwhile, say
            log.warning("a held message of %s not stored: no such house", messages[i].house)
        for i, why in stored.unstorable:
            log.warning("a held message of %s not stored: %s", messages[i].house, why)

    def _abandoned(self) -> list[str]:
        with self.sessions() as db:
            return repo.abandoned_claims(db, repo.now_s())

    def _claim(self, slot_s: int, house_ids: Sequence[str]) -> list[str]:
        """Claim the steps in a transaction of its own: the others see the claim at once."""
        with self.sessions.begin() as db:
            return repo.claim_steps(
                db, slot_s, house_ids, self.replica, repo.now_s(), self.settings.step_lease_s
            )

    def _renew(self, slot_s: int, house_ids: Sequence[str]) -> None:
        until_s = repo.now_s() + self.settings.step_lease_s
        with self.sessions.begin() as db:
            repo.renew_steps(db, slot_s, house_ids, self.replica, until_s)

    def _newest_pending(self, house_ids: Sequence[str]) -> dict[str, int]:
        """Each house's newest sampled slot after its last step (houses with none left out)."""
        with self.sessions() as db:
            newest = repo.newest_samples_s(db, house_ids)
            last = repo.last_steps_s(db, list(newest))
        return {h: s for h, s in newest.items() if s > last.get(h, 0)}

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
            version = ModelVersion.of(
                house.active_version, params, MPC(params, settings, version=house.active_version)
            )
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
        with self.sessions.begin() as db:
            data = load_slot(db, house_ids, slot_s, self.sensor, lock=self.shared)
            for house_id in data.configs:
                try:
                    outcomes[house_id] = self._decide(db, data, data.houses[house_id], rows)
                except Exception as err:  # this house's data or model: the others go on
                    outcomes[house_id] = err
            if rows:  # the batch's steps in one statement (plain rows, not ORM objects)
                db.execute(insert(ControlStep), rows)
            if self.shared:  # the steps are the proof now; what is left is a dead replica's
                repo.release_steps(db, slot_s, house_ids, self.replica)
        return outcomes

    def _decide(
        self, db: Session, data: SlotData, house: House, rows: list[dict[str, Any]]
    ) -> StepResult:
        """One house's step by its controller (:mod:`service.core.controller`); its row is
        appended to ``rows``, stored with the batch's."""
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
        rows.append(step_row(house, decision, plan))
        job_id = None
        if decision.reidentify:
            job = queue_job(db, house, slot_s + SLOT_S, trigger="error_s", strategy=house.strategy)
            job_id = None if job is None else job.id  # None: REST opened one meanwhile
        command = None
        if house.mode in ("mpc", "manual"):
            command = CommandMessage(
                house=house.id,
                slot=from_s(slot_s),
                valid_until=from_s(slot_s + SLOT_S),
                mode=house.mode,
                q_heat_w=decision.command_w,
                # Manual: the house's setpoint; setpoint mode: the decision's (the plan's target).
                setpoint_c=(
                    house.manual_setpoint_c if house.mode == "manual" else decision.setpoint_c
                ),
                status=decision.status,
                parameter_version=version.version,
            )
        plan_doc = None
        if plan is not None:
            plan_doc = {"schema_version": 1, "house": house.id, **plan}
        due = controller.relearn_due(config, state, version.version, slot_s + SLOT_S)
        return StepResult(house.id, slot_s, command, plan_doc, job_id, decision, due)


def _kind_of(message: BusMessage) -> Literal["forecast", "prices"]:
    return "prices" if isinstance(message, PriceMessage) else "forecast"


def _cause(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"
