"""The job runner's process pool, as ``heatmpc serve`` starts and stops it."""

import time

import pytest

from service.demo import sample_rows
from service.sim.rc_plant import example_series
from tests.support.services import Service


@pytest.mark.slow  # a service as a process, a full job in its pool, its shutdown
def test_a_service_that_ran_a_job_stops_without_leaking_its_pools_semaphores(tmp_path):
    service = Service(tmp_path, f"sqlite:///{tmp_path / 'heatmpc.db'}")
    client = service.start()
    try:
        assert client.post("/api/v1/houses", json={"id": "h1"}).status_code == 201
        rows = sample_rows(example_series(days=8))
        assert client.post("/api/v1/houses/h1/samples", json={"samples": rows}).status_code == 200
        job = client.post("/api/v1/houses/h1/jobs", json={"strategy": "partial"}).json()
        deadline = time.monotonic() + 120
        while client.get(f"/api/v1/jobs/{job['id']}").json()["status"] not in ("done", "failed"):
            assert time.monotonic() < deadline, "the job did not finish"
            time.sleep(0.5)
    finally:
        client.close()
        service.stop()
    time.sleep(2)  # the resource tracker reports after the service has exited
    log = (tmp_path / "serve.log").read_text()
    assert "Application shutdown complete" in log
    assert "leaked semaphore" not in log
