"""Houses sticky to a replica: rendezvous ownership over the replicas' leases (docs/replicas.md)."""

import asyncio
import os
import socket
import time

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update

from service.api.app import create_app
from service.control.ingest import store_forecast, store_samples
from service.control.jobs import replica_id
from service.control.membership import Held, gone_from_this_host, namespace_key, owned, owner_of
from service.control.service import ControlService
from service.schemas.bus import ForecastMessage, MeasurementMessage, PriceMessage
from service.schemas.common import from_s
from service.schemas.rest import ForecastPointIn
from service.settings import Settings
from service.store import repo
from service.store.db import make_engine, make_sessions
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


@pytest.fixture
def fleet(db_url):
    """Twelve houses with two hours of samples, the last of SLOT − 900 (sim clock)."""
    settings = Settings(db_url=db_url, zenoh_enabled=False, clock="wall")
    with TestClient(create_app(settings)) as client:
        for house in HOUSES:
            assert client.post("/api/v1/houses", json={"id": house}).status_code == 201
            rows = [
                {"time": from_s(t).isoformat(), "t_in_c": 20.5, "t_out_c": -2.0, "ghi_wm2": 0.0}
                for t in range(SLOT - 8 * 900, SLOT, 900)
            ]
            response = client.post(f"/api/v1/houses/{house}/samples", json={"samples": rows})
            assert response.status_code == 200, response.text
    engine = make_engine(db_url)
    sessions = make_sessions(engine)
    with sessions() as db:  # the app's replica left its row when it stopped
        assert repo.live_replicas(db, repo.now_s()) == []
    yield sessions, db_url
    engine.dispose()


def replica(sessions, db_url, name, clock="sim", lease_s=3):
    settings = Settings(
        db_url=db_url, zenoh_enabled=False, clock=clock, grace_s=0, step_lease_s=lease_s
    )
    return ControlService(sessions, settings, replica=name)


def shared_only(db_url):
    if db_url.startswith("sqlite"):
        pytest.skip("SQLite runs one replica, which owns every house")


def dies(sessions, name):
    """``name``'s lease ends (it stopped renewing it)."""
    with sessions.begin() as db:
        db.execute(update(Replica).where(Replica.name == name).values(lease_expires_s=0))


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


def test_replicas_agree_on_disjoint_owners_of_every_house(fleet):
    sessions, db_url = fleet
    a, b = replica(sessions, db_url, "a"), replica(sessions, db_url, "b")
    asyncio.run(a.join())
    asyncio.run(b.join())
    asyncio.run(a._membership())  # a now sees b too
    if db_url.startswith("sqlite"):  # one replica: nothing is shared, each owns all
        assert a.live == () and a.mine(HOUSES) == HOUSES
        return
    assert a.live == b.live == ("a", "b")
    mine_a, mine_b = a.mine(HOUSES), b.mine(HOUSES)
    assert not set(mine_a) & set(mine_b) and sorted(mine_a + mine_b) == sorted(HOUSES)
    assert mine_a and mine_b


def test_a_dead_replicas_houses_and_held_samples_pass_on_within_the_slot(fleet):
    sessions, db_url = fleet
    shared_only(db_url)
    # The renewals are called here, not timed; held samples are kept three leases.
    a, b = replica(sessions, db_url, "a", lease_s=60), replica(sessions, db_url, "b", lease_s=60)
    asyncio.run(b.join())
    asyncio.run(a.join())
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
    asyncio.run(a.step_newest(a.mine(HOUSES)))
    assert set(steps_per_house(sessions, SLOT)) == set(HOUSES) - set(theirs)
    dies(sessions, "b")
    started = time.monotonic()

    async def renewal():
        takeover = await a._membership()  # the next renewal: b's houses are a's now
        assert takeover is not None
        return await takeover

    asyncio.run(renewal())
    assert a.live == ("a",)
    assert steps_per_house(sessions, SLOT) == {h: 1 for h in HOUSES}
    assert time.monotonic() - started < 60
    with sessions() as db:  # the samples a held of b's houses are stored
        stored = db.scalars(select(Sample.house_id).where(Sample.time_s == SLOT)).all()
    assert sorted(stored) == sorted(HOUSES)
    with sessions() as db:  # and so are the prices it held
        prices = db.scalars(select(Price.slot_s).where(Price.house_id == theirs[0])).all()
    assert sorted(prices) == [SLOT + 900 * i for i in range(4)]


def test_a_house_is_stepped_once_while_two_replicas_disagree_on_its_owner(fleet):
    sessions, db_url = fleet
    shared_only(db_url)
    a, b = replica(sessions, db_url, "a"), replica(sessions, db_url, "b")
    asyncio.run(a.join())
    asyncio.run(b.join())  # b sees both, and owns some of them
    a.live = ("a",)  # a has not renewed since b joined: it believes it owns every house
    assert b.live == ("a", "b") and b.mine(HOUSES)
    with sessions.begin() as db:
        for house in HOUSES:
            store_samples(db, house, measurement(house, SLOT).samples)

    async def both():
        return await asyncio.gather(a.step_newest(HOUSES), b.step_newest(b.mine(HOUSES)))

    by_a, by_b = asyncio.run(both())
    assert len(by_a) + len(by_b) == len(HOUSES)
    assert steps_per_house(sessions, SLOT) == {h: 1 for h in HOUSES}


def test_a_stopping_replica_leaves_its_row(fleet):
    sessions, db_url = fleet
    shared_only(db_url)
    a = replica(sessions, db_url, "a")

    async def run_briefly():
        task = asyncio.create_task(a.membership())
        await asyncio.sleep(0.5)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)

    asyncio.run(run_briefly())
    with sessions() as db:
        assert repo.live_replicas(db, repo.now_s()) == []


def test_wall_clock_a_dead_replicas_houses_are_stepped_by_the_survivor_within_the_slot(fleet):
    sessions, db_url = fleet
    shared_only(db_url)
    a = replica(sessions, db_url, "a", clock="wall")
    b = replica(sessions, db_url, "b", clock="wall")
    asyncio.run(b.join())
    asyncio.run(a.join())
    with sessions.begin() as db:
        for house in HOUSES:
            store_samples(db, house, measurement(house, SLOT).samples)
    dies(sessions, "b")  # before stepping any of its houses

    async def slot():
        renewing = asyncio.create_task(a.membership())
        try:
            await a.wall_slot(SLOT, time.time() + 60)
        finally:
            renewing.cancel()
            await asyncio.gather(renewing, return_exceptions=True)

    started = time.monotonic()
    asyncio.run(slot())
    assert steps_per_house(sessions, SLOT) == {h: 1 for h in HOUSES}
    assert time.monotonic() - started < 30  # a lease and a look, not the deadline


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


def test_a_restarted_replica_takes_its_predecessors_houses_at_once(fleet):
    sessions, db_url = fleet
    shared_only(db_url)
    dead = f"{socket.gethostname()[:40]}:{2**22 + 17}:{namespace_key()}beef"  # past pid_max
    with sessions.begin() as db:  # killed a moment ago: its lease has a minute to run
        repo.renew_replica(db, dead, repo.now_s(), 60)
    other = "elsewhere:1:cafecafe"  # a live replica of another host stays
    with sessions.begin() as db:
        repo.renew_replica(db, other, repo.now_s(), 60)
    a = replica(sessions, db_url, "a")
    a.replica = replica_id()
    asyncio.run(a.join())
    assert a.live == tuple(sorted([a.replica, other]))
    with sessions() as db:
        assert dead not in repo.live_replicas(db, repo.now_s())


def test_a_departed_replicas_held_messages_are_stored_whoever_owns_its_houses_now(fleet):
    sessions, db_url = fleet
    shared_only(db_url)
    a, b = replica(sessions, db_url, "a", lease_s=60), replica(sessions, db_url, "b", lease_s=60)
    asyncio.run(b.join())
    asyncio.run(a.join())
    theirs = [h for h in HOUSES if not a.owns(h)]
    for house in theirs:
        a.hold(measurement(house, SLOT))
    # A forecast a held, then corrected over REST after it: the correction stays.
    late = {"time": from_s(SLOT + 900).isoformat(), "t_out_c": -9.0}
    a.hold(ForecastMessage.model_validate({"house": theirs[0], "forecast": [late]}))
    time.sleep(1.1)  # the correction comes a second later
    with sessions.begin() as db:
        store_forecast(db, theirs[0], [ForecastPointIn(time=from_s(SLOT + 900), t_out_c=-3.0)])
    # b dies and c starts in its place: some of b's houses pass to c, which holds nothing.
    with sessions.begin() as db:
        repo.remove_replica(db, "b")
        repo.renew_replica(db, "c", repo.now_s(), 60)

    async def renewal():
        takeover = await a._membership()
        assert takeover is not None
        return await takeover

    asyncio.run(renewal())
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
