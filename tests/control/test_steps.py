"""The step batch alone: claim → load → decide → persist in one transaction → release."""

import asyncio
import importlib.metadata

import numpy as np
from sqlalchemy import select

from service.control.steps import HouseLocks, StepBatch, StepResult, batches
from service.settings import Settings
from service.store import repo
from service.store.models import ControlStep, StepClaim
from tests.support.databases import copy_sqlite

SLOT = 1764547200
HOUSES = ["h0", "h1", "h2"]
LEASE_S = 60


def step_batch(sessions, url, clock, replica="a"):
    settings = Settings(db_url=url, zenoh_enabled=False, step_lease_s=LEASE_S)
    return StepBatch(sessions, settings, clock, replica=replica, shared=url.startswith("postgres"))


def stored(sessions):
    with sessions() as db:
        return sorted(db.scalars(select(ControlStep.house_id).where(ControlStep.slot_s == SLOT)))


def test_a_batch_is_stepped_once_and_its_claims_go_with_its_commit(make_fleet, any_url, clock):
    sessions = make_fleet(any_url, dict.fromkeys(HOUSES, SLOT))
    batch = step_batch(sessions, any_url, clock)
    outcomes = asyncio.run(batch.run(SLOT, HOUSES))
    assert sorted(outcomes) == HOUSES
    assert all(isinstance(o, StepResult) and o.slot_s == SLOT for o in outcomes.values())
    assert stored(sessions) == HOUSES
    with sessions() as db:
        assert db.scalars(select(StepClaim)).all() == []  # released in the same transaction
    assert asyncio.run(batch.run(SLOT, HOUSES)) == {}  # stepped already: left out
    assert stored(sessions) == HOUSES
    assert batch.cached() == [(h, 1) for h in HOUSES]  # one MPC a house's version


def test_a_house_another_replica_holds_is_not_stepped_until_its_lease_ends(
    make_fleet, shared_url, clock
):
    sessions = make_fleet(shared_url, dict.fromkeys(HOUSES, SLOT))
    with sessions.begin() as db:
        repo.claim_steps(db, SLOT, ["h1"], "other", int(clock.now()), LEASE_S)
    batch = step_batch(sessions, shared_url, clock)
    assert sorted(asyncio.run(batch.run(SLOT, HOUSES))) == ["h0", "h2"]
    clock.advance(LEASE_S)  # the other's lease ends: h1 is free
    assert sorted(asyncio.run(batch.run(SLOT, HOUSES))) == ["h1"]
    assert stored(sessions) == HOUSES


def test_claims_are_renewed_to_a_lease_from_the_clocks_now(make_fleet, shared_url, clock):
    sessions = make_fleet(shared_url, dict.fromkeys(HOUSES, SLOT))
    batch = step_batch(sessions, shared_url, clock)
    start = int(clock.now())
    assert batch.claim(SLOT, ["h0", "h1"]) == ["h0", "h1"]
    clock.advance(LEASE_S / 3)
    batch.renew(SLOT, ["h0"])
    with sessions() as db:
        leases = dict(db.execute(select(StepClaim.house_id, StepClaim.lease_expires_s)).all())
    assert leases == {"h0": start + LEASE_S // 3 + LEASE_S, "h1": start + LEASE_S}


def test_the_mpcs_of_houses_no_longer_kept_are_forgotten(make_fleet, migrated_sqlite_url, clock):
    sessions = make_fleet(migrated_sqlite_url, dict.fromkeys(HOUSES, SLOT))
    batch = step_batch(sessions, migrated_sqlite_url, clock)
    asyncio.run(batch.run(SLOT, HOUSES))
    batch.forget(lambda house_id: house_id != "h1")
    assert batch.cached() == [("h0", 1), ("h2", 1)]


def test_batches_cut_a_fleet_in_order_and_a_batch_holds_every_one_of_its_locks():
    assert list(batches([f"h{i}" for i in range(5)], size=2)) == [
        ["h0", "h1"],
        ["h2", "h3"],
        ["h4"],
    ]
    locks = HouseLocks()
    taken: list[str] = []

    async def run() -> None:
        async with locks.locked(["h2", "h0", "h1"]):
            taken.extend(h for h in ["h0", "h1", "h2"] if locks.lock(h).locked())
            waiter = asyncio.create_task(locks.lock("h1").acquire())
            await asyncio.sleep(0)
            assert not waiter.done()  # h1 is held by the batch
        await waiter
        locks.lock("h1").release()

    asyncio.run(run())
    assert taken == ["h0", "h1", "h2"]


def test_a_versions_check_is_stored_with_it_and_a_restart_builds_its_mpc_without_one(
    make_fleet, any_url, clock
):
    from service.control.steps import verdict_key
    from service.store.models import House, ParameterSet

    sessions = make_fleet(any_url, dict.fromkeys(HOUSES, SLOT))
    first = step_batch(sessions, any_url, clock)
    asyncio.run(first.run(SLOT, HOUSES))
    with sessions() as db:
        version = first.version_of(db, db.get(House, "h0"))
        key = verdict_key(version.mpc.settings)
        row = db.scalars(select(ParameterSet).filter_by(house_id="h0", version=1)).one()
        assert row.mpc_checks == {key: {"check_failed": None, "via_reference": False}}
    assert key.startswith(f"{importlib.metadata.version('heatmpc')}/r")  # the code's version
    restarted = step_batch(sessions, any_url, clock)  # a new process: nothing cached
    with sessions() as db:
        again = restarted.version_of(db, db.get(House, "h0"))
    assert not again.mpc.checked_now and again.mpc.verdict == version.mpc.verdict
    assert version.mpc.checked_now


def test_each_house_stepped_with_others_plans_bit_for_bit_as_stepped_alone(
    make_fleet, migrated_sqlite_url, migrated_sqlite, clock, tmp_path
):
    """Nothing of one house's solves is another's warm start (:mod:`service.core.mpc.shape`)."""
    sessions = make_fleet(migrated_sqlite_url, dict.fromkeys(HOUSES, SLOT))
    together = asyncio.run(step_batch(sessions, migrated_sqlite_url, clock).run(SLOT, HOUSES))
    for house in reversed(HOUSES):  # the last first: alone, it has no house before it
        url = copy_sqlite(migrated_sqlite, tmp_path / f"{house}.db")
        alone_sessions = make_fleet(url, {house: SLOT})
        alone = asyncio.run(step_batch(alone_sessions, url, clock).run(SLOT, [house]))
        a, b = alone[house], together[house]
        assert isinstance(a, StepResult) and isinstance(b, StepResult)
        assert a.decision.plan is not None and b.decision.plan is not None
        np.testing.assert_array_equal(a.decision.plan.q_heat_w, b.decision.plan.q_heat_w)
