"""One replica's membership alone: its lease, the live set, what it holds, what it is handed."""

import asyncio

from sqlalchemy import select

from service.control.membership import CLAIMS_KEPT_LEASES, Membership, owner_of
from service.schemas.bus import MeasurementMessage
from service.schemas.common import from_s
from service.store import repo
from service.store.models import StepClaim

SLOT = 1764547200
HOUSES = [f"h{i}" for i in range(8)]
LEASE_S = 60


def member(sessions, name, clock):
    return Membership(sessions, name, LEASE_S, clock, shared=True)


def measurement(house):
    row = {"time": from_s(SLOT).isoformat(), "t_in_c": 20.4, "t_out_c": -2.0, "ghi_wm2": 0.0}
    return MeasurementMessage.model_validate({"house": house, "samples": [row]})


def claims(sessions):
    with sessions() as db:
        return sorted(tuple(r) for r in db.execute(select(StepClaim.house_id, StepClaim.slot_s)))


def test_the_renewal_prunes_the_step_claims_whose_lease_ended_long_ago(
    make_fleet, shared_url, clock
):
    sessions = make_fleet(shared_url, dict.fromkeys(HOUSES, SLOT))
    now = int(clock.now())
    kept_s = CLAIMS_KEPT_LEASES * LEASE_S
    with sessions.begin() as db:  # claims left by dead replicas, their leases ended at…
        repo.claim_steps(db, SLOT - 900, ["h0"], "dead", now - kept_s - LEASE_S - 1, LEASE_S)
        repo.claim_steps(db, SLOT - 900, ["h1"], "dead", now - kept_s - LEASE_S + 1, LEASE_S)
        repo.claim_steps(db, SLOT, ["h2"], "live", now, LEASE_S)  # … and one that runs
    a = member(sessions, "a", clock)
    asyncio.run(a.join())
    assert claims(sessions) == [("h1", SLOT - 900), ("h2", SLOT)]  # h0's ended 10 leases + 1 s ago
    clock.advance(2)
    asyncio.run(a.renew())
    assert claims(sessions) == [("h2", SLOT)]
    # The sim clock's slots are not the wall's: a claim's age is its lease's, not its slot's.
    clock.advance(kept_s + LEASE_S - 2)  # h2's lease ended ten leases ago, to the second
    asyncio.run(a.renew())
    assert claims(sessions) == [("h2", SLOT)]
    clock.advance(1)
    asyncio.run(a.renew())
    assert claims(sessions) == []


def test_a_replica_is_handed_a_departed_ones_houses_and_what_it_held_of_them(
    make_fleet, shared_url, clock
):
    sessions = make_fleet(shared_url, dict.fromkeys(HOUSES, SLOT - 900))
    a, b = member(sessions, "a", clock), member(sessions, "b", clock)

    async def run():
        assert await b.renew() is None  # joining: nothing is handed over
        assert await a.renew() is None
        assert a.live == ("a", "b")
        theirs = [h for h in HOUSES if not a.owns(h)]
        assert theirs == [h for h in HOUSES if owner_of(h, ("a", "b")) == "b"]
        for house in [*theirs, "nobody"]:  # a house that does not exist is not held
            a.hold(measurement(house))
        assert sorted(a.held.houses()) == theirs
        assert await a.renew() is None  # b's lease runs: nothing changed
        clock.advance(LEASE_S)  # b renewed no more
        handover = await a.renew()
        assert handover is not None and a.live == ("a",)
        await a.store_held(handover.gained)
        return theirs, handover

    theirs, handover = asyncio.run(run())
    assert handover.gained == theirs and handover.orphaned == []
    assert len(a.held) == 0
    with sessions() as db:
        assert repo.newest_samples_s(db, theirs) == dict.fromkeys(theirs, SLOT)


def test_held_messages_are_forgotten_three_leases_after_they_came_by_the_injected_clock(
    make_fleet, shared_url, clock
):
    sessions = make_fleet(shared_url, dict.fromkeys(HOUSES, SLOT - 900))
    a = member(sessions, "a", clock)
    asyncio.run(a.join())
    a.hold(measurement("h0"))
    clock.advance(3 * LEASE_S)
    a.hold(measurement("h1"))
    asyncio.run(a.renew())
    assert sorted(a.held.houses()) == ["h0", "h1"]  # h0's is three leases old, not older
    clock.advance(1)
    asyncio.run(a.renew())
    assert a.held.houses() == ["h1"]


def test_on_one_replica_membership_owns_every_house_and_writes_no_lease(
    make_fleet, migrated_sqlite_url, clock
):
    sessions = make_fleet(migrated_sqlite_url, dict.fromkeys(HOUSES, SLOT - 900))
    alone = Membership(sessions, "a", LEASE_S, clock, shared=False)
    assert asyncio.run(alone.renew()) is None
    assert alone.live == () and alone.mine(HOUSES) == HOUSES and alone.owns("h3")
    with sessions() as db:
        assert repo.live_replicas(db, 0) == []


def test_a_renewal_that_ends_after_the_replica_left_does_not_write_its_row_back(
    make_fleet, shared_url, clock
):
    sessions = make_fleet(shared_url, dict.fromkeys(HOUSES, SLOT - 900))
    a = member(sessions, "a", clock)
    asyncio.run(a.join())
    a.leave()  # stopping, while a renewal was still on its way in a worker thread
    asyncio.run(a.renew())
    with sessions() as db:
        assert repo.live_replicas(db, int(clock.now())) == []
