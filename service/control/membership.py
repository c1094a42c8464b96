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
"""

from __future__ import annotations

import functools
import hashlib
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Generic, TypeVar

T = TypeVar("T")

HELD_PER_HOUSE = 16
"""Messages of a house kept for its owner's takeover (the newest)."""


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

    def hold(self, house_id: str, message: T, now: float | None = None) -> None:
        at = time.monotonic() if now is None else now
        with self._guard:
            queue = self._held.get(house_id)
            if queue is None:
                queue = self._held[house_id] = deque(maxlen=HELD_PER_HOUSE)
            queue.append((at, message))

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

    def prune(self, now: float | None = None) -> None:
        """Forget what is older than ``keep_s``: its owner has stored it or died long ago."""
        limit = (time.monotonic() if now is None else now) - self.keep_s
        with self._guard:
            for house_id in list(self._held):
                queue = self._held[house_id]
                while queue and queue[0][0] < limit:
                    queue.popleft()
                if not queue:
                    del self._held[house_id]
