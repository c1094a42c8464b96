"""Fleets of houses on a database of their own, and a clock the test moves by hand.

A fleet is written straight into a copy of a database migrated once per
session (SQLite's backup, PostgreSQL's ``CREATE DATABASE … TEMPLATE``), with
the same domain functions the REST routes call: no service is started to
build it. Its houses plan over a short horizon, so that a replica's cold
MPCs are built in a moment.
"""

import itertools

import pytest

from service.control.clock import ManualClock
from service.control.houses import create_house
from service.control.ingest import store_samples
from service.schemas.bus import MeasurementMessage
from service.schemas.common import from_s
from service.schemas.house import HouseCreate
from service.schemas.rest import ComfortIn
from service.store.db import make_engine, make_sessions

COPIES = itertools.count(1)
SLOT = 1764547200  # 2025-12-01T00:00Z
HORIZON_SLOTS = 8
"""Two hours: enough for a plan, a tenth of the default's cost to build."""


@pytest.fixture
def clock():
    """A minute into SLOT, and still until the test moves it."""
    return ManualClock(SLOT + 60)


@pytest.fixture
def shared_url(request):
    """A PostgreSQL database at the head revision, where replicas share the houses."""
    cluster = request.getfixturevalue("pg_cluster")
    template = request.getfixturevalue("migrated_pg")
    name = f"{template}_fleet_{next(COPIES)}"
    url = cluster.url(name)
    cluster._admin(f'CREATE DATABASE "{name}" TEMPLATE "{template}"')
    yield url
    cluster.drop_database(url)


@pytest.fixture(params=["sqlite", "postgresql"])
def any_url(request):
    """A database at the head revision on each engine (SQLite: one replica, nothing shared)."""
    if request.param == "sqlite":
        return request.getfixturevalue("migrated_sqlite_url")
    return request.getfixturevalue("shared_url")


@pytest.fixture
def make_fleet():
    """``make_fleet(url, {house: last_s})``: each house with two hours of samples up to its
    ``last_s``, written in one transaction; returns the sessions."""
    engines = []

    def make(url, last_s):
        engine = make_engine(url)
        engines.append(engine)
        sessions = make_sessions(engine)
        with sessions.begin() as db:
            for house, last in last_s.items():
                body = HouseCreate.model_validate({"id": house, "horizon_slots": HORIZON_SLOTS})
                settings = body.model_dump(exclude={"id"})
                create_house(db, house, settings, ComfortIn().model_dump(), mode_set=False)
                rows = [
                    {"time": from_s(t).isoformat(), "t_in_c": 20.5, "t_out_c": -2.0, "ghi_wm2": 0.0}
                    for t in range(SLOT - 8 * 900, last + 1, 900)
                ]
                message = MeasurementMessage.model_validate({"house": house, "samples": rows})
                store_samples(db, house, message.samples)
        return sessions

    yield make
    for engine in engines:
        engine.dispose()
