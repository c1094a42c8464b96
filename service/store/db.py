"""Engines, sessions and migrations.

SQLite runs in WAL mode with foreign keys on and ``synchronous=FULL``: a
transaction is on disk when its commit returns, so a write that the API has
acknowledged survives a crash of the process or the machine. SQLite is one
writer on one machine: one replica.

PostgreSQL is the database of a fleet, shared by any number of replicas. A
``postgresql://`` URL is driven by psycopg 3 (the ``postgres`` extra), so a
user need not name the driver; its commits are durable by the server's own
settings (``synchronous_commit`` on by default). Each replica keeps a small
pool: the event loop's worker threads are the only users of connections,
so a handful per process is enough, and a fleet of replicas stays well
under the server's ``max_connections`` (100 by default).

At start-up :func:`wait_for_database` waits a bounded time for a server that
is not up yet (a fleet's database starting beside it), then says in one
sentence which database did not answer and why.
"""

from __future__ import annotations

import logging
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

import migrations

# Connections per replica: the pool, and as many again for a burst.
PG_POOL_SIZE = 8
PG_MAX_OVERFLOW = 8
# A connection older than this is replaced: a server or proxy that drops idle ones
# must not hand a dead connection to a control step.
PG_POOL_RECYCLE_S = 1800
# libpq gives up on a connection attempt after this: a server that does not answer at all
# (a host down, packets dropped) fails a request in seconds instead of TCP's minutes.
PG_CONNECT_TIMEOUT_S = 5
# Start-up's first retry after this, each next one after twice as long, up to the last.
RETRY_FIRST_S = 0.25
RETRY_LONGEST_S = 5.0
# What of SQLite's OperationalErrors says the file is out of reach, not the statement wrong.
SQLITE_UNAVAILABLE = ("database is locked", "unable to open", "disk i/o error", "readonly")

log = logging.getLogger(__name__)


class DatabaseUnavailableError(Exception):
    """The database did not answer: its URL (the password hidden) and the driver's reason."""

    def __init__(self, url: str, cause: str, waited_s: float | None = None):
        failed = "could not be opened" if waited_s is None else "did not answer"
        failed += f" in {waited_s:g} s" if waited_s else ""
        super().__init__(f"the database {shown_url(url)} {failed}: {cause}")
        self.url = url
        self.cause = cause


def engine_url(url: str) -> str:
    """``url`` with the driver SQLAlchemy needs: ``postgresql://`` becomes psycopg 3's.

    ``postgres://`` (Heroku's and libpq's short form) is taken as well; a URL
    that names its driver (``postgresql+psycopg://``) is kept as it is.
    """
    parsed = make_url(url)
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed.render_as_string(hide_password=False)


def shown_url(url: str) -> str:
    """``url`` as it may be printed or logged: with its password hidden."""
    return make_url(url).render_as_string(hide_password=True)


def unavailable_cause(err: BaseException) -> str | None:
    """Why the database did not answer, in one line, if ``err`` says it did not: an
    OperationalError (refused, down, gone, locked) or a connection found broken; else
    ``None`` (an error of the statement, say)."""
    if not isinstance(err, DBAPIError):
        return None
    if not (isinstance(err, OperationalError) or err.connection_invalidated):
        return None
    # The driver's own message; SQLAlchemy's adds the statement and a link.
    cause = str(err.orig) if err.orig is not None else str(err)
    # sqlite3 raises OperationalError for a bad statement or a missing table too.
    sqlite_statement = isinstance(err.orig, sqlite3.Error) and not any(
        what in cause.lower() for what in SQLITE_UNAVAILABLE
    )
    if sqlite_statement and not err.connection_invalidated:
        return None
    return "; ".join(line.strip() for line in cause.splitlines() if line.strip()) or repr(err)


def dialect_of(url: str) -> str:
    """``sqlite``, ``postgresql``, …: the database behind ``url``."""
    return make_url(engine_url(url)).get_backend_name()


def make_engine(url: str) -> Engine:
    url = engine_url(url)
    if dialect_of(url) == "sqlite":
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})

        @event.listens_for(engine, "connect")
        def _pragmas(connection: Any, _record: Any) -> None:
            cursor = connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA synchronous=FULL")
            cursor.execute("PRAGMA busy_timeout=30000")
            cursor.close()

        return engine
    return create_engine(
        url,
        connect_args={"connect_timeout": PG_CONNECT_TIMEOUT_S},
        pool_pre_ping=True,
        pool_size=PG_POOL_SIZE,
        max_overflow=PG_MAX_OVERFLOW,
        pool_recycle=PG_POOL_RECYCLE_S,
    )


def make_sessions(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def alembic_config(url: str) -> Any:
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(Path(migrations.__file__).parent))
    config.set_main_option("sqlalchemy.url", engine_url(url).replace("%", "%%"))
    return config


def upgrade(url: str, revision: str = "head") -> None:
    """Apply the migrations up to ``revision`` (Alembic's own ``upgrade``)."""
    from alembic import command

    command.upgrade(alembic_config(url), revision)


def wait_for_database(
    url: str,
    timeout_s: float,
    *,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> int:
    """Connect to ``url`` until it answers, for at most ``timeout_s``; the attempts made.

    A server that refuses is tried again after 0.25 s, then twice as long each time (at
    most 5 s apart); a SQLite file is tried once, no wait would open it. Raises
    :class:`DatabaseUnavailableError` with the last attempt's cause.
    """
    engine = make_engine(url)
    retries = dialect_of(url) != "sqlite"
    deadline = clock() + timeout_s
    delay = RETRY_FIRST_S
    attempts = 0
    try:
        while True:
            attempts += 1
            try:
                with engine.connect() as connection:
                    connection.execute(text("SELECT 1"))
                return attempts
            except DBAPIError as err:
                cause = unavailable_cause(err)
                if cause is None:
                    raise
                left = deadline - clock()
                if not retries or left <= 0:
                    raise DatabaseUnavailableError(
                        url, cause, timeout_s if retries else None
                    ) from err
                log.debug("the database %s: %s; again in %.2f s", shown_url(url), cause, delay)
                sleep(min(delay, left))
                delay = min(2 * delay, RETRY_LONGEST_S)
    finally:
        engine.dispose()
