"""``heatmpc serve`` as a user starts it: a real process, killed without warning."""

import subprocess
import time

import httpx
import pytest

from service.demo import free_port
from service.schemas.common import from_s
from tests.support.cli import heatmpc_executable
from tests.support.services import Service

START = 1763856000


@pytest.fixture
def service(tmp_path, db_url):
    svc = Service(tmp_path, db_url)
    yield svc
    svc.stop()


def sample(k):
    return {
        "time": from_s(START + 900 * k).isoformat(),
        "t_in_c": 20.0 + 0.01 * (k % 50),
        "t_out_c": 1.0,
        "ghi_wm2": 0.0,
        "q_heat_w": 500.0,
    }


@pytest.mark.slow
def test_sigkill_right_after_a_2xx_loses_no_acknowledged_sample(service):
    client = service.start()
    assert client.post("/api/v1/houses", json={"id": "h1"}).status_code == 201
    acknowledged = []
    for round_ in range(3):
        for k in range(round_ * 40, round_ * 40 + 40, 10):
            batch = [sample(j) for j in range(k, k + 10)]
            r = client.post("/api/v1/houses/h1/samples", json={"samples": batch})
            assert r.status_code == 200
            acknowledged += [s["time"] for s in batch]
        service.kill()  # right after the last 2xx
        client = service.start()
    stored = client.get("/api/v1/houses/h1/samples").json()
    assert len(stored) == len(acknowledged) == 120
    steps = client.get("/api/v1/houses/h1/steps").json()
    slots = [s["slot"] for s in steps]
    assert len(slots) == len(set(slots))  # no slot commanded twice
    assert steps[-1]["slot"][:19] == from_s(START + 900 * 119).isoformat()[:19]
    # After the restart the loop goes on, with the same version.
    r = client.post("/api/v1/houses/h1/samples", json={"samples": [sample(120)]})
    assert r.status_code == 200
    after = client.get("/api/v1/houses/h1/steps").json()
    assert after[-1]["slot"][:19] == from_s(START + 900 * 120).isoformat()[:19]
    assert after[-1]["version"] == steps[-1]["version"] == 1
    assert abs(after[-1]["error_c"]) < 0.5  # the state was carried, not restarted


def test_writes_without_the_token_are_refused(service):
    client = service.start()
    anonymous = httpx.post(f"{service.url}/api/v1/houses", json={"id": "h9"})
    assert anonymous.status_code == 401
    assert client.get("/api/v1/houses").json() == []


def test_bad_settings_stop_the_service_at_start_up_with_the_field(heatmpc_here, tmp_path):
    config = tmp_path / "heatmpc.json"
    config.write_text('{"zenoh_prefix": "a/*"}')
    done = heatmpc_here("serve", "--config", str(config), "--no-zenoh")
    assert done.returncode == 2
    assert "setting zenoh_prefix" in done.stderr


def test_an_unreadable_zenoh_configuration_stops_the_service_at_start_up(heatmpc, tmp_path):
    config = tmp_path / "zenoh.json5"
    config.write_text("{ mode: ")
    done = heatmpc("serve", "--zenoh-config", str(config), "--db", f"sqlite:///{tmp_path / 'h.db'}")
    assert done.returncode == 2
    assert "the Zenoh configuration" in done.stderr


def test_db_upgrade_migrates_a_fresh_file(heatmpc_here, tmp_path):
    done = heatmpc_here("db", "upgrade", "--db", f"sqlite:///{tmp_path / 'new.db'}")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "new.db").exists()


def test_db_upgrade_migrates_a_postgresql_database_from_a_plain_url(heatmpc_here, pg_url):
    assert pg_url.startswith("postgresql://")  # as a user writes it, without the driver
    done = heatmpc_here("db", "upgrade", "--db", pg_url)
    assert done.returncode == 0, done.stderr
    again = heatmpc_here("db", "upgrade", "--db", pg_url)
    assert again.returncode == 0, again.stderr
    assert "at the latest schema" in again.stdout


def test_a_database_that_is_not_there_stops_the_service_with_one_line(heatmpc, tmp_path):
    config = tmp_path / "heatmpc.json"
    config.write_text('{"db_connect_timeout_s": 1}')
    port = free_port()  # nothing listens there
    url = f"postgresql://nobody:s3cret@127.0.0.1:{port}/x"
    done = heatmpc("serve", "--no-zenoh", "--config", str(config), "--db", url)
    assert done.returncode == 1
    assert done.stdout == ""
    assert done.stderr.splitlines() == [
        f"heatmpc serve: error: the database postgresql://nobody:***@127.0.0.1:{port}/x "
        'did not answer in 1 s: connection failed: connection to server at "127.0.0.1", '
        f"port {port} failed: Connection refused; "
        "Is the server running on that host and accepting TCP/IP connections?"
    ]


@pytest.mark.slow  # a PostgreSQL cluster of its own, stopped and started
def test_the_service_waits_for_a_database_that_comes_up_late(own_pg_cluster, tmp_path):
    url = own_pg_cluster.create_database()
    own_pg_cluster.halt()
    port = free_port()
    log = tmp_path / "serve.log"
    with log.open("ab") as out:
        process = subprocess.Popen(
            [heatmpc_executable(), "-v", "serve", "--no-zenoh", "--db", url, "--port", str(port)],
            stdout=out,
            stderr=out,
        )
    try:
        deadline = time.monotonic() + 30
        while "again in" not in log.read_text():  # it tried, and waits
            assert process.poll() is None, log.read_text()
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        own_pg_cluster.start()
        while True:
            assert process.poll() is None, log.read_text()
            assert time.monotonic() < deadline + 30, log.read_text()
            try:
                if httpx.get(f"http://127.0.0.1:{port}/health").json()["database"] is True:
                    break
            except httpx.TransportError:
                time.sleep(0.1)
    finally:
        process.terminate()
        process.wait(10)
