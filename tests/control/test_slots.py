"""What starts the steps, alone: the wall clock's slots, the sim clock's arrivals and sweep."""

import asyncio
import logging

import pytest

from service.control.clock import ManualClock
from service.control.incidents import Incidents
from service.control.ingest import store_samples
from service.control.service import ControlService
from service.control.slots import SimArrivals, WallSlots
from service.control.steps import StepBatch, StepResult
from service.schemas.bus import MeasurementMessage
from service.schemas.common import from_s
from service.settings import Settings
from service.store import repo

SLOT = 1764547200
GRACE_S = 60
LEASE_S = 60


@pytest.fixture
def clock():
    """100 s before SLOT's boundary."""
    return ManualClock(SLOT - 100)


def reading(house, slot_s):
    row = {"time": from_s(slot_s).isoformat(), "t_in_c": 20.4, "t_out_c": -2.0, "ghi_wm2": 0.0}
    return MeasurementMessage.model_validate({"house": house, "samples": [row]}).samples


def wall_slots(sessions, url, clock):
    """Slots that step through a real batch, recording when and what they asked."""
    settings = Settings(db_url=url, zenoh_enabled=False, step_lease_s=LEASE_S)
    batch = StepBatch(sessions, settings, clock, replica="a", shared=False)
    asked: list[tuple[float, list[str]]] = []

    async def step_houses(slot_s, house_ids):
        asked.append((clock.now() - SLOT, sorted(house_ids)))
        outcomes = await batch.run(slot_s, house_ids)
        return [o for o in outcomes.values() if isinstance(o, StepResult)]

    slots = WallSlots(
        sessions,
        clock,
        grace_s=GRACE_S,
        lease_s=LEASE_S,
        mine=list,
        step_houses=step_houses,
        incidents=Incidents(logging.getLogger("test.slots")),
    )
    return slots, asked


def test_a_slot_steps_the_houses_with_a_reading_at_once_and_the_others_after_the_grace(
    make_fleet, migrated_sqlite_url, clock
):
    sessions = make_fleet(migrated_sqlite_url, {"h0": SLOT, "h1": SLOT, "h2": SLOT - 900})
    slots, asked = wall_slots(sessions, migrated_sqlite_url, clock)
    clock.advance_to(SLOT)
    asyncio.run(clock.drive(slots.slot(SLOT, SLOT + 870)))
    assert asked == [(0, ["h0", "h1"]), (GRACE_S, ["h2"])]


def test_a_reading_that_comes_within_the_grace_steps_its_house_then(
    make_fleet, migrated_sqlite_url, clock
):
    sessions = make_fleet(migrated_sqlite_url, {"h0": SLOT, "h1": SLOT, "h2": SLOT - 900})
    slots, asked = wall_slots(sessions, migrated_sqlite_url, clock)
    clock.advance_to(SLOT)

    async def late_reading():
        await clock.sleep_until(SLOT + 30)
        with sessions.begin() as db:
            store_samples(db, "h2", reading("h2", SLOT))
        await slots.arrived("h2", SLOT)
        await slots.arrived("h2", SLOT)  # a repeat: its step is no longer awaited
        await clock.sleep(3600)

    asyncio.run(clock.drive(slots.slot(SLOT, SLOT + 870), late_reading()))
    assert asked == [(0, ["h0", "h1"]), (30, ["h2"])]


def test_the_wall_clock_fires_at_every_slot_boundary(make_fleet, migrated_sqlite_url, clock):
    sessions = make_fleet(migrated_sqlite_url, {"h0": SLOT, "h1": SLOT, "h2": SLOT - 900})
    slots, asked = wall_slots(sessions, migrated_sqlite_url, clock)
    asyncio.run(clock.drive(clock.sleep_until(SLOT + 1000), slots.run()))
    # The next slot's samples have not come: all three after its grace.
    assert asked == [(0, ["h0", "h1"]), (GRACE_S, ["h2"]), (900 + GRACE_S, ["h0", "h1", "h2"])]


def test_arrivals_that_come_together_are_stepped_in_one_batch(
    make_fleet, migrated_sqlite_url, clock
):
    houses = ["h0", "h1", "h2"]
    sessions = make_fleet(migrated_sqlite_url, dict.fromkeys(houses, SLOT))
    settings = Settings(db_url=migrated_sqlite_url, zenoh_enabled=False, clock="sim")
    control = ControlService(sessions, settings, replica="a", clock=clock)
    asked: list[list[str]] = []

    async def step_newest(house_ids):
        asked.append(sorted(house_ids))
        return await control.step_newest(house_ids)

    incidents = Incidents(logging.getLogger("test.slots"))
    arrivals = SimArrivals(
        sessions, clock, lease_s=LEASE_S, step_newest=step_newest, incidents=incidents
    )

    async def run():
        await asyncio.gather(*(arrivals.arrived(h) for h in houses))
        await arrivals.arrived("h1")  # a later one: a batch of its own, with nothing to step

    asyncio.run(run())
    assert asked == [houses, ["h1"]]
    with sessions() as db:
        assert repo.last_steps_s(db, houses) == dict.fromkeys(houses, SLOT)


def test_the_sweep_steps_what_a_dead_replicas_claims_left(make_fleet, shared_url, clock):
    houses = ["h0", "h1", "h2"]
    sessions = make_fleet(shared_url, dict.fromkeys(houses, SLOT))
    now = int(clock.now())
    with sessions.begin() as db:  # claimed, then its replica died
        repo.claim_steps(db, SLOT, ["h1"], "dead", now, LEASE_S)
    settings = Settings(db_url=shared_url, zenoh_enabled=False, clock="sim", step_lease_s=LEASE_S)
    control = ControlService(sessions, settings, replica="a", clock=clock)

    async def sweeps():
        await clock.sleep(LEASE_S + 1)
        with sessions() as db:
            return repo.last_steps_s(db, houses)

    assert asyncio.run(clock.drive(sweeps(), control.sim.sweep())) == {"h1": SLOT}
    assert clock.woken == 4  # the sweeps of 1/3, 2/3 and 3/3 of the lease, and the end
