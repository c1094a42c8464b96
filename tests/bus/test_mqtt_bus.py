"""The service on a real Mosquitto broker: what it does on Zenoh, over MQTT.

Each test starts Debian's mosquitto with a configuration of its own
(:mod:`tests.support.mosquitto`: logins required, a TLS listener signed by a
CA made for the test), the service in process on it (sim clock, no Zenoh),
and clients of its own on the broker.
"""

import contextlib
import json
import logging

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.bus.mqtt_bus import SENSORS, Topics, make_client
from service.bus.signing import house_key
from service.gateway import check_command
from service.schemas.common import from_s
from service.settings import Settings
from tests.support.mosquitto import Peer, running_broker
from tests.support.rest import create_house
from tests.support.services import COMMAND_SECRET
from tests.support.waiting import wait_for

START = 1763856000
KEY = house_key(COMMAND_SECRET.encode(), "h1")
CONNECT_TIMEOUT_S = 20.0


def measurement(k, house="h1", **changes):
    row = {"time": from_s(START + 900 * k).isoformat(), "t_in_c": 20.4, "t_out_c": 1.0}
    row.update(changes)
    return json.dumps({"schema_version": 1, "house": house, "samples": [row]})


@pytest.fixture
def broker(tmp_path):
    with running_broker(tmp_path / "broker") as broker:
        yield broker


@contextlib.contextmanager
def service_on(broker, tmp_path, *, tls=False, **changes):
    """The service in process on ``broker`` with house h1, once its inputs are subscribed."""
    settings = {
        "db_url": f"sqlite:///{tmp_path / 'h.db'}",
        "clock": "sim",
        "zenoh_enabled": False,
        "command_secret": COMMAND_SECRET,
        "mqtt_url": broker.tls_url if tls else broker.url,
        "mqtt_username": broker.username,
        "mqtt_password": broker.password,
        "mqtt_ca_file": broker.ca_file if tls else None,
        **changes,
    }
    app = create_app(Settings(**settings))
    with TestClient(app) as client:
        create_house(client, "h1")
        yield client, app


def connected(app):
    return app.state.mqtt.connected.wait(CONNECT_TIMEOUT_S)


@pytest.fixture
def service(broker, tmp_path):
    with service_on(broker, tmp_path) as (client, app):
        assert connected(app), app.state.mqtt.refusal
        yield client, app


def house_peer(broker, *topics, tls=False):
    return Peer(broker, list(topics), tls=tls).wait_subscribed()


def test_a_measurement_on_mqtt_is_stored_and_stepped_and_its_command_passes_the_gateway(
    broker, service
):
    client, app = service
    peer = house_peer(broker, "heatmpc/h1/command", "heatmpc/h1/plan", "heatmpc/h1/status")
    try:
        peer.publish("heatmpc/h1/measurements", measurement(0))
        payload, retained = peer.next("heatmpc/h1/command")
        assert not retained  # a retained command would reach a gateway after its slot
        command = check_command(payload, "h1", KEY, 3220.0)  # the gateway's own rules
        assert command.mode == "mpc" and command.status == "optimal"
        assert command.slot == from_s(START) and command.valid_until == from_s(START + 900)
        assert 0 <= command.q_heat_w <= 3220
        plan = json.loads(peer.next("heatmpc/h1/plan")[0])
        assert plan["house"] == "h1" and len(plan["q_heat_w"]) == 96
        status = json.loads(peer.next("heatmpc/h1/status")[0])
        assert status["house"] == "h1" and status["last_status"] == "optimal"
        # Stored and stepped as a sample on Zenoh or REST is, before the command went out.
        (sample,) = client.get("/api/v1/houses/h1/samples").json()
        assert sample["time"].startswith("2025-11-23T00:00:00") and sample["t_in_c"] == 20.4
        (step,) = client.get("/api/v1/houses/h1/steps").json()
        assert step["command_w"] == pytest.approx(command.q_heat_w)
        assert app.state.ingress.received == 1
        health = client.get("/health").json()
        assert health["mqtt"] is True and health["zenoh"] is None
        assert not [a for a in health["alarms"] if "MQTT" in a]
    finally:
        peer.close()
    # Whoever subscribes later gets the retained status and availability, never a command.
    late = house_peer(broker, "heatmpc/h1/#", "heatmpc/service/availability")
    try:
        assert late.next("heatmpc/service/availability") == (b"online", True)
        assert late.next("heatmpc/h1/status")[1] is True
        assert "heatmpc/h1/command" not in [topic for topic, _, _ in late.heard()]
    finally:
        late.close()


def test_bad_payloads_are_counted_and_dropped(broker, service):
    client, app = service
    peer = house_peer(broker)
    try:
        peer.publish("heatmpc/h1/measurements", b"{not json")
        peer.publish("heatmpc/h1/measurements", measurement(0, house="h2"))  # another house's
        peer.publish("heatmpc/h1/measurements", measurement(1, t_in_c=float("nan")))
        peer.publish("heatmpc/ghost/measurements", measurement(0, house="ghost"))
        peer.publish("heatmpc/h1/forecast", json.dumps({"house": "h1", "forecast": "no"}))
        peer.publish("heatmpc/h1/measurements", measurement(2))
        wait_for(lambda: client.get("/api/v1/houses/h1/samples").json(), 10, what="the good one")
        ingress = app.state.ingress
        wait_for(lambda: sum(ingress.dropped.values()) >= 5, 10, what="five payloads dropped")
    finally:
        peer.close()
    stored = client.get("/api/v1/houses/h1/samples").json()
    assert [s["time"][:19] for s in stored] == ["2025-11-23T00:30:00"]
    expected = {
        "malformed measurements": 2,
        "measurements of another house": 1,
        "measurements of an unknown house": 1,
        "malformed forecast": 1,
    }
    assert dict(app.state.ingress.dropped) == expected
    assert client.get("/health").json()["dropped"] == expected
    assert client.get("/api/v1/houses/h1/forecasts").json() == []
    assert client.get("/api/v1/houses/h1/status").json()["dropped"] == {
        k: v for k, v in expected.items() if "unknown" not in k
    }


def _configs(peer, configs, removed):
    """Take the discovery configs heard: a config by sensor key, the keys removed (empty)."""
    for topic, payload, _ in peer.take(lambda topic: topic.endswith("/config")):
        key = topic.split("/")[-2]
        if payload:
            configs[key] = json.loads(payload)
        else:
            removed.append(key)


def test_shadow_plans_without_commanding_and_manual_commands_a_setpoint(broker, service):
    client, _ = service
    peer = house_peer(broker, "heatmpc/h1/command", "heatmpc/h1/plan")
    try:
        client.patch("/api/v1/houses/h1", json={"mode": "shadow"}).raise_for_status()
        peer.publish("heatmpc/h1/measurements", measurement(0))
        assert len(json.loads(peer.next("heatmpc/h1/plan")[0])["q_heat_w"]) == 96
        # A step publishes its command before its plan, in order on the one link: none came.
        assert [t for t, _, _ in peer.heard() if t.endswith("/command")] == []
        client.patch("/api/v1/houses/h1", json={"mode": "manual", "manual_setpoint_c": 19.5})
        peer.publish("heatmpc/h1/measurements", measurement(1))
        command = check_command(peer.next("heatmpc/h1/command")[0], "h1", KEY, 3220.0)
        assert command.mode == "manual" and command.setpoint_c == 19.5 and command.q_heat_w is None
    finally:
        peer.close()
    steps = client.get("/api/v1/houses/h1/steps").json()
    assert [s["mode"] for s in steps] == ["shadow", "manual"]


def test_forecasts_and_prices_on_mqtt_are_stored_as_rest_stores_them(broker, service):
    client, app = service
    peer = house_peer(broker)
    forecast = [{"time": from_s(START + 3600 * h).isoformat(), "t_out_c": -3.0} for h in (0, 24)]
    prices = [
        {"time": from_s(START + 3600 * h).isoformat(), "price_per_kwh": p}
        for h, p in enumerate([1.0, 2.0, 3.0])
    ]
    try:
        peer.publish(
            "heatmpc/h1/forecast",
            json.dumps({"schema_version": 1, "house": "h1", "forecast": forecast}),
        )
        peer.publish(
            "heatmpc/h1/prices", json.dumps({"schema_version": 1, "house": "h1", "prices": prices})
        )
        prices[1]["price_per_kwh"] = 5000.0  # past the limits: dropped whole
        peer.publish(
            "heatmpc/h1/prices", json.dumps({"schema_version": 1, "house": "h1", "prices": prices})
        )
        ingress = app.state.ingress
        wait_for(lambda: ingress.received == 2 and ingress.dropped, 10, what="two in, one out")
    finally:
        peer.close()
    assert len(client.get("/api/v1/houses/h1/forecasts").json()) == 2
    stored = client.get("/api/v1/houses/h1/prices").json()["prices"]
    assert [r["price_per_kwh"] for r in stored] == [1.0] * 4 + [2.0] * 4 + [3.0] * 4
    assert dict(app.state.ingress.dropped) == {"malformed prices": 1}


def test_home_assistant_discovers_each_house_and_its_sensors_follow_the_steps(broker, service):
    client, _ = service
    peer = house_peer(broker, "homeassistant/sensor/heatmpc_h1/+/config", "heatmpc/h1/state")
    try:
        # A house is announced at its first step (and again at every connection).
        peer.publish("heatmpc/h1/measurements", measurement(0, q_heat_w=1000.0))
        state = json.loads(peer.next("heatmpc/h1/state")[0])
        keys = {key for key in SENSORS if key != "setpoint"}  # h1 commands a power
        configs: dict[str, dict] = {}
        removed: list[str] = []

        def announced():
            _configs(peer, configs, removed)
            return set(configs) == keys and removed == ["setpoint"]

        wait_for(announced, 15, what="the discovery configs of h1")
        assert len({c["unique_id"] for c in configs.values()}) == len(keys)
        for key, config in configs.items():
            assert config["state_topic"] == "heatmpc/h1/state"
            assert config["device"]["identifiers"] == ["heatmpc_h1"]
            assert "h1" in config["device"]["name"]
            assert config["availability_topic"] == "heatmpc/service/availability"
            assert config["value_template"] == f"{{{{ value_json.{SENSORS[key].field} }}}}"
        assert configs["power"]["unit_of_measurement"] == "W"
        assert configs["error_s"]["unit_of_measurement"] == "K"
        energy = configs["energy_today"]
        assert energy["unit_of_measurement"] == "kWh" and energy["device_class"] == "energy"
        assert energy["state_class"] in ("total", "total_increasing")

        (step,) = client.get("/api/v1/houses/h1/steps").json()
        assert state["mode"] == "mpc" and state["plan_status"] == step["status"]
        assert state["q_heat_w"] == pytest.approx(step["command_w"])
        assert state["error_s"] == step["error_s"]
        assert state["energy_today_kwh"] == pytest.approx(0.25)  # the sample's 1000 W, 15 min
        assert state["active_version"] == client.get("/api/v1/houses/h1").json()["active_version"]

        # A house switched to setpoints: its power sensor goes, a setpoint sensor comes.
        client.patch("/api/v1/houses/h1", json={"command": "setpoint"}).raise_for_status()
        peer.publish("heatmpc/h1/measurements", measurement(1))
        configs.clear()
        removed.clear()
        keys = {key for key in SENSORS if key != "power"}

        def switched():
            _configs(peer, configs, removed)
            return set(configs) == keys and removed == ["power"]

        wait_for(switched, 15, what="the setpoint sensor instead of the power")
        assert configs["setpoint"]["unit_of_measurement"] == "°C"
        state = json.loads(peer.next("heatmpc/h1/state")[0])
        assert state["q_heat_w"] is None and 5 <= state["setpoint_c"] <= 28
    finally:
        peer.close()
    # Retained: Home Assistant, started later, finds them.
    late = house_peer(broker, "homeassistant/sensor/heatmpc_h1/+/config")
    try:
        payload, retained = late.next("homeassistant/sensor/heatmpc_h1/setpoint/config")
        assert retained and json.loads(payload)["unique_id"] == "heatmpc_h1_setpoint"
    finally:
        late.close()


def test_a_wrong_password_is_refused_with_a_clear_error(broker, tmp_path, caplog):
    caplog.set_level(logging.ERROR, logger="service.bus.mqtt_bus")
    with service_on(broker, tmp_path, mqtt_password="not-the-password") as (client, app):
        mqtt = app.state.mqtt
        refusal = wait_for(lambda: mqtt.refusal, 10, what="the broker's refusal")
        # Mosquitto 2.0 answers "Not authorized", later versions "Bad user name or password".
        assert "Not authorized" in refusal or "Bad user name or password" in refusal
        assert "mqtt_password" in refusal
        assert not mqtt.is_open
        health = client.get("/health").json()
        assert health["mqtt"] is False and health["status"] == "degraded"
        assert any("MQTT" in a and "mqtt_password" in a for a in health["alarms"])
        # REST goes on meanwhile.
        assert client.get("/api/v1/houses/h1").status_code == 200
    refused = [r for r in caplog.records if "refused the connection" in r.getMessage()]
    assert len(refused) == 1  # logged once, however often the client tries again
    assert "heatmpc-service" in broker.log() or "not authorised" in broker.log().lower()


def test_the_broker_takes_no_anonymous_client(broker):
    heard = []
    client = make_client(broker.url, client_id="anonymous")
    client.on_connect = lambda _c, _u, _f, reason, _p: heard.append(reason)
    client.connect(broker.host, broker.port)
    client.loop_start()
    try:
        reason = wait_for(lambda: heard and heard[0], 10, what="the broker's answer")
        assert reason.is_failure and "authori" in str(reason).lower()
    finally:
        client.loop_stop()
        client.disconnect()


def test_tls_with_the_generated_ca(broker, tmp_path):
    with service_on(broker, tmp_path, tls=True) as (_, app):
        assert connected(app), app.state.mqtt.refusal
        assert app.state.mqtt.where == broker.tls_url
        peer = house_peer(broker, "heatmpc/h1/command", tls=True)
        try:
            peer.publish("heatmpc/h1/measurements", measurement(0))
            check_command(peer.next("heatmpc/h1/command")[0], "h1", KEY, 3220.0)
        finally:
            peer.close()


def test_a_broker_that_does_not_know_the_ca_is_refused(broker, tmp_path):
    other = tmp_path / "other-ca"
    other.mkdir()
    from tests.support.mosquitto import write_certificates

    write_certificates(other, broker.host)  # a CA of someone else's
    with service_on(broker, tmp_path, tls=True, mqtt_ca_file=other / "ca.pem") as (_, app):
        refusal = wait_for(lambda: app.state.mqtt.refusal, 15, what="the failed TLS handshake")
        assert "certificate" in refusal and "mqtt_ca_file" in refusal
        assert not app.state.mqtt.is_open


def test_the_bus_reconnects_after_a_broker_restart_and_sends_no_missed_command(broker, service):
    client, app = service
    mqtt = app.state.mqtt
    peer = house_peer(broker, "heatmpc/h1/command")
    try:
        peer.publish("heatmpc/h1/measurements", measurement(0))
        check_command(peer.next("heatmpc/h1/command")[0], "h1", KEY, 3220.0)
        broker.stop()
        wait_for(lambda: not mqtt.is_open, 10, what="the bus to see the broker gone")
        # A slot stepped while the broker is away (its sample over REST): stored, unpublished.
        body = json.loads(measurement(1))
        client.post("/api/v1/houses/h1/samples", json={"samples": body["samples"]})
        wait_for(lambda: len(client.get("/api/v1/houses/h1/steps").json()) == 2, 10, what="step")
        assert mqtt.unpublished == 1
        # A publish that lost the race with the link going down is not sent later either.
        with pytest.raises(ConnectionError):
            mqtt._publish("heatmpc/h1/command", "published as the broker went away")
        assert client.get("/health").json()["mqtt"] is False
        broker.start()
        wait_for(lambda: mqtt.is_open and mqtt.connections == 2, 30, what="the bus reconnected")
        peer.wait_subscribed(30)
        peer.publish("heatmpc/h1/measurements", measurement(2))
        command = check_command(peer.next("heatmpc/h1/command")[0], "h1", KEY, 3220.0)
        assert command.slot == from_s(START + 2 * 900)  # the next step's; slot 1's never came
        assert [t for t, _, _ in peer.heard() if t.endswith("/command")] == []
        assert client.get("/health").json()["mqtt"] is True
    finally:
        peer.close()


def test_the_topics_of_a_house_and_what_the_service_takes():
    topics = Topics("heatmpc")
    assert topics.inputs() == ["heatmpc/+/measurements", "heatmpc/+/forecast", "heatmpc/+/prices"]
    assert topics.of("h1", "command") == "heatmpc/h1/command"
    assert topics.availability == "heatmpc/service/availability"
    assert topics.kind_of("heatmpc/h1/measurements") == "measurements"
    assert topics.kind_of("heatmpc/h1/prices") == "prices"
    assert topics.kind_of("heatmpc/h1/command") is None
    assert topics.kind_of("heatmpc/a/b/measurements") is None
    assert topics.kind_of("other/h1/measurements") is None
