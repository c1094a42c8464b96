"""``GET /metrics`` and the log lines of a real ``heatmpc serve``, driven over REST and Zenoh."""

import json
import os
import subprocess

import httpx
import pytest
import zenoh
from prometheus_client.parser import text_string_to_metric_families

from service.bus.zenoh_bus import make_config
from service.demo import free_port, sample_rows
from service.observability.metrics import REGISTRY, record_step
from service.sim.rc_plant import example_series
from tests.support.cli import heatmpc_executable
from tests.support.rest import wait_job
from tests.support.waiting import wait_for
from tests.support.zenoh_sessions import wait_for_subscribers

TOKEN = "metrics-t0ken"


def scrape(client):
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    found = {}
    for family in text_string_to_metric_families(r.text):
        for sample in family.samples:
            found[(sample.name, tuple(sorted(sample.labels.items())))] = sample.value
    return found


@pytest.fixture
def serve_json(tmp_path):
    """``heatmpc serve --log-format json`` with Zenoh listening on loopback."""
    port, endpoint = free_port(), f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "serve.log"
    with open(log, "wb") as out:
        process = subprocess.Popen(
            [
                *(heatmpc_executable(), "serve", "--clock", "sim", "--port", str(port)),
                *("--db", f"sqlite:///{tmp_path / 'h.db'}", "--log-format", "json"),
                *("--zenoh-mode", "peer", "--zenoh-listen", endpoint),
            ],
            stdout=out,
            stderr=out,
            env={**os.environ, "HEATMPC_API_TOKEN": TOKEN, "HEATMPC_READ_TOKEN": "r"},
        )
    client = (
        httpx.Client(  # a sample's POST waits for its step: more than httpx's 5 s on a busy machine
            base_url=f"http://127.0.0.1:{port}",
            headers={"Authorization": f"Bearer {TOKEN}"},
            timeout=30.0,
        )
    )

    def up():
        assert process.poll() is None, log.read_text()
        return client.get("/health").status_code == 200

    wait_for(up, 30, what="the service to answer /health", ignoring=(httpx.TransportError,))
    yield client, endpoint, log
    client.close()
    process.terminate()
    process.wait(15)


def test_the_metrics_count_what_came_in_and_what_the_jobs_did(serve_json):
    client, endpoint, log = serve_json
    assert httpx.get(f"{client.base_url}/metrics").status_code == 401  # the read token rules
    rows = sample_rows(example_series(days=8))
    assert client.post("/api/v1/houses", json={"id": "h1"}).status_code == 201
    rest, by_zenoh = rows[:-3], rows[-3:]
    assert client.post("/api/v1/houses/h1/samples", json={"samples": rest}).status_code == 200
    with zenoh.open(make_config("peer", connect=[endpoint])) as session:
        wait_for_subscribers(session, "heatmpc/h1/measurements")
        for row in by_zenoh:
            message = {"schema_version": 1, "house": "h1", "samples": [row]}
            session.put("heatmpc/h1/measurements", json.dumps(message))
        session.put("heatmpc/h1/measurements", b"{not json")
        session.put("heatmpc/h9/measurements", json.dumps({**message, "house": "h9"}))
        wait_for(
            lambda: len(client.get("/api/v1/houses/h1/steps").json()) >= 2,
            20,
            what="the Zenoh samples stepped",
            interval_s=0.2,
        )
        job = client.post("/api/v1/houses/h1/jobs", json={"strategy": "partial"}).json()
        wait_job(client, job["id"])
        got = scrape(client)
    assert got[("heatmpc_samples_ingested_total", (("path", "rest"),))] == len(rest)
    assert got[("heatmpc_samples_ingested_total", (("path", "zenoh"),))] == len(by_zenoh)
    assert got[("heatmpc_payloads_dropped_total", (("reason", "malformed measurements"),))] == 1
    assert (
        got[("heatmpc_payloads_dropped_total", (("reason", "measurements of an unknown house"),))]
        == 1
    )
    assert got[("heatmpc_bus_connected", ())] == 1
    version = client.get("/api/v1/houses/h1/parameter-sets").json()[-1]
    assert version["version"] == 2
    assert got[("heatmpc_jobs_total", (("outcome", version["status"]),))] == 1
    assert got[("heatmpc_parameter_versions_total", (("verdict", version["status"]),))] == 1
    assert ("heatmpc_process_resident_memory_bytes", ()) in got
    steps = client.get("/api/v1/houses/h1/steps").json()
    assert got[("heatmpc_control_steps_total", (("status", "optimal"),))] == len(steps)

    lines = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    logged = [line for line in lines if line["logger"] == "heatmpc.step"]
    assert [(line["house"], line["status"]) for line in logged] == [("h1", "optimal")] * len(steps)
    assert all(line["command_w"] == s["command_w"] for line, s in zip(logged, steps, strict=True))
    jobs = [line for line in lines if line["logger"] == "heatmpc.job"]
    assert len(jobs) == 1
    assert jobs[0]["house"] == "h1" and jobs[0]["outcome"] == version["status"]
    assert jobs[0]["reason"] == version["reason"]
    assert any(line["logger"].startswith("uvicorn") for line in lines)  # access lines too


def test_a_step_is_counted_by_status_and_fallback_with_its_solve_time_and_error_s():
    def value(name, **labels):
        return REGISTRY.get_sample_value(name, labels) or 0.0

    before = (
        value("heatmpc_control_steps_total", status="optimal"),
        value("heatmpc_control_step_fallbacks_total", fallback="forecast_persistence"),
        value("heatmpc_mpc_solve_seconds_count"),
        value("heatmpc_mpc_solve_seconds_bucket", le="0.05"),
    )
    record_step("h-metrics", "optimal", ["forecast_persistence"], 0.02, 3.5)
    record_step("h-metrics", "optimal", [], None, 1.25)
    after = (
        value("heatmpc_control_steps_total", status="optimal"),
        value("heatmpc_control_step_fallbacks_total", fallback="forecast_persistence"),
        value("heatmpc_mpc_solve_seconds_count"),
        value("heatmpc_mpc_solve_seconds_bucket", le="0.05"),
    )
    assert [b - a for a, b in zip(before, after, strict=True)] == [2, 1, 1, 1]
    assert value("heatmpc_error_s_kelvin", house="h-metrics") == 1.25  # the last step's
