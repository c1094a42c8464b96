"""The control steps of a slot shared by replicas of one database (wall clock, in process)."""

import asyncio

import pytest
from sqlalchemy import select

from service.control.service import ControlService
from service.core.series import FOREVER_S
from service.settings import Settings
from service.store import repo
from service.store.models import ControlStep

SLOT = 1764547200  # 2025-12-01T00:00Z
HOUSES = [f"h{i}" for i in range(6)]
LEASE_S = 3
DEADLINE = SLOT + 900 - 30


@pytest.fixture
def fleet(make_fleet, any_url):
    """Six houses with two hours of samples; h0–h2 have their reading of SLOT, the rest not."""
    last = {house: SLOT if i < 3 else SLOT - 900 for i, house in enumerate(HOUSES)}
    return make_fleet(any_url, last), any_url


def replica(sessions, db_url, name, clock, kind="wall"):
    settings = Settings(
        db_url=db_url, zenoh_enabled=False, clock=kind, grace_s=0, step_lease_s=LEASE_S
    )
    return ControlService(sessions, settings, replica=name, clock=clock)


def steps_of_slot(sessions):
    with sessions() as db:
        return list(db.scalars(select(ControlStep.house_id).where(ControlStep.slot_s == SLOT)))


def test_two_replicas_step_every_house_of_a_slot_once(fleet, clock):
    sessions, db_url = fleet
    a, b = replica(sessions, db_url, "a", clock), replica(sessions, db_url, "b", clock)

    # Side by side: a looks again a third of a lease on while b holds the rest (PostgreSQL),
    # and ends once every house has its step.
    asyncio.run(clock.drive(a.wall.slot(SLOT, DEADLINE), b.wall.slot(SLOT, DEADLINE)))
    assert sorted(steps_of_slot(sessions)) == HOUSES
    with sessions() as db:  # every claim given back with its step
        assert repo.abandoned_claims(db, FOREVER_S) == []
        assert repo.houses_to_step(db, SLOT, FOREVER_S, 10) == []


def test_a_dead_replicas_claim_passes_on_when_its_lease_ends(fleet, clock):
    sessions, db_url = fleet
    now = int(clock.now())
    with sessions.begin() as db:  # a replica claimed h1 and h4, then died
        assert repo.claim_steps(db, SLOT, ["h1", "h4"], "dead", now, 2) == ["h1", "h4"]
    a = replica(sessions, db_url, "a", clock)
    asyncio.run(clock.drive(a.wall.slot(SLOT, DEADLINE)))
    assert sorted(steps_of_slot(sessions)) == HOUSES
    with sessions() as db:
        assert repo.abandoned_claims(db, FOREVER_S) == []
    # Looks a third of a lease apart; the one at the claim's lease's end took them.
    assert clock.woken == 2 and clock.now() == now + 2


def test_a_claim_still_held_is_left_to_its_holder_until_the_deadline(fleet, clock):
    sessions, db_url = fleet
    if db_url.startswith("sqlite"):
        pytest.skip("SQLite runs one replica, which claims nothing")
    with sessions.begin() as db:  # alive: its lease outlasts this replica's slot
        repo.claim_steps(db, SLOT, ["h2"], "other", int(clock.now()), 3600)
    a = replica(sessions, db_url, "a", clock)
    deadline = clock.now() + 10
    asyncio.run(clock.drive(a.wall.slot(SLOT, deadline)))
    assert sorted(steps_of_slot(sessions)) == [h for h in HOUSES if h != "h2"]
    # It looked every third of a lease until the deadline, then stopped.
    assert clock.woken == 10 and clock.now() == deadline


def test_plan_now_steps_the_newest_sampled_slot_once(fleet, clock):
    sessions, db_url = fleet
    control = replica(sessions, db_url, "a", clock, kind="sim")

    async def twice():
        return await control.plan_now("h0"), await control.plan_now("h3")

    assert asyncio.run(twice()) == (SLOT, SLOT - 900)
    assert asyncio.run(twice()) == (SLOT, SLOT - 900)  # nothing stepped twice
    with sessions() as db:
        assert [s.slot_s for s in repo.steps_between(db, "h0", 0, FOREVER_S)] == [SLOT]
        assert [s.slot_s for s in repo.steps_between(db, "h3", 0, FOREVER_S)] == [SLOT - 900]


def test_plan_now_on_the_wall_clock_steps_the_clocks_slot(fleet, clock):
    sessions, db_url = fleet
    control = replica(sessions, db_url, "a", clock)
    clock.advance(900)  # the next slot: h0's sample of SLOT is its newest
    assert asyncio.run(control.plan_now("h0")) == SLOT + 900
    with sessions() as db:
        assert [s.slot_s for s in repo.steps_between(db, "h0", 0, FOREVER_S)] == [SLOT + 900]
