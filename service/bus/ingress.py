"""What every bus does with a payload once its transport has it: the part Zenoh and MQTT share.

A transport's callbacks (Zenoh's threads, the MQTT client's network thread)
only hand ``(kind, key, payload)`` on (:meth:`Ingress.hand_on`); from there
one path, whatever the transport, decodes the payload by the rules of REST
(:func:`decode_payload`), counts and logs what it drops, stores what it
keeps (what has piled up in one transaction) and starts the houses' steps.
The commands each step publishes are signed here too, with one secret for
every transport (:meth:`Ingress.signed`). While the database does not answer
(down, restarting, its connections gone), what could not be stored is kept in
memory, up to :data:`KEPT_MAX` messages, and stored before anything newer
once it answers again; past that bound the oldest are dropped, counted with
their reason: a bus message is stored or counted, never lost in silence.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import time
from collections import Counter, deque
from collections.abc import Callable

from pydantic import ValidationError
from sqlalchemy.exc import PendingRollbackError
from sqlalchemy.orm import Session, sessionmaker

from service.bus.signing import house_key, sign
from service.control.ingest import Stored, store_messages
from service.control.service import ControlService
from service.observability.metrics import IngestPath, record_drop, record_samples
from service.schemas.bus import CommandMessage, ForecastMessage, MeasurementMessage, PriceMessage
from service.schemas.rest import batch_too_long, prices_refused
from service.settings import Settings
from service.store.db import unavailable_cause

log = logging.getLogger(__name__)

STORE_ATTEMPTS = 5
STORE_RETRY_S = 0.05
"""A busy database's first pause before a batch's messages are stored again; doubled each time
(0.75 s in all)."""
MAX_COALESCED = 200
"""Messages stored in one transaction at most, when they pile up."""
MAX_HOUSES_COUNTED = 10_000
"""Houses whose dropped payloads are counted each apart (all are counted by reason)."""
KEPT_MAX = 10_000
"""Bus messages kept while the database does not answer; past it the oldest are dropped."""
KEPT_RETRY_S = (0.25, 5.0)
"""The first pause before kept messages are stored again, and the longest (doubling)."""

Message = MeasurementMessage | ForecastMessage | PriceMessage
MODELS: dict[str, type[Message]] = {
    "measurements": MeasurementMessage,
    "forecast": ForecastMessage,
    "prices": PriceMessage,
}
"""The kinds a bus takes in: the last level of their keys (``{prefix}/{house}/{kind}``)."""

ANOTHER_HOUSE = "the payload names another house than its key"
TOO_LONG = "too many samples"
DATABASE_AWAY = "the database was unavailable too long"

Item = tuple[IngestPath, str, str, bytes]
"""A payload handed on: its transport, kind, key (or topic) and bytes."""
Request = Callable[[], None]
"""Work a transport hands on besides payloads (a Zenoh query): run in a worker thread."""


def _kind(message: Message) -> str:
    if isinstance(message, MeasurementMessage):
        return "measurements"
    return "forecast" if isinstance(message, ForecastMessage) else "prices"


def decode_payload(
    kind: str, key: str, payload: bytes, max_batch: int
) -> tuple[Message | None, str | None]:
    """``(message, None)``, or ``(None, why)``: never an exception, whatever the bytes.

    The rules are those of REST: the same models, the batch limit
    ``max_batch``. A payload whose house is not its key's
    (``heatmpc/{house}/...``, a Zenoh key or an MQTT topic) is refused: one
    house's keys cannot carry another's data.
    """
    try:
        message: Message = MODELS[kind].model_validate_json(payload)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        return None, f"{where}: {first['msg']}" if where else first["msg"]
    parts = key.split("/")
    if len(parts) < 2 or message.house != parts[-2]:
        return None, ANOTHER_HOUSE
    if isinstance(message, MeasurementMessage):
        too_long = batch_too_long(len(message.samples), max_batch)
        if too_long is not None:
            return None, f"{TOO_LONG}: {too_long}"
    if isinstance(message, PriceMessage):
        refused = prices_refused(message.prices)
        if refused is not None:
            return None, f"{'.'.join(str(p) for p in refused[0])}: {refused[1]}"
    return message, None


def database_away(err: BaseException) -> str | None:
    """Why the database did not take a batch, if it was away rather than the batch at fault.

    Besides what :func:`~service.store.db.unavailable_cause` says, a transaction whose
    connection the server ended mid-way (``pg_ctl stop``, a restart) fails at its commit with
    SQLAlchemy's ``PendingRollbackError``: the statement that met the end was caught by the
    batch's SAVEPOINT, which left the transaction unusable. A statement's own fault never
    comes out as that: :func:`store_messages` reports it for its message.
    """
    if isinstance(err, PendingRollbackError):
        return "the connection was lost within the transaction"
    return unavailable_cause(err)


def command_secret(settings: Settings) -> bytes:
    """The secret every house's command key is derived from; without one, a key of this run."""
    if settings.command_secret is not None:
        return settings.command_secret.get_secret_value().encode()
    log.warning(
        "no command_secret (HEATMPC_COMMAND_SECRET) set: commands are signed with a key "
        "of this run only, which no gateway holds, so no gateway applies them"
    )
    return secrets.token_bytes(32)


class Ingress:
    """The service's side of every bus: payloads in, decoded, counted, stored, stepped."""

    def __init__(
        self,
        settings: Settings,
        sessions: sessionmaker[Session],
        control: ControlService,
        loop: asyncio.AbstractEventLoop,
    ):
        self.settings = settings
        self.sessions = sessions
        self.control = control
        self.loop = loop
        self.queue: asyncio.Queue[Item | Request] = asyncio.Queue()
        self.dropped: Counter[str] = Counter()  # by reason
        self._dropped_by_house: dict[str, Counter[str]] = {}
        self.secret = command_secret(settings)
        self._keys: dict[str, bytes] = {}
        self.received = 0
        self._steps: set[asyncio.Task[None]] = set()
        self._waiting: dict[str, int] = {}  # house → newest slot, for a step not yet started
        # What the database did not answer for, oldest first, and the pause before a retry.
        self._kept: deque[tuple[IngestPath, str, Message]] = deque()
        self._retry_s: float | None = None

    # A transport's threads: hand on, nothing else.
    def hand_on(self, path: IngestPath, kind: str, key: str, payload: bytes) -> None:
        """Queue a payload of ``kind`` received on ``key`` over ``path``; from any thread."""
        self.loop.call_soon_threadsafe(self.queue.put_nowait, (path, kind, key, payload))

    def hand_on_request(self, request: Request) -> None:
        """Queue work to run in a worker thread in turn with the payloads; from any thread."""
        self.loop.call_soon_threadsafe(self.queue.put_nowait, request)

    def drop(self, kind: str, key: str, why: str) -> None:
        """Count a payload dropped for ``kind`` (the reason), by house; log the first."""
        self.dropped[kind] += 1
        record_drop(kind)
        parts = key.split("/")
        house = parts[-2] if len(parts) >= 2 else ""
        # Keys are the sender's to choose: the houses counted apart are bounded.
        if house in self._dropped_by_house or len(self._dropped_by_house) < MAX_HOUSES_COUNTED:
            self._dropped_by_house.setdefault(house, Counter())[kind] += 1
        if self.dropped[kind] == 1:
            log.warning("dropped a %s payload on %s: %s (counted from now on)", kind, key, why)

    def dropped_of(self, house_id: str) -> dict[str, int]:
        """The payloads dropped on the keys of ``house_id``, by reason."""
        return dict(self._dropped_by_house.get(house_id, {}))

    async def consume(self) -> None:
        """Take what the callbacks handed on; what has piled up is stored in one transaction."""
        while True:
            items = await self._take()
            messages: list[tuple[IngestPath, str, Message]] = []
            for item in items:
                if callable(item):
                    try:
                        await asyncio.to_thread(item)
                    except Exception:
                        log.exception("answering a request on the bus failed")
                    continue
                path, kind, key, payload = item
                try:
                    message = self._decode(kind, key, payload)
                except Exception:
                    log.exception("handling a %s message on %s failed", kind, key)
                    continue
                if message is not None:
                    messages.append((path, key, message))
            if self._kept:  # stored before what came after them
                messages = [*self._kept, *messages]
                self._kept.clear()
            if not messages:
                continue
            try:
                newest = await asyncio.to_thread(self._store, messages)
            except Exception as err:
                cause = database_away(err)
                if cause is None:  # not the database's absence: a retry would fail again
                    log.exception("storing %d bus message(s) failed", len(messages))
                    for _, key, message in messages:
                        self.drop(f"unstorable {_kind(message)}", key, repr(err))
                else:
                    self._keep(messages, cause)
                continue
            if self._retry_s is not None:
                log.info("the database answers again: the bus messages kept meanwhile are stored")
                self._retry_s = None
            # Houses step side by side (each under its own lock) while the next batch is
            # stored. One step waiting per house is enough: it takes the newest slot.
            for house_id, slot_s in newest.items():
                waiting = self._waiting.get(house_id)
                self._waiting[house_id] = max(slot_s, waiting or slot_s)
                if waiting is None:
                    task = asyncio.create_task(self._step(house_id))
                    self._steps.add(task)
                    task.add_done_callback(self._steps.discard)

    async def _take(self) -> list[Item | Request]:
        """What has piled up: at least one item, or with messages kept, whatever came during
        the pause (perhaps nothing), so that the database is tried once a pause while away."""
        if self._retry_s is None:
            items = [await self.queue.get()]
        else:
            await asyncio.sleep(self._retry_s)
            items = []
            self._retry_s = min(2 * self._retry_s, KEPT_RETRY_S[1])
        while len(items) < MAX_COALESCED and not self.queue.empty():
            items.append(self.queue.get_nowait())
        return items

    def _keep(self, messages: list[tuple[IngestPath, str, Message]], cause: str) -> None:
        """Keep ``messages`` for when the database answers; past :data:`KEPT_MAX`, drop the
        oldest, counted by reason."""
        if self._retry_s is None:
            log.warning(
                "the database is unavailable (%s): bus messages are kept, %d at most, and "
                "stored once it answers",
                cause,
                KEPT_MAX,
            )
            self._retry_s = KEPT_RETRY_S[0]
        self._kept.extend(messages)
        while len(self._kept) > KEPT_MAX:
            _, key, message = self._kept.popleft()
            self.drop(f"{_kind(message)} unstored, database unavailable", key, DATABASE_AWAY)

    @property
    def kept(self) -> int:
        """Bus messages kept until the database answers."""
        return len(self._kept)

    async def _step(self, house_id: str) -> None:
        async with self.control.lock(house_id):  # once the house's running step is done
            slot_s = self._waiting.pop(house_id)  # what comes from now on needs a new step
        await self.control.samples_arrived(house_id, slot_s)

    async def drain(self) -> None:
        """Let the steps already started finish (and publish) before the buses close."""
        await asyncio.gather(*self._steps, return_exceptions=True)

    def _decode(self, kind: str, key: str, payload: bytes) -> Message | None:
        message, why = decode_payload(kind, key, payload, self.settings.max_batch)
        if message is None:
            if why == ANOTHER_HOUSE:
                reason = f"{kind} of another house"
            elif str(why).startswith(TOO_LONG):
                reason = f"{kind} with {TOO_LONG}"
            else:
                reason = f"malformed {kind}"
            self.drop(reason, key, str(why))
        return message

    def _store(self, messages: list[tuple[IngestPath, str, Message]]) -> dict[str, int]:
        """Store decoded messages in one transaction; the newest measured slot per house.

        Another replica's houses are held, not stored (:meth:`ControlService.hold`), once
        the database has taken the others: messages kept while it was away come back here,
        and ownership may have changed meanwhile.
        """
        owned = [self.control.owns(message.house) for _, _, message in messages]
        mine = [m for m, own in zip(messages, owned, strict=True) if own]
        stored = self._store_retrying([m for _, _, m in mine])
        for (_, _, message), own in zip(messages, owned, strict=True):
            if not own:
                self.control.hold(message)
        for i in stored.unknown:
            _, key, message = mine[i]
            self.drop(f"{_kind(message)} of an unknown house", key, f"no house {message.house!r}")
        for i, why in [*stored.unstorable, *stored.busy]:
            _, key, message = mine[i]
            self.drop(f"unstorable {_kind(message)}", key, why)
        for i in stored.stored:
            path, _, message = mine[i]
            if isinstance(message, MeasurementMessage):
                record_samples(path, len(message.samples))
            self.received += 1
        return stored.newest

    def _store_retrying(self, messages: list[Message]) -> Stored:
        """:func:`store_messages` in a transaction; the messages the database was too busy for
        (SQLite's ``database is locked``) again, in a transaction of their own, after a pause.

        Before the next batch is taken, so that a house's prices published before its readings
        are stored before the step those readings start (a price message dropped under load
        once left a house a day of prices short). Still busy after :data:`STORE_ATTEMPTS`:
        dropped as unstorable.
        """
        out = Stored()
        todo = list(range(len(messages)))
        for attempt in range(STORE_ATTEMPTS):
            if attempt:
                time.sleep(STORE_RETRY_S * 2 ** (attempt - 1))
            with self.sessions.begin() as db:
                stored = store_messages(db, [messages[i] for i in todo])
            for house, slot_s in stored.newest.items():
                out.newest[house] = max(slot_s, out.newest.get(house, slot_s))
            out.stored += [todo[i] for i in stored.stored]
            out.unknown += [todo[i] for i in stored.unknown]
            out.unstorable += [(todo[i], why) for i, why in stored.unstorable]
            out.busy = [(todo[i], why) for i, why in stored.busy]
            todo = [i for i, _ in out.busy]
            if not todo:
                break
        return out

    def command_key(self, house_id: str) -> bytes:
        key = self._keys.get(house_id)
        if key is None:
            key = self._keys[house_id] = house_key(self.secret, house_id)
        return key

    def signed(self, command: CommandMessage) -> CommandMessage:
        """``command`` signed with its house's key, as every transport publishes it."""
        return sign(command, self.command_key(command.house))
