"""Houses sticky to a replica: rendezvous ownership over the replicas' leases (docs/replicas.md)."""

import asyncio
import os
import socket

import pytest
from sqlalchemy import func, select

from service.control.ingest import store_forecast, store_samples
from service.control.jobs import replica_id
from service.control.membership import Held, gone_from_this_host, namespace_key, owned, owner_of
from service.control.service import ControlService
from service.schemas.bus import ForecastMessage, MeasurementMessage, PriceMessage
from service.schemas.common import from_s
from service.schemas.rest import ForecastPointIn
from service.settings import Settings
from service.store import repo
from service.store.models import ControlStep, ForecastPoint, Price, Replica, Sample

SLOT = 1764547200  # 2025-12-01T00:00Z
HOUSES = [f"h{i}" for i in range(12)]


def test_two_replicas_own_disjoint_sets_that_cover_every_house():
    ids = [f"house-{i:05d}" for i in range(2000)]
    a, b = owned(ids, "a", ["a", "b"]), owned(ids, "b", ["a", "b"])
    assert not set(a) & set(b)
    assert sorted(a + b) == ids
    assert 800 < len(a) < 1200  # about half each
    # A third replica takes only houses of its own: the others stay where they were.
    c = owned(ids, "c", ["a", "b", "c"])
    assert set(owned(ids, "a", ["a", "b", "c"])) == set(a) - set(c)
    assert 500 < len(c) < 830
    assert owner_of("x", []) == "" and owner_of("x", ["only"]) == "only"


def test_held_messages_are_bounded_and_pruned():
    held: Held[int] = Held(keep_s=10)
    for i in range(40):
        held.hold("h", i, now=100.0 + i)
    held.prune(now=135.0)  # older than 125 s goes; the newest 16 were kept anyway
    assert held.take(["h"]) == {"h": list(range(25, 40))}
    assert held.take(["h"]) == {} and len(held) == 0


LEASE_S = 60


@pytest.fixture
def fleet(make_fleet, any_url):
    """Twelve houses with two hours of samples, the last of SLOT − 900."""
    return make_fleet(any_url, dict.fromkeys(HOUSES, SLOT - 900)), any_url


@pytest.fixture
def shared(make_fleet, shared_url):
    """The fleet on PostgreSQL, where replicas share it."""
    return make_fleet(shared_url, dict.fromkeys(HOUSES, SLOT - 900)), shared_url


def replica(sessions, db_url, name, clock, kind="sim"):
    settings = Settings(
        db_url=db_url, zenoh_enabled=False, clock=kind, grace_s=0, step_lease_s=LEASE_S
    )
    return ControlService(sessions, settings, replica=name, clock=clock)


def steps_per_house(sessions, slot_s):
    with sessions() as db:
        rows = db.execute(
            select(ControlStep.house_id, func.count())
            .where(ControlStep.slot_s == slot_s)
            .group_by(ControlStep.house_id)
        )
        return dict(rows.all())


def measurement(house, slot_s):
    row = {"time": from_s(slot_s).isoformat(), "t_in_c": 20.4, "t_out_c": -2.0, "ghi_wm2": 0.0}
    return MeasurementMessage.model_validate({"house": house, "samples": [row]})


def lease_of(sessions, name):
    with sessions() as db:
        return db.scalar(select(Replica.lease_expires_s).where(Replica.name == name))


def test_replicas_agree_on_disjoint_owners_of_every_house(fleet, clock):
    sessions, db_url = fleet
    a, b = replica(sessions, db_url, "a", clock), replica(sessions, db_url, "b", clock)

    async def join():
        await a.members.join()
        await b.members.join()
        await a.renew()  # a now sees b too

    asyncio.run(join())
    if db_url.startswith("sqlite"):  # one replica: nothing is shared, each owns all
        assert a.live == () and a.members.mine(HOUSES) == HOUSES
        return
    assert a.live == b.live == ("a", "b")
    mine_a, mine_b = a.members.mine(HOUSES), b.members.mine(HOUSES)
    assert not set(mine_a) & set(mine_b) and sorted(mine_a + mine_b) == sorted(HOUSES)
    assert mine_a and mine_b


def test_a_dead_replicas_houses_and_held_samples_pass_on_at_the_first_renewal(shared, clock):
    sessions, db_url = shared
    a, b = replica(sessions, db_url, "a", clock), replica(sessions, db_url, "b", clock)

    async def run():
        await b.members.join()
        await a.members.join()
        assert a.live == ("a", "b")
        theirs = [h for h in HOUSES if not a.owns(h)]
        assert theirs and all(b.owns(h) for h in theirs)
        # Slot SLOT's readings reach both on Zenoh: a stores its own and holds b's; b dies
        # before storing or stepping any of its houses.
        for house in HOUSES:
            if a.owns(house):
                with sessions.begin() as db:
                    store_samples(db, house, measurement(house, SLOT).samples)
            else:
                a.hold(measurement(house, SLOT))
        day_ahead = [
            {"time": from_s(SLOT + 900 * i).isoformat(), "price_per_kwh": 1.5} for i in range(4)
        ]
        a.hold(PriceMessage.model_validate({"house": theirs[0], "prices": day_ahead}))
        await a.step_newest(a.members.mine(HOUSES))
        assert set(steps_per_house(sessions, SLOT)) == set(HOUSES) - set(theirs)
        # b renews no more: at the end of its lease, a's next renewal takes its houses.
        clock.advance(LEASE_S / 3)
        assert await a.renew() is None and a.live == ("a", "b")  # b's lease still runs
        clock.advance(2 * LEASE_S / 3)
        takeover = await a.renew()
        assert takeover is not None and a.live == ("a",)
        return theirs, await takeover

    theirs, taken = asyncio.run(run())
    assert sorted(r.house_id for r in taken) == sorted(theirs)
    assert steps_per_house(sessions, SLOT) == {h: 1 for h in HOUSES}
    with sessions() as db:  # the samples a held of b's houses are stored
        stored = db.scalars(select(Sample.house_id).where(Sample.time_s == SLOT)).all()
    assert sorted(stored) == sorted(HOUSES)
    with sessions() as db:  # and so are the prices it held
        prices = db.scalars(select(Price.slot_s).where(Price.house_id == theirs[0])).all()
    assert sorted(prices) == [SLOT + 900 * i for i in range(4)]


def test_a_house_is_stepped_once_while_two_replicas_disagree_on_its_owner(shared, clock):
    sessions, db_url = shared
    a, b = replica(sessions, db_url, "a", clock), replica(sessions, db_url, "b", clock)
    with sessions.begin() as db:
        for house in HOUSES:
            store_samples(db, house, measurement(house, SLOT).samples)

    async def both():
        await a.members.join()
        await b.members.join()  # b sees both, and owns some of them
        a.members.live = ("a",)  # a has not renewed since b joined: it believes it owns all
        assert b.live == ("a", "b") and b.members.mine(HOUSES)
        return await asyncio.gather(a.step_newest(HOUSES), b.step_newest(b.members.mine(HOUSES)))

    by_a, by_b = asyncio.run(both())
    assert len(by_a) + len(by_b) == len(HOUSES)
    assert steps_per_house(sessions, SLOT) == {h: 1 for h in HOUSES}


def test_a_replica_renews_its_lease_every_third_of_it_and_leaves_its_row_when_it_stops(
    shared, clock
):
    sessions, db_url = shared
    a = replica(sessions, db_url, "a", clock)
    started = clock.now()

    async def for_a_while():
        await clock.sleep(LEASE_S)  # the renewals of 0, 1/3 and 2/3 of the lease; then it stops
        return lease_of(sessions, "a")

    lease = asyncio.run(clock.drive(for_a_while(), a.membership()))
    assert lease == started + 2 * LEASE_S / 3 + LEASE_S
    with sessions() as db:
        assert repo.live_replicas(db, int(clock.now())) == []


def test_wall_clock_a_dead_replicas_houses_are_stepped_by_the_survivor_a_look_after_its_lease(
    shared, clock
):
    sessions, db_url = shared
    a = replica(sessions, db_url, "a", clock, kind="wall")
    b = replica(sessions, db_url, "b", clock, kind="wall")
    with sessions.begin() as db:
        for house in HOUSES:
            store_samples(db, house, measurement(house, SLOT).samples)
    deadline = SLOT + 900 - 30

    async def slot():
        await b.members.join()  # then b dies, before stepping any of its houses
        await a.members.join()
        await clock.drive(a.wall.slot(SLOT, deadline), a.membership())

    b_lease_ends = clock.now() + LEASE_S
    asyncio.run(slot())
    assert steps_per_house(sessions, SLOT) == {h: 1 for h in HOUSES}
    # A lease and a look (a third of it), not the deadline.
    assert b_lease_ends <= clock.now() <= b_lease_ends + LEASE_S / 3 < deadline


def test_a_replica_knows_its_hosts_predecessors_by_their_dead_process():
    me = f"box:{os.getpid()}:54a6aaaa"
    names = [
        me,
        f"box:{os.getpid()}:54a6bbbb",  # this pid, another tag: a predecessor (pids reused)
        "box:111:54a6cccc",  # a dead process of this host and namespace
        "box:222:54a6dddd",  # a live one
        "box:111:9f00eeee",  # another pid namespace (a container): not ours to judge
        "other:111:54a6ffff",  # another host's
        "not-a-replica-name",
    ]
    gone = gone_from_this_host(names, me, alive=lambda pid: pid == 222)
    assert gone == [f"box:{os.getpid()}:54a6bbbb", "box:111:54a6cccc"]


def test_a_restarted_replica_takes_its_predecessors_houses_at_once(shared, clock):
    sessions, db_url = shared
    now = int(clock.now())
    dead = f"{socket.gethostname()[:40]}:{2**22 + 17}:{namespace_key()}beef"  # past pid_max
    with sessions.begin() as db:  # killed a moment ago: its lease has a minute to run
        repo.renew_replica(db, dead, now, 60)
    other = "elsewhere:1:cafecafe"  # a live replica of another host stays
    with sessions.begin() as db:
        repo.renew_replica(db, other, now, 60)
    a = replica(sessions, db_url, replica_id(), clock)
    asyncio.run(a.members.join())
    assert a.live == tuple(sorted([a.members.replica, other]))
    with sessions() as db:
        assert dead not in repo.live_replicas(db, now)


def test_a_departed_replicas_held_messages_are_stored_whoever_owns_its_houses_now(shared, clock):
    sessions, db_url = shared
    a, b = replica(sessions, db_url, "a", clock), replica(sessions, db_url, "b", clock)

    async def run():
        await b.members.join()
        await a.members.join()
        theirs = [h for h in HOUSES if not a.owns(h)]
        for house in theirs:
            a.hold(measurement(house, SLOT))
        # A forecast a held, then corrected over REST after it (in the same second or a
        # later one: "since" includes its second): the correction stays.
        late = {"time": from_s(SLOT + 900).isoformat(), "t_out_c": -9.0}
        a.hold(ForecastMessage.model_validate({"house": theirs[0], "forecast": [late]}))
        with sessions.begin() as db:
            point = ForecastPointIn(time=from_s(SLOT + 900), t_out_c=-3.0)
            store_forecast(db, theirs[0], [point])
        # b dies and c starts in its place: some of b's houses pass to c, which holds nothing.
        with sessions.begin() as db:
            repo.remove_replica(db, "b")
            repo.renew_replica(db, "c", int(clock.now()), LEASE_S)
        takeover = await a.renew()
        assert takeover is not None
        await takeover
        return theirs

    theirs = asyncio.run(run())
    assert a.live == ("a", "c")
    assert any(not a.owns(h) for h in theirs)  # c's now
    with sessions() as db:
        stored = db.scalars(select(Sample.house_id).where(Sample.time_s == SLOT)).all()
        t_out = db.scalar(
            select(ForecastPoint.t_out_c).where(
                ForecastPoint.house_id == theirs[0], ForecastPoint.time_s == SLOT + 900
            )
        )
    assert set(theirs) <= set(stored)
    assert t_out == -3.0
