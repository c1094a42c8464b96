"""The time the control wing goes by: the wall's, or one a test moves by hand.

Every reading of the time that decides what the control wing does (a slot
boundary, the grace, a lease, the age of a held message) and every wait
for time to pass goes through a :class:`Clock`. The service runs on
:class:`WallClock`; a test runs on :class:`ManualClock`, which moves only
when told, so that a lease of a minute ends without a minute's wait.
Times are UTC seconds since the epoch.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from collections.abc import Coroutine
from typing import Any, Protocol, TypeVar

T = TypeVar("T")


class Clock(Protocol):
    def now(self) -> float:
        """Seconds since the epoch."""
        ...

    async def sleep_until(self, at_s: float) -> None:
        """Return once ``now() >= at_s`` (at once if it is already)."""
        ...

    async def sleep(self, delay_s: float) -> None:
        """Return ``delay_s`` seconds later."""
        ...


class WallClock:
    """The machine's clock (kept in sync with NTP across replicas: docs/replicas.md)."""

    def now(self) -> float:
        return time.time()

    async def sleep_until(self, at_s: float) -> None:
        await asyncio.sleep(max(0.0, at_s - time.time()))

    async def sleep(self, delay_s: float) -> None:
        await asyncio.sleep(max(0.0, delay_s))


class ManualClock:
    """A clock that stands still until it is moved (:meth:`advance`, :meth:`drive`).

    Its sleepers are woken in the order of their times, those of one time in
    the order they slept. Used from one event loop; :meth:`now` may be read
    from worker threads.
    """

    def __init__(self, start_s: float):
        self._now = float(start_s)
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._asleep: dict[asyncio.Future[None], asyncio.Task[Any] | None] = {}
        self._order = itertools.count()
        self._changed: asyncio.Event | None = None
        self.woken = 0
        """How many sleeps have ended by the clock's moving (a count tests assert on)."""

    def now(self) -> float:
        return self._now

    async def sleep_until(self, at_s: float) -> None:
        if at_s <= self._now:
            await asyncio.sleep(0)  # a sleep always yields, as the wall clock's does
            return
        future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (at_s, next(self._order), future))
        self._asleep[future] = asyncio.current_task()
        self._signal()
        try:
            await future
        finally:
            self._asleep.pop(future, None)

    async def sleep(self, delay_s: float) -> None:
        await self.sleep_until(self._now + delay_s)

    def sleepers(self) -> int:
        """How many sleeps are waiting for the clock to move."""
        return sum(1 for f in self._asleep if not f.done())

    def next_wake_s(self) -> float | None:
        """The earliest time a sleeper waits for (``None``: nobody sleeps)."""
        self._drop_ended()
        return self._sleepers[0][0] if self._sleepers else None

    def advance(self, delay_s: float) -> None:
        """Move ``delay_s`` seconds on; the sleeps that end by then are woken."""
        self.advance_to(self._now + delay_s)

    def advance_to(self, at_s: float) -> None:
        if at_s < self._now:
            raise ValueError(f"a clock does not go back: {at_s} is before {self._now}")
        self._now = at_s
        while self._sleepers and self._sleepers[0][0] <= at_s:
            _, _, future = heapq.heappop(self._sleepers)
            if not future.done():
                future.set_result(None)
                self.woken += 1
            self._asleep.pop(future, None)

    async def drive(self, main: Coroutine[Any, Any, T], *beside: Coroutine[Any, Any, Any]) -> T:
        """Run ``main`` (and ``beside`` it, loops such as a replica's renewals) to its end,
        moving the clock to the next sleeper's time whenever every one of them sleeps on
        it; ``beside`` is cancelled when ``main`` ends. Time never moves while one of them
        works (in a worker thread, say), so a slot's deadline cannot pass mid-batch."""
        self._changed = changed = asyncio.Event()
        task = asyncio.ensure_future(main)
        others = [asyncio.ensure_future(c) for c in beside]
        watched = [task, *others]
        for t in watched:
            t.add_done_callback(lambda _: changed.set())
        try:
            while not task.done():
                changed.clear()
                if self._all_asleep(watched) and (at_s := self.next_wake_s()) is not None:
                    self.advance_to(at_s)
                    await asyncio.sleep(0)
                    continue
                await changed.wait()
            return task.result()
        finally:
            for t in watched:
                t.cancel()
            await asyncio.gather(*watched, return_exceptions=True)
            self._changed = None

    def _all_asleep(self, tasks: list[asyncio.Task[Any]]) -> bool:
        sleeping = {t for f, t in self._asleep.items() if not f.done()}
        return all(t.done() or t in sleeping for t in tasks)

    def _drop_ended(self) -> None:
        while self._sleepers and self._sleepers[0][2].done():  # cancelled sleeps
            heapq.heappop(self._sleepers)

    def _signal(self) -> None:
        if self._changed is not None:
            self._changed.set()
