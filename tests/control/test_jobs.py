"""Re-identification jobs shared by two services (real processes) on one PostgreSQL database."""

import json
import time

import pytest
from sqlalchemy import func, select

from service.control.jobs import JOB_LEASE_S
from service.sim.rc_plant import example_series
from service.store.db import make_engine, make_sessions
from service.store.models import Job, ParameterSet
from tests.support.rest import START, sample_rows, wait_job
from tests.support.services import Service

HOUSES = 6
WORKERS = 2


@pytest.fixture
def replicas(tmp_path, pg_url):
    env = {"HEATMPC_JOB_WORKERS": str(WORKERS)}
    both = [Service(tmp_path, pg_url, name=f"replica-{i}", env=env) for i in (1, 2)]
    yield both
    for replica in both:
        replica.stop()


@pytest.mark.slow  # two services as processes, six fits
def test_two_replicas_share_the_queue_and_do_every_job_exactly_once(replicas, pg_url):
    first, second = (replica.start() for replica in replicas)
    history = sample_rows(example_series(7.0, seed=4, start_s=START))
    houses = [f"h{i}" for i in range(HOUSES)]
    for i, house in enumerate(houses):
        client = (first, second)[i % 2]  # REST works on every replica
        assert client.post("/api/v1/houses", json={"id": house}).status_code == 201
        r = client.post(f"/api/v1/houses/{house}/samples", json={"samples": history})
        assert r.status_code == 200
    jobs = []
    for i, house in enumerate(houses):
        r = (second, first)[i % 2].post(
            f"/api/v1/houses/{house}/jobs", json={"strategy": "partial"}
        )
        assert r.status_code == 202
        jobs.append(r.json()["id"])

    engine = make_engine(pg_url)
    sessions = make_sessions(engine)
    most_at_once: dict[str, int] = {}
    deadline = time.monotonic() + 180
    while True:
        with sessions() as db:
            running = db.execute(
                select(Job.claimed_by, func.count())
                .where(Job.status == "running")
                .group_by(Job.claimed_by)
            ).all()
            open_jobs = db.scalar(
                select(func.count()).select_from(Job).where(Job.status.in_(("queued", "running")))
            )
        for replica, count in running:
            most_at_once[replica] = max(most_at_once.get(replica, 0), count)
        if open_jobs == 0:
            break
        assert time.monotonic() < deadline, "jobs were left behind"
        time.sleep(0.1)

    with sessions() as db:
        done = list(db.scalars(select(Job).order_by(Job.id)))
        versions = list(db.scalars(select(ParameterSet).where(ParameterSet.trigger == "request")))
    engine.dispose()
    assert [j.id for j in done] == sorted(jobs)
    assert {j.status for j in done} == {"done"}
    assert {j.attempts for j in done} == {1}  # nobody ran a job twice
    # One new version per job, each house's version 2, recorded by the replica that ran it.
    assert sorted((v.house_id, v.version) for v in versions) == [(h, 2) for h in houses]
    assert sorted(j.result_version for j in done) == [2] * HOUSES
    # job_workers = 2: a replica runs two jobs at once, never more.
    assert max(most_at_once.values()) == WORKERS
    print(json.dumps({"jobs": len(done), "by_replica": most_at_once}))


@pytest.mark.slow  # a SIGKILL, a lease to run out and two full fits: the full suite's
def test_a_job_of_a_replica_killed_mid_fit_is_finished_by_the_other(tmp_path, pg_url):
    """The killed replica's lease runs out; the other queues the job again and runs it."""
    lease = {"HEATMPC_JOB_LEASE_S": "8"}  # short, so that the test need not wait 30 s
    both = [Service(tmp_path, pg_url, name=f"replica-{i}", env=lease) for i in (1, 2)]
    try:
        first, second = (replica.start() for replica in both)
        history = sample_rows(example_series(7.0, seed=4, start_s=START))
        assert first.post("/api/v1/houses", json={"id": "h1"}).status_code == 201
        assert first.post("/api/v1/houses/h1/samples", json={"samples": history}).status_code == 200
        job_id = first.post("/api/v1/houses/h1/jobs", json={"strategy": "full"}).json()["id"]
        engine = make_engine(pg_url)
        sessions = make_sessions(engine)
        deadline = time.monotonic() + 60
        while True:
            with sessions() as db:
                owner = db.get(Job, job_id).claimed_by
            if owner is not None:
                break
            assert time.monotonic() < deadline, "nobody claimed the job"
            time.sleep(0.05)
        pids = [replica.process.pid for replica in both]
        victim = pids.index(int(owner.split(":")[1]))
        both[victim].kill()  # mid-fit: a full re-identification takes seconds
        survivor = (first, second)[1 - victim]
        job = wait_job(survivor, job_id, timeout=JOB_LEASE_S + 120)
        with sessions() as db:
            stored = db.get(Job, job_id)
            versions = db.scalar(
                select(func.count()).select_from(ParameterSet).where(ParameterSet.version > 1)
            )
        engine.dispose()
        assert job["status"] == "done"
        assert stored.attempts == 2 and stored.claimed_by != owner
        assert int(stored.claimed_by.split(":")[1]) == pids[1 - victim]
        assert versions == 1
    finally:
        for replica in both:
            replica.stop()
