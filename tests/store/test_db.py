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
    assert version == [("0003",)]


def test_a_database_of_the_first_release_upgrades_with_its_rows(tmp_path):
    path = tmp_path / "h.db"
    url = f"sqlite:///{path}"
    upgrade(url, "0001")
    db = sqlite3.connect(path)
    db.execute(
        "insert into houses values ('h1', 'Europe/Oslo', 59.9, 10.7, 160, 3220, 'mpc', 21, "
        "'lti', 'one_step', 12, 5, '{}', null, 0, 0)"
    )
    db.execute(
        "insert into control_steps (house_id, slot_s, ti_filt_c, te_filt_c, mode, status, "
        "version, created_s) values ('h1', 900, 20, 15, 'mpc', 'optimal', 1, 0)"
    )
    db.commit()
    upgrade(url)
    row = db.execute("select slot_s, reading, flags from control_steps").fetchall()
    assert row == [(900, None, None)]
