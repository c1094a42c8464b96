"""``heatmpc mqtt`` on a real Mosquitto, between the service's MQTT bus and the house's devices.

The broker is Debian's mosquitto (:mod:`tests.support.mosquitto`: logins required, a TLS
listener); the service runs in process on it (sim clock, no Zenoh); the bridge runs as a
process on the README's file (the broker's URL and login, the key and a clock topic are the
test's); the test plays the zigbee2mqtt devices and the clock, and anyone else on the broker.
"""

import json
import os
import re
import signal
import subprocess
import tomllib
from contextlib import contextmanager

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.bridge.config import MqttDevice
from service.bridge.devices import Action
from service.bridge.loop import reading
from service.bridge.mqtt import device_topics, value_of
from service.bus.signing import house_key
from service.cli.common import EXIT_BAD_INPUT
from service.schemas.common import from_s
from service.settings import Settings
from tests.docs.test_readme import section
from tests.support.cli import heatmpc_executable
from tests.support.commands import command
from tests.support.mosquitto import Peer, running_broker
from tests.support.services import COMMAND_SECRET

START_S = 1764547200  # 2025-12-01T00:00Z
KEY = house_key(COMMAND_SECRET.encode(), "home")
CLOCK = "heatmpc/home/clock"


def readme_files() -> list[dict]:
    blocks = re.findall(r"```toml\n(.*?)```", section("With MQTT"), re.S)
    first = tomllib.loads(blocks[0])
    return [first] + [{**first, **tomllib.loads(block)} for block in blocks[1:]]


def test_the_readme_templates_speak_each_devices_own_words():
    trv, shelly, tasmota = (MqttDevice(**f["device"]) for f in readme_files())
    topics = device_topics(trv)
    assert topics.command == "zigbee2mqtt/living_room_trv/set"
    assert topics.payload(trv, Action("setpoint", setpoint_c=21.5), {}) == (
        '{"current_heating_setpoint": 21.5}'
    )
    # Restored: the valve's own setpoint as it said it before heatmpc took over.
    assert topics.payload(trv, Action("fail-safe", restore=True), {"value": 19.0}) == (
        '{"current_heating_setpoint": 19.0}'
    )
    relay = device_topics(shelly)
    assert relay.command == "shellies/shelly1-E8DB84AA1B2C/relay/0/command"
    assert relay.payload(shelly, Action("command", on_s=300.0), {}) == "on"
    assert relay.payload(shelly, Action("command", on_s=0.0), {}) == "off"
    plug = device_topics(tasmota)
    assert (plug.command, plug.state) == ("cmnd/radiator_plug/POWER", "stat/radiator_plug/POWER")
    assert plug.payload(tasmota, Action("command", on_s=900.0), {}) == "ON"


def test_sensor_payloads_by_field_plain_or_in_fahrenheit():
    assert value_of(b'{"temperature": 21.3, "humidity": 40}', "temperature") == 21.3
    assert value_of(b"1532.5", None) == 1532.5
    assert value_of(b"not json", "temperature") is None
    assert reading(68.0, "\u00b0F") == pytest.approx(20.0)
    assert reading(1.5, "kW") == 1500.0
    assert reading("unavailable", None) is None
    assert reading(float("nan"), None) is None
    assert reading(True, None) is None


@pytest.fixture
def rig(tmp_path):
    with running_broker(tmp_path / "broker") as broker:
        settings = Settings(
            db_url=f"sqlite:///{tmp_path / 'h.db'}",
            clock="sim",
            zenoh_enabled=False,
            command_secret=COMMAND_SECRET,
            mqtt_url=broker.url,
            mqtt_username=broker.username,
            mqtt_password=broker.password,
        )
        app = create_app(settings)
        with TestClient(app) as client:
            created = {"id": "home", "mode": "mpc", "q_max_w": 3000.0, "command": "setpoint"}
            client.post("/api/v1/houses", json=created).raise_for_status()
            assert app.state.mqtt.connected.wait(20)
            devices = Peer(
                broker,
                [
                    "zigbee2mqtt/+/set",
                    "shellies/+/relay/0/command",
                    "heatmpc/home/bridge",
                    "heatmpc/home/bridge/availability",
                ],
                user="house-h1",
            ).wait_subscribed()
            try:
                yield broker, client, devices, tmp_path
            finally:
                devices.close()


@contextmanager
def bridge(rig, document, *, tls=False, password=None):
    broker, _, devices, tmp_path = rig
    devices.take(lambda topic: topic.endswith("/availability"))  # a bridge before this one's
    key_file = tmp_path / "home.key"
    key_file.write_text(KEY.hex())
    document = {
        **document,
        "broker": {
            **document["broker"],
            "url": broker.tls_url if tls else broker.url,
            "username": broker.username,
            **({"ca_file": str(broker.ca_file)} if tls else {}),
        },
        "service": {**document["service"], "key_file": str(key_file), "wait_s": 10.0},
        "simulation": {"clock_topic": CLOCK},
    }
    path = tmp_path / "bridge.json"
    path.write_text(json.dumps(document, default=str))
    log = open(tmp_path / "bridge.log", "ab")  # noqa: SIM115
    env = {**os.environ, "MQTT_PASSWORD": password or broker.password}
    process = subprocess.Popen(
        [heatmpc_executable(), "mqtt", "--config", str(path)], stdout=log, stderr=log, env=env
    )
    try:
        if password is None:  # on the broker, subscribed: the slots can begin
            payload, _ = devices.next("heatmpc/home/bridge/availability", 30)
            assert payload == b"online"
        yield process
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(30)


def slot(devices, k, t_in=20.0):
    """The devices' readings of slot ``k``, then its time: what the bridge says it served."""
    at = from_s(START_S + 900 * k).isoformat()
    devices.publish("zigbee2mqtt/living_room_sensor", json.dumps({"temperature": t_in}))
    devices.publish("zigbee2mqtt/outdoor_sensor", json.dumps({"temperature": -4.0}))
    devices.publish("shellies/heating-meter/emeter/0/power", "1200")
    devices.publish(CLOCK, at)
    while True:
        payload, _ = devices.next("heatmpc/home/bridge", 60)
        state = json.loads(payload)
        if state["slot"] == at:
            return state


def started(devices):
    """Once the bridge has taken over (the valve's state seen, retained)."""
    devices.client.publish(
        "zigbee2mqtt/living_room_trv", json.dumps({"current_heating_setpoint": 20.0}), 1, True
    ).wait_for_publish(10)


@pytest.mark.slow  # a broker, the service and the bridge as a process
def test_the_readme_bridge_sets_every_slots_setpoint_on_the_valve_and_restores_it(rig):
    _, client, devices, _ = rig
    trv, *_ = readme_files()
    started(devices)
    with bridge(rig, trv) as process:
        states = [slot(devices, k) for k in range(3)]
        assert [s["source"] for s in states] == ["setpoint"] * 3
        sent, _ = devices.next("zigbee2mqtt/living_room_trv/set")
        assert "current_heating_setpoint" in json.loads(sent)
        process.send_signal(signal.SIGTERM)
        assert process.wait(30) == 0
    samples = client.get("/api/v1/houses/home/samples").json()
    assert [s["t_in_c"] for s in samples] == [20.0] * 3
    assert samples[0]["q_heat_w"] == 1200.0  # the meter's, read at the next slot
    # Handed back: the valve's own 20 °C, as it said before heatmpc took over.
    restored = [json.loads(p) for t, p, _ in devices.heard() if t.endswith("trv/set")]
    assert restored[-1] == {"current_heating_setpoint": 20.0}


@pytest.mark.slow
def test_forged_out_of_range_and_stale_commands_on_the_broker_are_refused(rig):
    broker, _, devices, _ = rig
    started(devices)
    attacker = Peer(broker, [], user="house-h1").wait_subscribed()
    trv, *_ = readme_files()
    with bridge(rig, trv):
        slot(devices, 0)
        at = START_S + 900
        # Published before the service's own: another key, a setpoint past 28 °C signed with
        # the right key, and the slot before's (stale).
        attacker.publish(
            "heatmpc/home/command", command(at, None, setpoint_c=24.0, key=b"x" * 32, house="home")
        )
        attacker.publish(
            "heatmpc/home/command", command(at, None, setpoint_c=35.0, key=KEY, house="home")
        )
        attacker.publish(
            "heatmpc/home/command", command(START_S, None, setpoint_c=27.0, key=KEY, house="home")
        )
        state = slot(devices, 1)
    assert state["source"] == "setpoint"  # the service's own command came through
    refused = state["commands_refused"]
    assert refused["wrong signature"] == 1 and refused["setpoint out of range"] == 1
    sent = [json.loads(p) for t, p, _ in devices.heard() if t.endswith("trv/set")]
    assert all(s["current_heating_setpoint"] <= 28.0 for s in sent)
    assert {"current_heating_setpoint": 24.0} not in sent
    attacker.close()


@pytest.mark.slow
def test_over_tls_with_the_brokers_ca_and_a_wrong_password_refused(rig):
    _, _, devices, tmp_path = rig
    started(devices)
    trv, *_ = readme_files()
    with bridge(rig, trv, tls=True):
        assert slot(devices, 0)["source"] == "setpoint"
    with bridge(rig, trv, password="not the password") as process:
        assert process.wait(30) == EXIT_BAD_INPUT  # stopped at once, with the broker's reason
    log = (tmp_path / "bridge.log").read_text()
    assert "the broker refused the bridge: Not authorized: check broker.username" in log
