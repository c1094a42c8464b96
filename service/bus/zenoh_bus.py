"""Zenoh: measurements and forecasts in, commands and plans out, status on request.

Keys under the prefix (default ``heatmpc``), per house:
``{prefix}/{house}/measurements``, ``…/forecast`` and ``…/prices`` (subscribed),
``…/command`` and ``…/plan`` (published each step), ``…/status`` (a
queryable). Payloads are JSON of the models in :mod:`service.schemas.bus`.

Zenoh calls the callbacks on its own threads, where blocking work is
forbidden: they only hand the sample (or the query) to the service's queue.
Payloads are held to the rules of REST (the same models and the same batch
limit); one that breaks them, or whose house does not match its key, is
counted by reason and house (``/health``, status), logged once per reason,
and dropped. Each command is signed with its house's key
(:mod:`service.bus.signing`) as it is published.

Safe by default: a session given no endpoint listens on loopback only (a
client not at all), and the start-up log says where it listens.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import secrets
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import zenoh
from pydantic import ValidationError
from sqlalchemy.orm import Session, sessionmaker

from service.bus.signing import house_key, sign
from service.control.ingest import Stored, store_messages
from service.control.service import ControlService
from service.control.status import house_status
from service.control.steps import StepResult
from service.io.timeseries import format_time
from service.observability.metrics import record_drop, record_samples
from service.schemas.bus import ForecastMessage, MeasurementMessage, PriceMessage
from service.schemas.rest import batch_too_long, prices_refused
from service.settings import Settings
from service.store.models import House

log = logging.getLogger(__name__)
MAX_COALESCED = 200
"""Messages stored in one transaction at most, when they pile up."""
MAX_HOUSES_COUNTED = 10_000
"""Houses whose dropped payloads are counted each apart (all are counted by reason)."""


Message = MeasurementMessage | ForecastMessage | PriceMessage
MODELS: dict[str, type[Message]] = {
    "measurements": MeasurementMessage,
    "forecast": ForecastMessage,
    "prices": PriceMessage,
}


def _kind(message: Message) -> str:
    if isinstance(message, MeasurementMessage):
        return "measurements"
    return "forecast" if isinstance(message, ForecastMessage) else "prices"


ANOTHER_HOUSE = "the payload names another house than its key"


TOO_LONG = "too many samples"


def decode_payload(
    kind: str, key: str, payload: bytes, max_batch: int
) -> tuple[Message | None, str | None]:
    """``(message, None)``, or ``(None, why)``: never an exception, whatever the bytes.

    The rules are those of REST: the same models, the batch limit
    ``max_batch``. A payload whose house is not its key's
    (``heatmpc/{house}/...``) is refused: one house's keys cannot carry
    another's data.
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


def zenoh_config(settings: Settings) -> zenoh.Config:
    """The service's Zenoh configuration, from its settings."""
    password = settings.zenoh_password
    return make_config(
        settings.zenoh_mode,
        listen=settings.zenoh_listen,
        connect=settings.zenoh_connect,
        multicast=settings.zenoh_multicast_scouting,
        file=settings.zenoh_config_file,
        user=settings.zenoh_user,
        password=None if password is None else password.get_secret_value(),
    )


LOOPBACK = ["tcp/127.0.0.1:0"]
"""Where a peer or router listens when nobody named an endpoint: this machine only."""
USER_ENV, PASSWORD_ENV = "HEATMPC_ZENOH_USER", "HEATMPC_ZENOH_PASSWORD"


def make_config(
    mode: str,
    *,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    multicast: bool = False,
    file: Path | None = None,
    user: str | None = None,
    password: str | None = None,
) -> zenoh.Config:
    """The one place a Zenoh configuration is built (service, gateway, house, router).

    ``file`` (JSON5, Zenoh's own format) is the base: credentials, access
    control, TLS. The mode, scouting, any endpoints given and the login
    (``user`` and ``password`` given, else ``HEATMPC_ZENOH_USER`` and
    ``HEATMPC_ZENOH_PASSWORD`` from the environment: a password need not be
    in a file) override it. A peer or router with no endpoint to listen on,
    here or in the file, listens on loopback only (Zenoh's own default is
    every interface).
    """
    config = zenoh.Config.from_file(str(file)) if file is not None else zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    elif mode != "client" and config.get_json("listen/endpoints") == _ZENOH_DEFAULT_LISTEN:
        config.insert_json5("listen/endpoints", json.dumps(LOOPBACK))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    login = {
        "user": user or os.environ.get(USER_ENV),
        "password": password or os.environ.get(PASSWORD_ENV),
    }
    for field, value in login.items():
        if value:
            config.insert_json5(f"transport/auth/usrpwd/{field}", json.dumps(value))
    return config


def listening(config: zenoh.Config) -> str:
    """Where a session of ``config`` listens, for the start-up log."""
    if json.loads(config.get_json("mode")) == "client":
        return "nowhere (a client)"
    endpoints = json.loads(config.get_json("listen/endpoints"))
    if endpoints == LOOPBACK:
        return "loopback only, tcp/127.0.0.1 on a port of the system's choice"
    return ", ".join(endpoints) if isinstance(endpoints, list) else json.dumps(endpoints)


_ZENOH_DEFAULT_LISTEN = zenoh.Config().get_json("listen/endpoints")


STORE_ATTEMPTS = 5
STORE_RETRY_S = 0.05
"""A busy database's first pause before a batch's messages are stored again; doubled each time
(0.75 s in all)."""
RETRY_FIRST_S = 0.5  # the back-off of a session that could not open
RETRY_MAX_S = 15.0


def open_retrying(config: zenoh.Config, what: str) -> zenoh.Session:
    """A session, once its endpoints answer: retried with the service's back-off meanwhile.

    For the processes that can do nothing without the bus (the gateway):
    a router that starts later, or restarts, is waited for, with a warning
    at the first attempt and then at the longest back-off.
    """
    delay = RETRY_FIRST_S
    attempts = 0
    while True:
        try:
            session = zenoh.open(config)
        except zenoh.ZError as err:
            attempts += 1
            level = logging.WARNING if attempts == 1 or delay >= RETRY_MAX_S else logging.DEBUG
            log.log(level, "%s: Zenoh not reachable (%s); next attempt in %.1f s", what, err, delay)
            time.sleep(delay)
            delay = min(2 * delay, RETRY_MAX_S)
            continue
        if attempts:
            log.info("%s: Zenoh session open after %d attempt(s)", what, attempts + 1)
        return session


class ZenohBus:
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
        self.prefix = settings.zenoh_prefix
        self.queue: asyncio.Queue[tuple[str, str, Any]] = asyncio.Queue()
        self.dropped: Counter[str] = Counter()  # by reason
        self._dropped_by_house: dict[str, Counter[str]] = {}
        self._keys: dict[str, bytes] = {}
        if settings.command_secret is not None:
            self.secret = settings.command_secret.get_secret_value().encode()
        else:
            self.secret = secrets.token_bytes(32)
            log.warning(
                "no command_secret (HEATMPC_COMMAND_SECRET) set: commands are signed with a key "
                "of this run only, which no gateway holds, so no gateway applies them"
            )
        self.received = 0
        self.session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._steps: set[asyncio.Task[None]] = set()
        self._waiting: dict[str, int] = {}  # house → newest slot, for a step not yet started
        self._state = threading.Lock()  # the session, against a close during an open
        self._closing = False
        self.unpublished = 0  # steps taken while the session was not open

    @property
    def is_open(self) -> bool:
        return self.session is not None and not self.session.is_closed()

    def open(self, config: zenoh.Config | None = None) -> None:
        """Open the session and declare its subscribers; all or nothing.

        Runs in a worker thread, so a close that came meanwhile closes the
        session this opened instead of leaving it behind.
        """
        config = config if config is not None else zenoh_config(self.settings)
        where = listening(config)
        session = zenoh.open(config)
        try:
            declared: list[Any] = [
                session.declare_subscriber(f"{self.prefix}/*/{kind}", self._handler(kind))
                for kind in MODELS
            ]
            status = session.declare_queryable(f"{self.prefix}/*/status", self._hand_on_query)
            declared.append(status)
        except BaseException:
            session.close()  # type: ignore[no-untyped-call]
            raise
        with self._state:
            if not self._closing:
                self.session, self._declared = session, declared
                log.info("Zenoh session open; listening on %s", where)
                return
        session.close()  # type: ignore[no-untyped-call]

    def try_open(self) -> bool:
        """Open the session; False, with a warning, while nothing answers at the endpoints.

        A client reaches nothing before its router listens (a router starting
        after the service, or restarting): the service serves REST meanwhile.
        A configuration that cannot be read raises: it will not get better.
        """
        config = zenoh_config(self.settings)
        try:
            self.open(config)
        except zenoh.ZError as err:
            log.warning("Zenoh not reachable yet (%s); retrying in the background", err)
            return False
        return True

    async def run(self) -> None:
        """Open the session if the first attempt failed (with back-off), then consume."""
        delay = RETRY_FIRST_S
        while not self.is_open:
            await asyncio.sleep(delay)
            delay = min(2 * delay, RETRY_MAX_S)
            try:
                await asyncio.to_thread(self.open)
            except zenoh.ZError as err:
                # Said at each attempt once the back-off is at its longest.
                level = logging.WARNING if delay >= RETRY_MAX_S else logging.DEBUG
                log.log(level, "Zenoh still not reachable (%s); next attempt in %.1f s", err, delay)
        await self.consume()

    def close(self) -> None:
        with self._state:
            self._closing = True
            session, self.session = self.session, None
        if session is not None:
            session.close()  # type: ignore[no-untyped-call]

    def _handler(self, kind: str) -> Any:
        def hand_on(sample: zenoh.Sample) -> None:
            self._hand_on(kind, sample)

        return hand_on

    # Zenoh threads: hand on, nothing else.
    def _hand_on(self, kind: str, sample: zenoh.Sample) -> None:
        item = (kind, str(sample.key_expr), sample.payload.to_bytes())
        self.loop.call_soon_threadsafe(self.queue.put_nowait, item)

    def _hand_on_query(self, query: zenoh.Query) -> None:
        self.loop.call_soon_threadsafe(
            self.queue.put_nowait, ("status", str(query.key_expr), query)
        )

    def _drop(self, kind: str, key: str, why: str) -> None:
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
            items = [await self.queue.get()]
            while len(items) < MAX_COALESCED and not self.queue.empty():
                items.append(self.queue.get_nowait())
            messages: list[tuple[str, Message]] = []
            for kind, key, payload in items:
                try:
                    if kind == "status":
                        await asyncio.to_thread(self._answer_status, key, payload)
                    else:
                        message = self._decode(kind, key, payload)
                        if message is not None:
                            messages.append((key, message))
                except Exception:
                    log.exception("handling a %s message on %s failed", kind, key)
            if not messages:
                continue
            try:
                newest = await asyncio.to_thread(self._store, messages)
            except Exception:
                log.exception("storing %d Zenoh message(s) failed", len(messages))
                continue
            # Houses step side by side (each under its own lock) while the next batch is
            # stored. One step waiting per house is enough: it takes the newest slot.
            for house_id, slot_s in newest.items():
                waiting = self._waiting.get(house_id)
                self._waiting[house_id] = max(slot_s, waiting or slot_s)
                if waiting is None:
                    task = asyncio.create_task(self._step(house_id))
                    self._steps.add(task)
                    task.add_done_callback(self._steps.discard)

    async def _step(self, house_id: str) -> None:
        async with self.control.lock(house_id):  # once the house's running step is done
            slot_s = self._waiting.pop(house_id)  # what comes from now on needs a new step
        await self.control.samples_arrived(house_id, slot_s)

    async def drain(self) -> None:
        """Let the steps already started finish (and publish) before the bus closes."""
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
            self._drop(reason, key, str(why))
        return message

    def _store(self, messages: list[tuple[str, Message]]) -> dict[str, int]:
        """Store decoded messages in one transaction; the newest measured slot per house.

        Another replica's houses are held, not stored (:meth:`ControlService.hold`).
        """
        mine = []
        for key, message in messages:
            if self.control.owns(message.house):
                mine.append((key, message))
            else:
                self.control.hold(message)
        stored = self._store_retrying([m for _, m in mine])
        for i in stored.unknown:
            key, message = mine[i]
            self._drop(f"{_kind(message)} of an unknown house", key, f"no house {message.house!r}")
        for i, why in [*stored.unstorable, *stored.busy]:
            key, message = mine[i]
            self._drop(f"unstorable {_kind(message)}", key, why)
        for i in stored.stored:
            if isinstance(message := mine[i][1], MeasurementMessage):
                record_samples("zenoh", len(message.samples))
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

    def _answer_status(self, key: str, query: zenoh.Query) -> None:
        try:
            self._reply_status(key, query)
        finally:
            query.drop()  # type: ignore[no-untyped-call]  # the final reply: no waiting for a time-out

    def _reply_status(self, key: str, query: zenoh.Query) -> None:
        house_id = key.split("/")[-2]
        with self.sessions() as db:
            house = db.get(House, house_id)
            if house is None:
                query.reply_err(json.dumps({"error": f"no house {house_id!r}"}))
                return
            status = house_status(db, house)
        query.reply(key, json.dumps({**status, "dropped": self.dropped_of(house_id)}))

    def command_key(self, house_id: str) -> bytes:
        key = self._keys.get(house_id)
        if key is None:
            key = self._keys[house_id] = house_key(self.secret, house_id)
        return key

    def publish_step(self, result: StepResult) -> None:
        if self.session is None:
            self.unpublished += 1
            log.log(
                logging.WARNING if self.unpublished == 1 else logging.DEBUG,
                "house %s, slot %s: stepped while the Zenoh session is not open (%d so far); "
                "its command is stored, not published",
                result.house_id,
                format_time(result.slot_s),
                self.unpublished,
            )
            return
        base = f"{self.prefix}/{result.house_id}"
        # A command is never dropped for congestion: the publisher waits instead.
        if result.command is not None:
            command = sign(result.command, self.command_key(result.house_id))
            self.session.put(
                f"{base}/command",
                command.model_dump_json(),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        if result.plan is not None:
            self.session.put(f"{base}/plan", json.dumps(result.plan))
