import sqlite3

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import text

from service.store.db import make_engine, upgrade
from service.store.models import Base


def test_the_migrations_build_exactly_the_models(tmp_path):
    url = f"sqlite:///{tmp_path / 'h.db'}"
    upgrade(url)
    engine = make_engine(url)
    with engine.connect() as connection:
        diff = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    assert diff == []


def test_connections_keep_every_acknowledged_write(tmp_path):
    url = f"sqlite:///{tmp_path / 'h.db'}"
    upgrade(url)
    with make_engine(url).connect() as connection:
        assert connection.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert connection.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert connection.execute(text("PRAGMA synchronous")).scalar() == 2  # FULL


def test_upgrade_is_idempotent_and_versioned(tmp_path):
    path = tmp_path / "h.db"
    upgrade(f"sqlite:///{path}")
    upgrade(f"sqlite:///{path}")
    version = sqlite3.connect(path).execute("select version_num from alembic_version").fetchall()
    assert version == [("0001",)]
