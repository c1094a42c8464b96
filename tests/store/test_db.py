import sqlite3

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect, text
from sqlalchemy.exc import OperationalError

from service.demo import free_port
from service.store.db import (
    PG_MAX_OVERFLOW,
    PG_POOL_RECYCLE_S,
    PG_POOL_SIZE,
    DatabaseUnavailableError,
    dialect_of,
    engine_url,
    make_engine,
    unavailable_cause,
    upgrade,
    wait_for_database,
)
from service.store.models import Base


def test_the_migrations_build_exactly_the_models(db_url):
    upgrade(db_url)
    engine = make_engine(db_url)
    with engine.connect() as connection:
        diff = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    engine.dispose()
    assert diff == []


def test_upgrade_is_idempotent_and_versioned(db_url):
    upgrade(db_url)
    upgrade(db_url)
    engine = make_engine(db_url)
    with engine.connect() as connection:
        version = connection.execute(text("select version_num from alembic_version")).all()
    engine.dispose()
    assert [tuple(v) for v in version] == [("0010",)]


def test_seconds_are_64_bit_on_postgresql(pg_url):
    upgrade(pg_url)
    engine = make_engine(pg_url)
    columns = {c["name"]: c for c in inspect(engine).get_columns("samples")}
    assert str(columns["time_s"]["type"]) == "BIGINT"
    later = 2**31 + 900  # past January 2038
    with engine.begin() as connection:
        connection.execute(
            text(
                "insert into houses values ('h1', 'Europe/Oslo', 59.9, 10.7, 160, 3220, 'mpc', "
                "21, 'lti', 'one_step', 12, 5, '{}', null, 0, 0)"
            )
        )
        connection.execute(
            text("insert into samples values ('h1', :t, 20, 1, 0, 0, 0, :t)"), {"t": later}
        )
        assert connection.execute(text("select time_s from samples")).scalar() == later
    engine.dispose()


def test_a_postgresql_url_needs_no_driver_name():
    assert engine_url("postgresql://u:p%40ss@db:5432/heatmpc") == (
        "postgresql+psycopg://u:p%40ss@db:5432/heatmpc"
    )
    assert engine_url("postgres://db/heatmpc") == "postgresql+psycopg://db/heatmpc"
    assert engine_url("postgresql+psycopg://db/heatmpc") == "postgresql+psycopg://db/heatmpc"
    assert engine_url("sqlite:///h.db") == "sqlite:///h.db"
    assert dialect_of("postgresql://db/heatmpc") == "postgresql"
    assert dialect_of("sqlite:///h.db") == "sqlite"


def test_connections_keep_every_acknowledged_write(tmp_path):
    url = f"sqlite:///{tmp_path / 'h.db'}"
    upgrade(url)
    with make_engine(url).connect() as connection:
        assert connection.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert connection.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert connection.execute(text("PRAGMA synchronous")).scalar() == 2  # FULL


def test_a_postgresql_engine_is_driven_by_psycopg_with_a_bounded_pool(pg_url):
    engine = make_engine(pg_url)
    with engine.connect() as connection:
        assert connection.execute(text("select 1")).scalar() == 1
    assert engine.dialect.driver == "psycopg"
    pool = engine.pool
    assert pool.size() == PG_POOL_SIZE  # type: ignore[attr-defined]
    assert pool._max_overflow == PG_MAX_OVERFLOW  # type: ignore[attr-defined]
    assert pool._pre_ping and pool._recycle == PG_POOL_RECYCLE_S
    engine.dispose()


@pytest.mark.parametrize("first", ["0001", "0002"])
def test_a_database_of_an_earlier_release_upgrades_with_its_rows(db_url, first):
    upgrade(db_url, first)
    engine = make_engine(db_url)
    with engine.begin() as connection:
        connection.execute(
            text(
                "insert into houses values ('h1', 'Europe/Oslo', 59.9, 10.7, 160, 3220, 'mpc', "
                "21, 'lti', 'one_step', 12, 5, '{}', null, 0, 0)"
            )
        )
        connection.execute(
            text(
                "insert into control_steps (house_id, slot_s, ti_filt_c, te_filt_c, mode, "
                "status, version, created_s) values ('h1', 900, 20, 15, 'mpc', 'optimal', 1, 0)"
            )
        )
    upgrade(db_url)
    with engine.connect() as connection:
        row = connection.execute(text("select slot_s, reading, flags from control_steps")).all()
    engine.dispose()
    assert [tuple(r) for r in row] == [(900, None, None)]


def test_a_sqlite_upgrade_leaves_the_file_sound(tmp_path):
    path = tmp_path / "h.db"
    upgrade(f"sqlite:///{path}", "0002")
    upgrade(f"sqlite:///{path}")
    assert sqlite3.connect(path).execute("PRAGMA integrity_check").fetchall() == [("ok",)]


def test_wait_for_database_retries_a_closed_port_with_backoff_until_its_time_is_up():
    now = [0.0]
    waits: list[float] = []

    def sleep(seconds: float) -> None:
        waits.append(seconds)
        now[0] += seconds

    url = f"postgresql://heatmpc:hidden@127.0.0.1:{free_port()}/x"
    with pytest.raises(DatabaseUnavailableError) as raised:
        wait_for_database(url, 10.0, clock=lambda: now[0], sleep=sleep)
    assert waits == [0.25, 0.5, 1.0, 2.0, 4.0, 2.25]  # doubling, cut at the deadline
    assert "hidden" not in str(raised.value)
    assert "heatmpc:***@" in str(raised.value) and "Connection refused" in raised.value.cause


def test_wait_for_database_tries_a_sqlite_file_once(tmp_path):
    url = f"sqlite:///{tmp_path / 'no-such-folder' / 'heatmpc.db'}"
    with pytest.raises(DatabaseUnavailableError, match="could not be opened"):
        wait_for_database(url, 10.0, sleep=lambda _: pytest.fail("a SQLite file was waited for"))
    assert wait_for_database(f"sqlite:///{tmp_path / 'heatmpc.db'}", 10.0) == 1


def test_a_bad_statement_on_sqlite_is_not_the_database_down(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'heatmpc.db'}")
    try:
        with pytest.raises(OperationalError) as raised, engine.connect() as connection:
            connection.execute(text("SELECT * FROM no_such_table"))
    finally:
        engine.dispose()
    assert unavailable_cause(raised.value) is None  # a 500: a bug to see, not a 503 to retry
    engine = make_engine(f"sqlite:///{tmp_path / 'no-such-folder' / 'heatmpc.db'}")
    try:
        with pytest.raises(OperationalError) as raised, engine.connect():
            pass
    finally:
        engine.dispose()
    assert unavailable_cause(raised.value) == "unable to open database file"
