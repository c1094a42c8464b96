"""Which replica a house belongs to: rendezvous hashing over the live replicas.

Each replica keeps a lease row in ``replicas`` (renewed every third of
the lease); a house belongs to the live replica with the highest weight
``hash(replica, house)`` (highest-random-weight hashing). Every replica
computes the same owner from the same list, with no coordinator, and when
a replica joins or leaves only the houses it gains or loses move (about a
1/R share), the others stay where their caches are.

A replica ingests, caches and steps its own houses. A Zenoh sample of a
house it does not own is kept here for a while (:class:`Held`): if the
owner dies before storing it, the replica that takes the house over stores
it then. The step claims stay the proof against a double step, so two
replicas that briefly disagree on the membership may both try a house,
and one of them steps it.

A replica killed and started again (a crash, a ``systemctl restart``)
comes back under a new name, while its old lease runs on: on joining, a
replica removes the rows of replicas of its own host whose process is
gone (:func:`gone_from_this_host`), so that their houses pass at once
rather than a lease later. Only the same pid namespace is judged (a
restarted container has a new one, and waits for the lease).

:class:`Membership` is one replica's side of all this: its lease, the live
set as it last read it, ownership, the held messages, and what a renewal
changed (:class:`Handover`: the houses gained, the held messages to
store). It steps nothing: the service takes over the houses it is handed.
The renewal also prunes the step claims whose lease ended long ago
(:data:`CLAIMS_KEPT_LEASES`).
"""

from __future__ import annotations

import asyncio
import functools
import hashlib
import logging
import os
import threading
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, Literal, TypeVar

from sqlalchemy.orm import Session, sessionmaker

from service.control.clock import Clock
from service.control.ingest import store_messages
from service.schemas.bus import BusMessage, MeasurementMessage, PriceMessage
from service.store import repo

T = TypeVar("T")
log = logging.getLogger(__name__)

HELD_PER_HOUSE = 16
"""Messages of a house kept for its owner's takeover (the newest)."""
REPLICAS_KEPT_LEASES = 10
"""A replica's row is pruned this many leases after its lease ended."""
CLAIMS_KEPT_LEASES = 10
"""A step claim is pruned this many leases after its lease ended: by then the sweep (every
third of a lease) has taken it over, or its slot is long stepped or past."""


def weight(replica: str, house_id: str) -> int:
    """The rendezvous weight of ``house_id`` on ``replica``: 64 bits of BLAKE2b."""
    digest = hashlib.blake2b(f"{replica}\0{house_id}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner_of(house_id: str, replicas: Sequence[str]) -> str:
    """The live replica that ``house_id`` belongs to ('' when none is known)."""
    if not replicas:
        return ""
    if len(replicas) == 1:
        return replicas[0]
    return max(replicas, key=lambda r: (weight(r, house_id), r))


def process_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs in this process's pid namespace (another user's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@functools.cache
def namespace_key() -> str:
    """4 hex digits of this machine's boot and this process's pid namespace.

    Two processes with the same key see the same pids: a pid that is gone is
    gone for both. A container started again gets a new pid namespace (and
    so a new key), and a machine a new boot id.
    """
    parts = []
    for read, path in (
        (Path.read_text, "/proc/sys/kernel/random/boot_id"),
        (os.readlink, "/proc/self/ns/pid"),
    ):
        try:
            parts.append(str(read(Path(path))))
        except OSError:
            parts.append("")
    return hashlib.blake2b("\0".join(parts).encode(), digest_size=2).hexdigest()


def gone_from_this_host(
    names: Iterable[str],
    me: str,
    alive: Callable[[int], bool] = process_alive,
) -> list[str]:
    """The replicas among ``names`` whose process, on this host, is gone.

    Names are ``host:pid:tag`` (:func:`service.control.jobs.replica_id`), the
    tag's first 4 hex digits the :func:`namespace_key`. Only a name of this
    host and namespace is judged (``me``'s host and key): another
    namespace's pids are not this one's to look up. A name with this
    process's own pid but another tag is a predecessor (pids are reused); a
    pid some other process took since is kept, and its lease ends it.
    """
    ours = me.rsplit(":", 2)
    if len(ours) != 3:
        return []  # a name given by hand: nothing to judge others by
    host, tag = ours[0], ours[2]
    mine = os.getpid()
    gone = []
    for name in names:
        parts = name.rsplit(":", 2)
        if name == me or len(parts) != 3 or parts[0] != host or not parts[1].isdigit():
            continue
        if parts[2][:4] != tag[:4]:
            continue
        pid = int(parts[1])
        if pid == mine or not alive(pid):
            gone.append(name)
    return gone


def owned(house_ids: Iterable[str], replica: str, replicas: Sequence[str]) -> list[str]:
    """Those of ``house_ids`` that belong to ``replica`` among ``replicas``."""
    return [h for h in house_ids if owner_of(h, replicas) == replica]


class Held(Generic[T]):
    """Other replicas' houses' messages, kept ``keep_s`` seconds, for a takeover.

    Bounded: the newest :data:`HELD_PER_HOUSE` of a house, and nothing older
    than ``keep_s`` once :meth:`prune` runs (every heartbeat). What its owner
    stored already is stored again on a takeover: the samples' upsert makes
    that harmless (forecasts and prices are stored only if nothing newer
    was). Held from the bus's worker threads, taken and pruned on the event
    loop: under a lock.
    """

    def __init__(self, keep_s: float):
        self.keep_s = keep_s
        self._held: dict[str, deque[tuple[float, T]]] = {}
        self._guard = threading.Lock()

    def __len__(self) -> int:
        with self._guard:
            return sum(len(q) for q in self._held.values())

    def hold(self, house_id: str, message: T, now: float) -> None:
        with self._guard:
            queue = self._held.get(house_id)
            if queue is None:
                queue = self._held[house_id] = deque(maxlen=HELD_PER_HOUSE)
            queue.append((now, message))

    def houses(self) -> list[str]:
        """The houses with messages held."""
        with self._guard:
            return list(self._held)

    def take(self, house_ids: Iterable[str]) -> dict[str, list[T]]:
        """The messages held of ``house_ids``, oldest first; they are held no more."""
        taken: dict[str, list[T]] = {}
        with self._guard:
            for house_id in house_ids:
                queue = self._held.pop(house_id, None)
                if queue:
                    taken[house_id] = [m for _, m in queue]
        return taken

    def prune(self, now: float) -> None:
        """Forget what is older than ``keep_s``: its owner has stored it or died long ago."""
        limit = now - self.keep_s
        with self._guard:
            for house_id in list(self._held):
                queue = self._held[house_id]
                while queue and queue[0][0] < limit:
                    queue.popleft()
                if not queue:
                    del self._held[house_id]


@dataclass(frozen=True, slots=True)
class Handover:
    """What a renewal that changed the live set hands this replica."""

    gained: list[str]
    """Houses that are this replica's now and were another's."""
    orphaned: list[str]
    """Houses of a departed replica that passed to another: their held messages are stored."""


class Membership:
    """One replica's lease, the live replicas as it last read them, and what it owns.

    Shared (PostgreSQL) only; otherwise (SQLite, one replica) it owns every
    house and holds nothing. Until it has joined it owns every house too:
    the step claims keep a step single meanwhile.
    """

    def __init__(
        self,
        sessions: sessionmaker[Session],
        replica: str,
        lease_s: int,
        clock: Clock,
        *,
        shared: bool,
    ):
        self.sessions = sessions
        self.replica = replica
        self.lease_s = lease_s
        self.clock = clock
        self.shared = shared
        self.live: tuple[str, ...] = ()
        self.held: Held[tuple[int, BusMessage]] = Held(3 * lease_s)
        self._known: set[str] | None = None  # the houses' ids as of the last renewal
        # A renewal still running in its thread when the replica stops must not write its
        # row back after it has left: the two take turns, and a renewal after leaving is none.
        self._turns = threading.Lock()
        self._left = False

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
        are the owner's to count as dropped, not everyone's to keep. Its
        stamp is the store's (``repo.now_s``), as are those it is compared
        with on a takeover (:meth:`store_held`).
        """
        if self._known is None or message.house in self._known:
            self.held.hold(message.house, (repo.now_s(), message), now=self.clock.now())

    async def join(self) -> None:
        """Write this replica's lease and read the live replicas (once, at start-up)."""
        if self.shared and not self.live:
            await self.renew()

    async def renew(self) -> Handover | None:
        """Renew the lease, read the live replicas: what passed to this replica if the live set
        changed (``None`` if it did not, or on joining, when its houses' samples are stored
        already, or held by the others)."""
        if not self.shared:
            return None
        live = tuple(await asyncio.to_thread(self._renew))
        before = self.live
        self.held.prune(self.clock.now())
        if live == before:
            return None
        self.live = live
        log.info("replicas live: %d (%s)", len(live), ", ".join(live))
        if not before:
            return None
        ids = sorted(self._known or ())
        gained = [h for h in self.mine(ids) if owner_of(h, before) != self.replica]
        # What it held of a departed replica's houses, whoever owns them now (a replica
        # joining in its place holds nothing of them): stored here, with the takeover.
        departed = set(before) - set(live)
        orphaned = [
            h for h in self.held.houses() if owner_of(h, before) in departed and not self.owns(h)
        ]
        return Handover(gained, orphaned)

    def leave(self) -> None:
        """Delete this replica's row (in a worker thread): the others take its houses at once."""
        with self._turns:
            with self.sessions.begin() as db:
                repo.remove_replica(db, self.replica)
            self._left = True

    async def store_held(self, house_ids: Sequence[str]) -> None:
        """Store what it held of ``house_ids``: the samples all (their upsert makes a repeat
        harmless), a forecast or prices only if nothing of that house was stored since it
        came (a correction over REST, say, is not overwritten)."""
        held = self.held.take(house_ids)
        if held:
            await asyncio.to_thread(self._store, [m for entries in held.values() for m in entries])

    def _renew(self) -> list[str]:
        with self._turns:
            return list(self.live) if self._left else self._renew_lease()

    def _renew_lease(self) -> list[str]:
        now = int(self.clock.now())
        with self.sessions.begin() as db:
            repo.prune_replicas(db, now - REPLICAS_KEPT_LEASES * self.lease_s)
            repo.prune_ended_step_claims(db, now - CLAIMS_KEPT_LEASES * self.lease_s)
            live = repo.renew_replica(db, self.replica, now, self.lease_s)
            self._known = set(repo.house_ids(db))
            if not self.live:  # joining: a predecessor killed on this host passes on now
                gone = gone_from_this_host(live, self.replica)
                for name in gone:
                    log.info("replica %s of this host is gone: its houses pass on", name)
                    repo.remove_replica(db, name)
                live = [name for name in live if name not in gone]
        return live

    def _store(self, held: list[tuple[int, BusMessage]]) -> None:
        with self.sessions.begin() as db:
            messages = [
                message
                for received_s, message in held
                if isinstance(message, MeasurementMessage)
                or not repo.stored_since(db, message.house, _kind_of(message), received_s)
            ]
            stored = store_messages(db, messages)
        for i in stored.unknown:  # its house deleted meanwhile, say
            log.warning("a held message of %s not stored: no such house", messages[i].house)
        for i, why in [*stored.unstorable, *stored.busy]:
            log.warning("a held message of %s not stored: %s", messages[i].house, why)


def _kind_of(message: BusMessage) -> Literal["forecast", "prices"]:
    return "prices" if isinstance(message, PriceMessage) else "forecast"
