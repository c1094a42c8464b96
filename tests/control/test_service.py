"""The control steps of a slot shared by replicas of one database (wall clock, in process)."""

import asyncio
import time

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from service.api.app import create_app
from service.control.service import ControlService
from service.schemas.common import from_s
from service.settings import Settings
from service.store import repo
from service.store.db import make_engine, make_sessions
from service.store.models import ControlStep

SLOT = 1764547200  # 2025-12-01T00:00Z
HOUSES = [f"h{i}" for i in range(6)]


@pytest.fixture
def fleet(db_url):
    """Six houses with two hours of samples; h0–h2 have their reading of SLOT, the rest not."""
    settings = Settings(db_url=db_url, zenoh_enabled=False, clock="wall")
    with TestClient(create_app(settings)) as client:
        for i, house in enumerate(HOUSES):
            assert client.post("/api/v1/houses", json={"id": house}).status_code == 201
            last = SLOT if i < 3 else SLOT - 900
            rows = [
                {"time": from_s(t).isoformat(), "t_in_c": 20.5, "t_out_c": -2.0, "ghi_wm2": 0.0}
                for t in range(SLOT - 8 * 900, last + 1, 900)
            ]
            response = client.post(f"/api/v1/houses/{house}/samples", json={"samples": rows})
            assert response.status_code == 200, response.text
    engine = make_engine(db_url)
    yield make_sessions(engine), db_url
    engine.dispose()


def replica(sessions, db_url, name):
    settings = Settings(db_url=db_url, zenoh_enabled=False, clock="wall", grace_s=0, step_lease_s=3)
    return ControlService(sessions, settings, replica=name)


def steps_of_slot(sessions):
    with sessions() as db:
        return list(db.scalars(select(ControlStep.house_id).where(ControlStep.slot_s == SLOT)))


def test_two_replicas_step_every_house_of_a_slot_once(fleet):
    sessions, db_url = fleet
    a, b = replica(sessions, db_url, "a"), replica(sessions, db_url, "b")

    async def both():
        deadline = time.time() + 60
        await asyncio.gather(a.wall_slot(SLOT, deadline), b.wall_slot(SLOT, deadline))

    asyncio.run(both())
    assert sorted(steps_of_slot(sessions)) == HOUSES
    with sessions() as db:  # every claim given back with its step
        assert repo.abandoned_claims(db, 2**62) == []
        assert repo.houses_to_step(db, SLOT, 2**62, 10) == []


def test_a_dead_replicas_claim_passes_on_within_the_slot(fleet):
    sessions, db_url = fleet
    with sessions.begin() as db:  # a replica claimed h1 and h4, then died
        assert repo.claim_steps(db, SLOT, ["h1", "h4"], "dead", repo.now_s(), 2) == ["h1", "h4"]
    a = replica(sessions, db_url, "a")
    asyncio.run(a.wall_slot(SLOT, time.time() + 60))
    assert sorted(steps_of_slot(sessions)) == HOUSES
    with sessions() as db:
        assert repo.abandoned_claims(db, 2**62) == []


def test_a_claim_still_held_is_left_to_its_holder_until_the_deadline(fleet):
    sessions, db_url = fleet
    if db_url.startswith("sqlite"):
        pytest.skip("SQLite runs one replica, which claims nothing")
    with sessions.begin() as db:  # alive: its lease outlasts this replica's slot
        repo.claim_steps(db, SLOT, ["h2"], "other", repo.now_s(), 600)
    a = replica(sessions, db_url, "a")
    asyncio.run(a.wall_slot(SLOT, time.time() + 2))
    assert sorted(steps_of_slot(sessions)) == [h for h in HOUSES if h != "h2"]


def test_plan_now_steps_the_newest_sampled_slot_once(fleet):
    sessions, db_url = fleet
    settings = Settings(db_url=db_url, zenoh_enabled=False, clock="sim")
    control = ControlService(sessions, settings, replica="a")

    async def twice():
        return await control.plan_now("h0"), await control.plan_now("h3")

    assert asyncio.run(twice()) == (SLOT, SLOT - 900)
    assert asyncio.run(twice()) == (SLOT, SLOT - 900)  # nothing stepped twice
    with sessions() as db:
        assert [s.slot_s for s in repo.steps_between(db, "h0", 0, 2**62)] == [SLOT]
        assert [s.slot_s for s in repo.steps_between(db, "h3", 0, 2**62)] == [SLOT - 900]
