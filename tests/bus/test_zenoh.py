import json
import queue
import time

import pytest
import zenoh
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.bus.zenoh_bus import make_config
from service.demo import free_port
from service.schemas import from_s
from service.settings import Settings

START = 1763856000


def peer(connect: str) -> zenoh.Session:
    return zenoh.open(make_config("peer", connect=[connect]))


@pytest.fixture
def service(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = Settings(
        db_url=f"sqlite:///{tmp_path / 'h.db'}", clock="sim", zenoh_listen=[endpoint]
    )
    app = create_app(settings)
    with TestClient(app) as client:
        assert client.post("/api/v1/houses", json={"id": "h1"}).status_code == 201
        session = peer(endpoint)
        time.sleep(0.3)  # let the peers meet
        yield client, session, app
        session.close()


def measurement(k, house="h1", **changes):
    row = {"time": from_s(START + 900 * k).isoformat(), "t_in_c": 20.4, "t_out_c": 1.0}
    row.update(changes)
    return json.dumps({"schema_version": 1, "house": house, "samples": [row]})


def wait_for(q, timeout=10.0):
    return q.get(timeout=timeout)


def test_a_measurement_on_zenoh_gets_a_command_on_zenoh(service):
    client, session, _ = service
    commands, plans = queue.Queue(), queue.Queue()
    session.declare_subscriber("heatmpc/h1/command", lambda s: commands.put(s.payload.to_bytes()))
    session.declare_subscriber("heatmpc/h1/plan", lambda s: plans.put(s.payload.to_bytes()))
    time.sleep(0.2)
    session.put("heatmpc/h1/measurements", measurement(0))
    command = json.loads(wait_for(commands))
    assert command["house"] == "h1"
    assert command["slot"].startswith("2025-11-23T00:00:00")
    assert command["valid_until"].startswith("2025-11-23T00:15:00")
    assert command["mode"] == "mpc" and command["status"] == "optimal"
    assert 0 <= command["q_heat_w"] <= 3220
    plan = json.loads(wait_for(plans))
    assert len(plan["q_heat_w"]) == 96 and plan["house"] == "h1"
    # The step was persisted before the command went out.
    assert len(client.get("/api/v1/houses/h1/steps").json()) == 1
    replies = list(session.get("heatmpc/h1/status"))
    status = json.loads(replies[0].ok.payload.to_bytes())
    assert status["house"] == "h1" and status["last_status"] == "optimal"


def test_bad_payloads_are_counted_and_dropped(service):
    client, session, app = service
    session.put("heatmpc/h1/measurements", b"{not json")
    session.put("heatmpc/h1/measurements", measurement(0, house="h2"))  # another house's data
    session.put("heatmpc/h1/measurements", measurement(1, t_in_c=float("nan")))
    session.put("heatmpc/ghost/measurements", measurement(0, house="ghost"))
    session.put("heatmpc/h1/measurements", measurement(2))
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not client.get("/api/v1/houses/h1/samples").json():
        time.sleep(0.05)
    time.sleep(0.3)
    stored = client.get("/api/v1/houses/h1/samples").json()
    assert [s["time"][:19] for s in stored] == ["2025-11-23T00:30:00"]
    dropped = app.state.bus.dropped
    assert dropped["malformed measurements"] == 2
    assert dropped["measurements of another house"] == 1
    assert dropped["measurements of an unknown house"] == 1


def test_shadow_plans_without_commanding_and_manual_commands_a_setpoint(service):
    client, session, _ = service
    commands, plans = queue.Queue(), queue.Queue()
    session.declare_subscriber("heatmpc/h1/command", lambda s: commands.put(s.payload.to_bytes()))
    session.declare_subscriber("heatmpc/h1/plan", lambda s: plans.put(s.payload.to_bytes()))
    time.sleep(0.2)
    client.patch("/api/v1/houses/h1", json={"mode": "shadow"})
    session.put("heatmpc/h1/measurements", measurement(0))
    assert len(json.loads(wait_for(plans))["q_heat_w"]) == 96
    with pytest.raises(queue.Empty):
        commands.get(timeout=1.0)
    client.patch("/api/v1/houses/h1", json={"mode": "manual", "manual_setpoint_c": 19.5})
    session.put("heatmpc/h1/measurements", measurement(1))
    command = json.loads(wait_for(commands))
    assert command["mode"] == "manual"
    assert command["setpoint_c"] == 19.5 and command["q_heat_w"] is None
    steps = client.get("/api/v1/houses/h1/steps").json()
    assert [s["mode"] for s in steps] == ["shadow", "manual"]
    assert steps[0]["command_w"] is None
