"""The control steps of the houses, under the wall or the simulated clock, on one replica or many.

The composition of the control wing's parts, each with one job:

- :mod:`service.control.clock`: the time, the wall's or a test's;
- :mod:`service.control.membership`: this replica's lease, the live set,
  ownership, held bus messages, what a renewal hands over;
- :mod:`service.control.slots`: what starts the steps (the wall clock's
  slots, the sim clock's arrivals and sweep);
- :mod:`service.control.steps`: the step batch (claim → load → decide →
  persist in one transaction → release) and the MPC cache;
- :mod:`service.control.publication`: after the commit, incidents, command
  and plan published, back-offs learned.

A sample reaches the house's controller (:func:`service.core.controller.step`) in one
direction::

    samples_arrived → slots (wall: WallSlots.arrived; sim: SimArrivals.arrived)
    → step_houses / step_newest (the houses' locks) → _step
    → StepBatch.run (claim) → StepBatch._try_batch → _decide → controller.step
    → Publication.deliver

One step at a time per house (an asyncio lock), never two for a slot (the
step's primary key), the command published only once the step is on disk.
A restart resumes from the stored steps: the state is carried from the last
step through the samples recorded since, so nothing is skipped or doubled.
Without a believed indoor reading the predictor runs open loop and the plan
says why (see :mod:`service.core.readings`); past
``sensor_silent_limit_s`` the step commands the safe fallback power.
Nothing but :mod:`service.control.slots` and :meth:`ControlService.plan_now`
knows which clock runs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import defaultdict
from collections.abc import Callable, Sequence

from sqlalchemy.orm import Session, sessionmaker

from service.control.backoffs import learn_after_steps
from service.control.clock import Clock, WallClock
from service.control.incidents import Incidents, cause
from service.control.membership import Membership
from service.control.publication import Publication, Publisher
from service.control.slots import SimArrivals, WallSlots
from service.control.steps import HouseLocks, StepBatch, StepResult, batches
from service.core.series import FOREVER_S, SLOT_S
from service.schemas.bus import BusMessage
from service.schemas.common import from_s
from service.settings import Settings
from service.store import repo
from service.store.db import dialect_of

log = logging.getLogger(__name__)


class ControlService:
    """The control wing of one replica, as the API and the bus use it."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        settings: Settings,
        publish: Publisher | None = None,
        job_queued: Callable[[], None] | None = None,
        replica: str = "",
        clock: Clock | None = None,
    ):
        self.sessions = sessions
        self.settings = settings
        self.clock: Clock = WallClock() if clock is None else clock
        # Replicas claim their steps only where there can be several (PostgreSQL).
        self.shared = dialect_of(settings.db_url) != "sqlite"
        self.incidents = Incidents(log)
        lease_s = settings.step_lease_s
        self.members = Membership(sessions, replica, lease_s, self.clock, shared=self.shared)
        self.locks = HouseLocks()
        self.batch = StepBatch(sessions, settings, self.clock, replica=replica, shared=self.shared)
        self.publication = Publication(sessions, self.incidents, self._relearn, publish, job_queued)
        self.wall = WallSlots(
            sessions,
            self.clock,
            grace_s=settings.grace_s,
            lease_s=lease_s,
            mine=self.members.mine,
            step_houses=self.step_houses,
            incidents=self.incidents,
        )
        self.sim = SimArrivals(
            sessions,
            self.clock,
            lease_s=lease_s,
            step_newest=self.step_newest,
            incidents=self.incidents,
        )
        self._takeovers: set[asyncio.Task[list[StepResult]]] = set()

    # --- what the bus and the API ask ---------------------------------------

    @property
    def live(self) -> tuple[str, ...]:
        """The live replicas as this one last read them (shared; empty until it has joined)."""
        return self.members.live

    def lock(self, house_id: str) -> asyncio.Lock:
        """The house's lock: its steps, and the recording of its job results, one at a time."""
        return self.locks.lock(house_id)

    def owns(self, house_id: str) -> bool:
        """Whether ``house_id`` is this replica's to ingest (Zenoh), cache and step."""
        return self.members.owns(house_id)

    def hold(self, message: BusMessage) -> None:
        """A Zenoh message of another replica's house: kept, for a takeover, not stored."""
        self.members.hold(message)

    async def samples_arrived(self, house_id: str, newest_s: int) -> None:
        """Called after a batch of samples is committed; never raises.

        Sim clock: returns once the house's newest slot is stepped (in a
        batch with the others that arrived meanwhile) or claimed by another
        replica.
        """
        try:
            if self.settings.clock == "sim":
                await self.sim.arrived(house_id)
            else:
                await self.wall.arrived(house_id, newest_s)
        except Exception as err:
            self.incidents.failed(
                f"samples:{house_id}",
                f"control of {house_id} after new samples",
                from_s(newest_s).isoformat(),
                cause(err),
                exc=err,
            )

    async def plan_now(self, house_id: str) -> int | None:
        """Step the current slot now, if it has not been: the wall clock's slot now, the
        sim clock's newest sample's. Returns the slot, ``None`` if there is none yet."""
        async with self.locks.lock(house_id):
            if self.settings.clock == "wall":
                slot: int | None = self.wall.current_slot_s()
            else:
                slot = await asyncio.to_thread(self._newest_sample_s, house_id)
            if slot is not None:
                await self._step(slot, [house_id])
            return slot

    # --- stepping -----------------------------------------------------------

    async def step(self, house_id: str, slot_s: int) -> StepResult | None:
        async with self.locks.lock(house_id):
            results = await self._step(slot_s, [house_id])
        return results[0] if results else None

    async def step_houses(self, slot_s: int, house_ids: Sequence[str]) -> list[StepResult]:
        """Step ``house_ids`` at ``slot_s`` (those this replica can claim), by batches."""
        results: list[StepResult] = []
        for batch in batches(house_ids):
            async with self.locks.locked(batch):
                results += await self._step(slot_s, batch)
        return results

    async def step_newest(self, house_ids: Sequence[str]) -> list[StepResult]:
        """Step each house's newest sampled slot that has no step yet, by batches."""
        results: list[StepResult] = []
        if self.settings.clock == "sim" and self.settings.sim_job_wait_s > 0:
            await self._jobs_ended(house_ids)
        for batch in batches(house_ids):
            async with self.locks.locked(batch):
                newest = await asyncio.to_thread(self._newest_pending, batch)
                by_slot: dict[int, list[str]] = defaultdict(list)
                for house_id, slot_s in newest.items():
                    by_slot[slot_s].append(house_id)
                for slot_s, ids in by_slot.items():
                    results += await self._step(slot_s, ids)
        return results

    async def _jobs_ended(self, house_ids: Sequence[str]) -> None:
        """Sim clock: wait (at most ``sim_job_wait_s``) until none of ``house_ids`` has a
        re-identification open. On the wall clock a fit ends within the slot it was asked
        in; simulated slots pass faster than a fit runs, and without this wait a house
        would plan on the version it replaces for hours of its time. Before the houses'
        locks are taken: the job's result is recorded under them."""
        deadline = self.clock.now() + self.settings.sim_job_wait_s
        while await asyncio.to_thread(self._with_open_job, house_ids):
            if self.clock.now() >= deadline:
                return
            await self.clock.sleep(0.05)

    def _with_open_job(self, house_ids: Sequence[str]) -> set[str]:
        with self.sessions() as db:
            return repo.houses_with_open_job(db, list(house_ids))

    async def _step(self, slot_s: int, house_ids: Sequence[str]) -> list[StepResult]:
        """The houses' locks are held: claim, step, commit (:class:`StepBatch`), then publish."""
        outcomes = await self.batch.run(slot_s, house_ids)
        return await self.publication.deliver(slot_s, outcomes)

    async def catch_up(self) -> None:
        """Sim clock, at start-up: the slots whose samples arrived while the service was down
        (of its own houses, once it has joined the replicas)."""
        await self.members.join()
        ids = await asyncio.to_thread(self._house_ids)
        await self.step_newest(self.members.mine(ids))

    # --- the replicas (shared: docs/replicas.md) ------------------------------

    async def run(self) -> None:
        """The clock's own loop: the wall clock's slots, or the sim clock's sweep (shared);
        shared, beside it, the replica's lease and the membership."""
        if not self.shared:
            await (self.wall.run() if self.settings.clock == "wall" else self.sim.sweep())
            return
        try:
            try:
                await self.members.join()
            except Exception as err:  # the database not up yet, say: the renewals retry
                self.incidents.failed("replicas", "the replicas' leases", "", cause(err))
            driver = self.wall.run() if self.settings.clock == "wall" else self.sim.sweep()
            await asyncio.gather(self.membership(), driver)
        finally:  # stopped (even while joining): the others take its houses at once
            with contextlib.suppress(Exception):
                await asyncio.to_thread(self.members.leave)

    async def membership(self) -> None:
        """Every third of the lease: renew this replica's lease, read who is live; the
        houses it gains are taken over (:meth:`renew`). On the way out, its row goes, so
        that the others take its houses at once."""
        try:
            while True:
                try:
                    await self.renew()
                except asyncio.CancelledError:
                    raise
                except Exception as err:
                    self.incidents.failed("replicas", "the replicas' leases", "", cause(err))
                else:
                    self.incidents.cleared("replicas", "")
                await self.clock.sleep(self.settings.step_lease_s / 3)
        finally:
            for task in list(self._takeovers):
                task.cancel()
            with contextlib.suppress(Exception):
                await asyncio.to_thread(self.members.leave)

    async def renew(self) -> asyncio.Task[list[StepResult]] | None:
        """One renewal; the takeover of the houses gained, if any, as a task of its own (a
        cold batch of them can outlast a lease, which must be renewed meanwhile)."""
        handover = await self.members.renew()
        if handover is None:
            return None
        self.batch.forget(self.members.owns)  # the houses it lost: their MPCs go with them
        if not handover.gained and not handover.orphaned:
            return None
        log.info("taking over %d house(s)", len(handover.gained))
        task = asyncio.create_task(self.take_over(handover.gained, handover.orphaned))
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
            await self.members.store_held([*house_ids, *orphaned])
            if self.settings.clock != "sim":
                return []
            results = await self.step_newest(house_ids)
        except asyncio.CancelledError:
            raise
        except Exception as err:  # the sweep and the next slot's arrivals step them still
            self.incidents.failed("takeover", "the takeover of houses", "", cause(err), exc=err)
            return []
        self.incidents.cleared("takeover", "")
        return results

    # --- in worker threads ----------------------------------------------------

    def _relearn(self, slot_s: int, house_ids: list[str]) -> dict[str, Exception]:
        """The margins due after the steps of ``slot_s``, for the slot after it."""
        batch = self.batch
        return learn_after_steps(
            self.sessions, batch.version_of, batch.sensor, slot_s + SLOT_S, house_ids
        )

    def _house_ids(self) -> list[str]:
        with self.sessions() as db:
            return repo.house_ids(db)

    def _newest_pending(self, house_ids: Sequence[str]) -> dict[str, int]:
        """Each house's newest sampled slot after its last step (houses with none left out)."""
        with self.sessions() as db:
            newest = repo.newest_samples_s(db, house_ids)
            last = repo.last_steps_s(db, list(newest))
        return {h: s for h, s in newest.items() if s > last.get(h, 0)}

    def _newest_sample_s(self, house_id: str) -> int | None:
        with self.sessions() as db:
            samples = repo.samples_between(db, house_id, 0, FOREVER_S, newest=1)
            return samples[0].time_s if samples else None
