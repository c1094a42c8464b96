from fastapi.testclient import TestClient

from service.api.app import create_app
from service.settings import Settings
from service.sim.rc_plant import example_series
from service.store.db import make_engine, make_sessions
from service.store.models import Job
from tests.support.rest import START, sample_rows, wait_job


def test_a_job_interrupted_by_a_crash_is_queued_again_and_finishes(db_url):
    settings = Settings(db_url=db_url, zenoh_enabled=False, clock="sim")
    data = example_series(7.0, seed=4, start_s=START)
    rows = sample_rows(data, with_gains=False)
    with TestClient(create_app(settings)) as client:
        client.post("/api/v1/houses", json={"id": "h1"})
        client.post("/api/v1/houses/h1/samples", json={"samples": rows})
    # As a service killed mid-fit leaves it: claimed, running, never finished.
    sessions = make_sessions(make_engine(settings.db_url))
    with sessions.begin() as db:
        db.add(
            Job(
                house_id="h1",
                kind="identify",
                trigger="request",
                strategy="partial",
                status="running",
                training_start_s=START,
                training_end_s=START + 7 * 86400,
                requested_s=0,
                started_s=1,
                attempts=1,
                error="",
            )
        )
    with TestClient(create_app(settings)) as client:
        job = wait_job(client, 1)
        assert job["status"] == "done"
        assert job["result_version"] == 2
    with sessions() as db:
        assert db.get(Job, 1).attempts == 2
    sessions.kw["bind"].dispose()
