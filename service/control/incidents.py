"""What is failing now: each failure logged once when it starts and once when it clears.

A long-running loop that logs every tick of a persistent failure buries it;
one that only counts failures never says it is well again. An incident has a
key (what failed: ``step:house``, ``mpc:house``, ``publish:house``, ``slot``):
:meth:`Incidents.failed` logs the first failure of a key with its cause and
counts the repeats silently, :meth:`Incidents.cleared` logs the recovery
with how many slots it lasted. ``/health`` shows the open ones.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass


@dataclass(slots=True)
class Incident:
    what: str
    since: str
    cause: str
    repeats: int = 0


class Incidents:
    """The open incidents of one process; used from its event loop only."""

    def __init__(self, logger: logging.Logger):
        self.log = logger
        self._open: dict[str, Incident] = {}

    def failed(
        self, key: str, what: str, at: str, cause: str, *, exc: BaseException | None = None
    ) -> None:
        """``what`` failed at ``at`` (a slot time) because of ``cause``: logged if it is new."""
        incident = self._open.get(key)
        if incident is not None:
            incident.repeats += 1
            self.log.debug("%s still failing at %s: %s", what, at, cause)
            return
        self._open[key] = Incident(what, at, cause)
        self.log.error("%s failed at %s: %s", what, at, cause, exc_info=exc)

    def cleared(self, key: str, at: str) -> None:
        """``key`` worked at ``at``: logs the recovery of an open incident."""
        incident = self._open.pop(key, None)
        if incident is not None:
            self.log.warning(
                "%s recovered at %s (failing since %s, %d repeat(s))",
                incident.what,
                at,
                incident.since,
                incident.repeats,
            )

    def alarms(self) -> list[str]:
        return [f"{i.what} failing since {i.since}: {i.cause}" for i in self._open.values()]

    def __len__(self) -> int:
        return len(self._open)


def cause(err: BaseException) -> str:
    """An exception as an incident's cause: its type and message."""
    return f"{type(err).__name__}: {err}"
