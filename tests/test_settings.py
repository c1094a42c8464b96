import json

import pytest
from pydantic import ValidationError

from service.settings import Settings, load_settings


def test_the_command_line_beats_the_environment_which_beats_the_file(tmp_path, monkeypatch):
    config = tmp_path / "heatmpc.json"
    config.write_text(json.dumps({"port": 9001, "clock": "sim", "zenoh_prefix": "home"}))
    monkeypatch.setenv("HEATMPC_PORT", "9002")
    settings = load_settings(config, host="0.0.0.0")
    assert (settings.port, settings.clock, settings.zenoh_prefix, settings.host) == (
        9002,
        "sim",
        "home",
        "0.0.0.0",
    )
    assert load_settings(config, port=9003).port == 9003


@pytest.mark.parametrize(
    ("values", "field"),
    [
        ({"clock": "lunar"}, "clock"),
        ({"zenoh_prefix": "a/*"}, "zenoh_prefix"),
        ({"port": -1}, "port"),
        ({"db_url": "heatmpc.db"}, "db_url"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_bad_settings_are_refused_at_start_up_by_name(tmp_path, values, field):
    config = tmp_path / "bad.json"
    config.write_text(json.dumps(values))
    with pytest.raises(ValidationError) as caught:
        load_settings(config)
    assert caught.value.errors()[0]["loc"][0] == field


def test_a_read_token_without_a_write_token_is_refused():
    with pytest.raises(ValidationError, match="read_token needs an api_token"):
        Settings(read_token="r3ad")


@pytest.mark.parametrize(
    ("values", "field"),
    [
        ({"mqtt_url": "tcp://127.0.0.1:1883"}, "mqtt_url"),
        ({"mqtt_url": "mqtt://"}, "mqtt_url"),
        ({"mqtt_url": "mqtt://127.0.0.1:70000"}, "mqtt_url"),
        ({"mqtt_url": "mqtt://user:pw@127.0.0.1:1883"}, "mqtt_url"),
        ({"mqtt_url": "mqtt://127.0.0.1:1883/heatmpc"}, "mqtt_url"),
        ({"mqtt_prefix": "heatmpc/+"}, "mqtt_prefix"),
        ({"mqtt_prefix": "/heatmpc"}, "mqtt_prefix"),
        ({"mqtt_discovery_prefix": "ha/#"}, "mqtt_discovery_prefix"),
    ],
)
def test_bad_mqtt_settings_are_refused_at_start_up_by_name(tmp_path, values, field):
    config = tmp_path / "bad.json"
    config.write_text(json.dumps(values))
    with pytest.raises(ValidationError) as caught:
        load_settings(config)
    assert caught.value.errors()[0]["loc"][0] == field


def test_mqtt_is_off_by_default_and_takes_zenohs_prefix(tmp_path, monkeypatch):
    assert Settings().mqtt_url is None
    assert Settings(mqtt_url="mqtt://127.0.0.1").mqtt_discovery_prefix == "homeassistant"
    monkeypatch.setenv("HEATMPC_MQTT_URL", "mqtts://broker.local")
    monkeypatch.setenv("HEATMPC_MQTT_DISCOVERY_PREFIX", "")
    settings = load_settings(zenoh_prefix="home")
    assert settings.mqtt_topic_prefix == "home" and settings.mqtt_discovery_prefix is None
    assert load_settings(zenoh_prefix="home", mqtt_prefix="mqtt-home").mqtt_topic_prefix == (
        "mqtt-home"
    )
    from service.settings import mqtt_endpoint

    assert mqtt_endpoint("mqtts://broker.local") == ("broker.local", 8883, True)
    assert mqtt_endpoint("mqtt://127.0.0.1") == ("127.0.0.1", 1883, False)


def test_an_mqtt_login_and_ca_are_checked_together(tmp_path):
    with pytest.raises(ValidationError, match="needs an mqtt_username"):
        Settings(mqtt_url="mqtt://127.0.0.1:1883", mqtt_password="pw")
    ca = tmp_path / "ca.pem"
    ca.write_text("-----BEGIN CERTIFICATE-----\n")
    with pytest.raises(ValidationError, match="mqtts://"):
        Settings(mqtt_url="mqtt://127.0.0.1:1883", mqtt_ca_file=ca)
    with pytest.raises(ValidationError, match="no such file"):
        Settings(mqtt_url="mqtts://127.0.0.1:8883", mqtt_ca_file=tmp_path / "none.pem")
    assert Settings(mqtt_url="mqtts://127.0.0.1:8883", mqtt_ca_file=ca).mqtt_ca_file == ca
