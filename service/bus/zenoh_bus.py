"""Zenoh: measurements and forecasts in, commands and plans out, status on request.

Keys under the prefix (default ``heatmpc``), per house:
``{prefix}/{house}/measurements``, ``…/forecast`` and ``…/prices`` (subscribed),
``…/command`` and ``…/plan`` (published each step), ``…/status`` (a
queryable). Payloads are JSON of the models in :mod:`service.schemas.bus`.

Zenoh calls the callbacks on its own threads, where blocking work is
forbidden: they only hand the sample (or the query) to the ingress the
service's buses share (:mod:`service.bus.ingress`), which holds payloads to
the rules of REST (the same models and the same batch limit), counts what
it drops by reason and house (``/health``, status), logs it once per
reason, stores the rest and starts the steps. Each command is signed with
its house's key (:mod:`service.bus.signing`) as it is published.

Safe by default: a session given no endpoint listens on loopback only (a
client not at all), and the start-up log says where it listens.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from sqlalchemy.orm import Session, sessionmaker

from service.bus.ingress import MODELS, Ingress
from service.control.status import house_status
from service.control.steps import StepResult
from service.io.timeseries import format_time
from service.settings import Settings
from service.store.models import House

log = logging.getLogger(__name__)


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
    """The service's Zenoh session: its subscribers hand payloads to the shared
    :class:`~service.bus.ingress.Ingress`; each step's command and plan are put on it."""

    def __init__(self, settings: Settings, sessions: sessionmaker[Session], ingress: Ingress):
        self.settings = settings
        self.sessions = sessions
        self.ingress = ingress
        self.prefix = settings.zenoh_prefix
        self.session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._state = threading.Lock()  # the session, against a close during an open
        self._closing = False
        self.unpublished = 0  # steps taken while the session was not open

    @property
    def dropped(self) -> Any:
        """The payloads dropped, by reason (every transport's: one count)."""
        return self.ingress.dropped

    def dropped_of(self, house_id: str) -> dict[str, int]:
        return self.ingress.dropped_of(house_id)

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
        """Open the session if the first attempt failed, with back-off; then return."""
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
        self.ingress.hand_on("zenoh", kind, str(sample.key_expr), sample.payload.to_bytes())

    def _hand_on_query(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        self.ingress.hand_on_request(lambda: self._answer_status(key, query))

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
            command = self.ingress.signed(result.command)
            self.session.put(
                f"{base}/command",
                command.model_dump_json(),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        if result.plan is not None:
            self.session.put(f"{base}/plan", json.dumps(result.plan))
