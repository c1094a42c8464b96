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
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

import migrations

# Connections per replica: the pool, and as many again for a burst.
PG_POOL_SIZE = 8
PG_MAX_OVERFLOW = 8
# A connection older than this is replaced: a server or proxy that drops idle ones
# must not hand a dead connection to a control step.
PG_POOL_RECYCLE_S = 1800


def engine_url(url: str) -> str:
    """``url`` with the driver SQLAlchemy needs: ``postgresql://`` becomes psycopg 3's.

    ``postgres://`` (Heroku's and libpq's short form) is taken as well; a URL
    that names its driver (``postgresql+psycopg://``) is kept as it is.
    """
    parsed = make_url(url)
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed.render_as_string(hide_password=False)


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
