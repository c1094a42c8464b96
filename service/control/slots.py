"""What starts the steps: the wall clock's slots, or the sim clock's arrivals and sweep.

``wall`` (:class:`WallSlots`): at every slot boundary the houses whose
sample is in are stepped, the others when their sample comes or after
``grace_s``; then, until the slot's end, the houses still without a step
and without a live claim (a dead replica's) are taken in batches.

``sim`` (:class:`SimArrivals`): a step runs as soon as the sample of its
slot arrives (a batch of history steps only its newest slot; the older
ones inform the state). Arrivals are gathered into batches; every replica
hears every Zenoh sample and tries, the claim makes one of them step, and
a sweep every third of the lease steps the houses of claims that a dead
replica left.

Both wait on a :class:`~service.control.clock.Clock`, and step through the
callables they are given (this replica's houses picked by ``mine``):
nothing here decides a step or knows a replica's peers.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable, Sequence

from sqlalchemy.orm import Session, sessionmaker

from service.control.clock import Clock
from service.control.incidents import Incidents, cause
from service.control.steps import STEP_BATCH, StepResult
from service.core.series import FOREVER_S, SLOT_S
from service.schemas.common import from_s
from service.store import repo

log = logging.getLogger(__name__)

SLOT_MARGIN_S = 30
"""The wall clock stops taking the slot's steps this long before the slot ends."""

StepHouses = Callable[[int, Sequence[str]], Awaitable[list[StepResult]]]
"""Step these houses at this slot (their locks taken, their steps claimed)."""
StepNewest = Callable[[Sequence[str]], Awaitable[list[StepResult]]]
"""Step each of these houses' newest sampled slot without a step."""
Mine = Callable[[Sequence[str]], list[str]]
"""Those of the houses that are this replica's."""


class WallSlots:
    """The wall clock's slots: each house's step on its sample or after the grace."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        clock: Clock,
        *,
        grace_s: float,
        lease_s: int,
        mine: Mine,
        step_houses: StepHouses,
        incidents: Incidents,
    ):
        self.sessions = sessions
        self.clock = clock
        self.grace_s = grace_s
        self.lease_s = lease_s
        self.mine = mine
        self.step_houses = step_houses
        self.incidents = incidents
        self._waiting: dict[str, int] = {}  # house → the slot awaiting its sample

    def current_slot_s(self) -> int:
        return int(self.clock.now()) // SLOT_S * SLOT_S

    async def run(self) -> None:
        """Fire at every slot boundary, for ever."""
        while True:
            boundary = (int(self.clock.now()) // SLOT_S + 1) * SLOT_S
            await self.clock.sleep_until(boundary)
            try:
                await self.slot(boundary, boundary + SLOT_S - SLOT_MARGIN_S)
            except asyncio.CancelledError:
                raise
            except Exception as err:
                at = from_s(boundary).isoformat()
                self.incidents.failed("slot", "the wall-clock slot", at, cause(err), exc=err)
            else:
                self.incidents.cleared("slot", from_s(boundary).isoformat())

    async def slot(self, slot_s: int, deadline_s: float) -> None:
        """One slot: the houses with their reading in, the others after the grace, then what
        is left (a dead replica's houses, once their claims' leases end) until ``deadline_s``."""
        for house_id in self.mine(await asyncio.to_thread(self._house_ids)):
            self._waiting[house_id] = slot_s
        with_reading = self.mine(await asyncio.to_thread(self._with_reading, slot_s))
        await self._step(slot_s, with_reading)
        await self.clock.sleep_until(slot_s + self.grace_s)
        while self.clock.now() < deadline_s:
            offered = self.mine(await asyncio.to_thread(self._to_step, slot_s))
            if not offered:
                if not await asyncio.to_thread(self._unstepped, slot_s):
                    break  # every house has its step
                # Others own or hold the rest; a dead one's pass to this replica with
                # the membership, or are offered here once their claims' leases end.
                await self.clock.sleep(self.lease_s / 3)
                continue
            await self._step(slot_s, offered[:STEP_BATCH])
        for house_id, waiting in list(self._waiting.items()):
            if waiting == slot_s:
                del self._waiting[house_id]

    async def arrived(self, house_id: str, newest_s: int) -> None:
        """A house's samples up to ``newest_s`` are stored: its step, if the slot awaits it
        and its indoor reading is in (weather alone waits for the grace)."""
        if self._waiting.get(house_id) == newest_s and await asyncio.to_thread(
            self._has_reading, house_id, newest_s
        ):
            await self._step(newest_s, [house_id])

    async def _step(self, slot_s: int, house_ids: Sequence[str]) -> None:
        for house_id in house_ids:  # offered: its sample no longer starts its step
            self._waiting.pop(house_id, None)
        if house_ids:
            await self.step_houses(slot_s, house_ids)

    # --- in worker threads ---------------------------------------------------

    def _house_ids(self) -> list[str]:
        with self.sessions() as db:
            return repo.house_ids(db)

    def _has_reading(self, house_id: str, slot_s: int) -> bool:
        with self.sessions() as db:
            rows = repo.samples_between(db, house_id, slot_s, slot_s + SLOT_S)
            return bool(rows and rows[0].t_in_c is not None)

    def _with_reading(self, slot_s: int) -> list[str]:
        with self.sessions() as db:
            return repo.houses_with_reading(db, slot_s)

    def _to_step(self, slot_s: int) -> list[str]:
        now_s = int(self.clock.now())
        with self.sessions() as db:  # every candidate: this replica's are picked from them
            return repo.houses_to_step(db, slot_s, now_s, 2**31)

    def _unstepped(self, slot_s: int) -> bool:
        """Some house with a model has no step at ``slot_s``, claimed or not."""
        with self.sessions() as db:
            return bool(repo.houses_to_step(db, slot_s, FOREVER_S, 1))


class SimArrivals:
    """The sim clock: steps on arrival, gathered into batches, and the sweep of dead claims."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        clock: Clock,
        *,
        lease_s: int,
        step_newest: StepNewest,
        incidents: Incidents,
    ):
        self.sessions = sessions
        self.clock = clock
        self.lease_s = lease_s
        self.step_newest = step_newest
        self.incidents = incidents
        self._arrived: dict[str, list[asyncio.Future[None]]] = {}
        self._gathering: asyncio.Task[None] | None = None

    async def arrived(self, house_id: str) -> None:
        """Return once the house's newest slot is stepped (in a batch with the others that
        arrived meanwhile) or claimed by another replica; raises what the batch raised."""
        done = asyncio.get_running_loop().create_future()
        self._arrived.setdefault(house_id, []).append(done)
        if self._gathering is None or self._gathering.done():
            self._gathering = asyncio.create_task(self._step_arrivals())
        await done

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

    async def sweep(self) -> None:
        """Shared: every third of the lease, step what dead replicas' claims left."""
        while True:
            await self.clock.sleep(self.lease_s / 3)
            try:
                await self.sweep_once()
            except asyncio.CancelledError:
                raise
            except Exception as err:
                self.incidents.failed("sweep", "the sweep of abandoned steps", "", cause(err))
            else:
                self.incidents.cleared("sweep", "")

    async def sweep_once(self) -> list[StepResult]:
        ids = await asyncio.to_thread(self._abandoned)
        if not ids:
            return []
        log.info("taking over the steps of %d house(s) left by a replica", len(ids))
        return await self.step_newest(ids)

    def _abandoned(self) -> list[str]:
        now_s = int(self.clock.now())
        with self.sessions() as db:
            return repo.abandoned_claims(db, now_s)
