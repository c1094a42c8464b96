import json
import queue

import pytest

from service.bus.signing import house_key, verify
from service.bus.zenoh_bus import LOOPBACK, make_config, zenoh_config
from service.core.device_response import prior_response
from service.schemas.common import MAX_BATCH, from_s
from service.settings import Settings
from tests.support.services import COMMAND_SECRET
from tests.support.waiting import wait_for
from tests.support.zenoh_sessions import wait_for_subscribers

START = 1763856000
SECRET = COMMAND_SECRET


def measurement(k, house="h1", **changes):
    row = {"time": from_s(START + 900 * k).isoformat(), "t_in_c": 20.4, "t_out_c": 1.0}
    row.update(changes)
    return json.dumps({"schema_version": 1, "house": house, "samples": [row]})


def heard(q, timeout=10.0):
    return q.get(timeout=timeout)


def test_a_measurement_on_zenoh_gets_a_command_on_zenoh(service):
    client, session, app = service
    commands, plans = queue.Queue(), queue.Queue()
    session.declare_subscriber("heatmpc/h1/command", lambda s: commands.put(s.payload.to_bytes()))
    session.declare_subscriber("heatmpc/h1/plan", lambda s: plans.put(s.payload.to_bytes()))
    wait_for_subscribers(app.state.bus.session, "heatmpc/h1/command", "heatmpc/h1/plan")
    session.put("heatmpc/h1/measurements", measurement(0))
    command = json.loads(heard(commands))
    assert command["house"] == "h1"
    assert command["slot"].startswith("2025-11-23T00:00:00")
    assert command["valid_until"].startswith("2025-11-23T00:15:00")
    assert command["mode"] == "mpc" and command["status"] == "optimal"
    assert 0 <= command["q_heat_w"] <= 3220
    verify(command, house_key(SECRET.encode(), "h1"))  # signed with the house's key
    plan = json.loads(heard(plans))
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
    wait_for(lambda: client.get("/api/v1/houses/h1/samples").json(), 10, what="the good sample")
    wait_for(lambda: sum(app.state.bus.dropped.values()) >= 4, 10, what="four payloads dropped")
    stored = client.get("/api/v1/houses/h1/samples").json()
    assert [s["time"][:19] for s in stored] == ["2025-11-23T00:30:00"]
    dropped = app.state.bus.dropped
    assert dropped["malformed measurements"] == 2
    assert dropped["measurements of another house"] == 1
    assert dropped["measurements of an unknown house"] == 1


def test_shadow_plans_without_commanding_and_manual_commands_a_setpoint(service):
    client, session, app = service
    commands, plans = queue.Queue(), queue.Queue()
    session.declare_subscriber("heatmpc/h1/command", lambda s: commands.put(s.payload.to_bytes()))
    session.declare_subscriber("heatmpc/h1/plan", lambda s: plans.put(s.payload.to_bytes()))
    wait_for_subscribers(app.state.bus.session, "heatmpc/h1/command", "heatmpc/h1/plan")
    client.patch("/api/v1/houses/h1", json={"mode": "shadow"})
    session.put("heatmpc/h1/measurements", measurement(0))
    assert len(json.loads(heard(plans))["q_heat_w"]) == 96
    # A step publishes its command before its plan, in order on the one link: none came.
    assert commands.empty()
    client.patch("/api/v1/houses/h1", json={"mode": "manual", "manual_setpoint_c": 19.5})
    session.put("heatmpc/h1/measurements", measurement(1))
    command = json.loads(heard(commands))
    assert command["mode"] == "manual"
    assert command["setpoint_c"] == 19.5 and command["q_heat_w"] is None
    steps = client.get("/api/v1/houses/h1/steps").json()
    assert [s["mode"] for s in steps] == ["shadow", "manual"]
    assert steps[0]["command_w"] is None


def rows(n, start=0):
    return [
        {"time": from_s(START + 900 * (start + k)).isoformat(), "t_in_c": 20.0, "t_out_c": 1.0}
        for k in range(n)
    ]


def forecast(times):
    points = [{"time": from_s(t).isoformat(), "t_out_c": 1.0} for t in times]
    return json.dumps({"schema_version": 1, "house": "h1", "forecast": points})


def test_the_bus_holds_payloads_to_the_rules_of_rest_and_counts_what_it_drops(service):
    client, session, app = service
    too_many = {"samples": rows(MAX_BATCH + 1)}
    refused = client.post("/api/v1/houses/h1/samples", json=too_many)
    assert refused.status_code == 422 and f"at most {MAX_BATCH}" in refused.text
    session.put("heatmpc/h1/measurements", json.dumps({"house": "h1", **too_many}))
    for times in ([START, START], [START + 900, START]):  # repeated, then decreasing
        assert (
            client.post("/api/v1/houses/h1/forecasts", json=json.loads(forecast(times))).status_code
            == 422
        )
        session.put("heatmpc/h1/forecast", forecast(times))
    session.put("heatmpc/h1/forecast", forecast([START, START + 900]))  # as REST takes it
    wait_for(lambda: client.get("/api/v1/houses/h1/forecasts").json(), 10, what="the good forecast")
    wait_for(lambda: sum(app.state.bus.dropped.values()) >= 3, 10, what="three payloads dropped")
    assert client.get("/api/v1/houses/h1/samples").json() == []
    assert len(client.get("/api/v1/houses/h1/forecasts").json()) == 2
    expected = {"measurements with too many samples": 1, "malformed forecast": 2}
    assert app.state.bus.dropped == expected
    assert client.get("/health").json()["dropped"] == expected
    assert client.get("/api/v1/houses/h1/status").json()["dropped"] == expected
    replies = list(session.get("heatmpc/h1/status"))
    assert json.loads(replies[0].ok.payload.to_bytes())["dropped"] == expected


def test_a_session_given_no_endpoint_listens_on_loopback_only(tmp_path):
    def listens(config):
        return json.loads(config.get_json("listen/endpoints"))

    assert listens(make_config("peer")) == LOOPBACK
    assert listens(make_config("router")) == LOOPBACK
    assert listens(make_config("peer", listen=["tcp/0.0.0.0:7447"])) == ["tcp/0.0.0.0:7447"]
    named = tmp_path / "zenoh.json5"
    named.write_text('{"listen": {"endpoints": ["tcp/192.0.2.1:7447"]}}')
    assert listens(make_config("peer", file=named)) == ["tcp/192.0.2.1:7447"]
    assert "client" not in json.loads(make_config("client").get_json("listen/endpoints"))


def test_the_zenoh_login_is_one_setting_away(tmp_path, monkeypatch):
    settings = Settings(
        db_url=f"sqlite:///{tmp_path / 'h.db'}", zenoh_user="heatmpc-service", zenoh_password="pw"
    )
    config = zenoh_config(settings)
    assert json.loads(config.get_json("transport/auth/usrpwd/user")) == "heatmpc-service"
    assert json.loads(config.get_json("transport/auth/usrpwd/password")) == "pw"
    monkeypatch.setenv("HEATMPC_ZENOH_USER", "house-demo")  # a gateway's, or a house's
    monkeypatch.setenv("HEATMPC_ZENOH_PASSWORD", "its-own")
    config = make_config("client")
    assert json.loads(config.get_json("transport/auth/usrpwd/user")) == "house-demo"
    assert json.loads(config.get_json("transport/auth/usrpwd/password")) == "its-own"


def test_a_house_of_setpoints_is_sent_the_setpoint_that_draws_the_plans_power(service):
    client, session, app = service
    commands = queue.Queue()
    session.declare_subscriber("heatmpc/h1/command", lambda s: commands.put(s.payload.to_bytes()))
    wait_for_subscribers(app.state.bus.session, "heatmpc/h1/command")
    client.patch("/api/v1/houses/h1", json={"command": "setpoint"}).raise_for_status()
    session.put("heatmpc/h1/measurements", measurement(0))
    command = json.loads(heard(commands))
    verify(command, house_key(SECRET.encode(), "h1"))
    assert command["mode"] == "mpc" and command["q_heat_w"] is None
    plan = client.get("/api/v1/houses/h1/plan").json()
    house = client.get("/api/v1/houses/h1").json()
    # The setpoint whose power on a new device's response (the prior, no integral yet) is
    # the plan's first slot, the device acting on the reading (20.4 °C).
    prior = prior_response(house["q_max_w"])
    expected = prior.setpoint_c(plan["q_heat_w"][0], 20.4, 0.0, 0.25)
    assert command["setpoint_c"] == pytest.approx(expected, abs=1e-3)
    (step,) = client.get("/api/v1/houses/h1/steps").json()
    assert step["command_w"] is None and step["setpoint_c"] == command["setpoint_c"]
