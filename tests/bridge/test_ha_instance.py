"""The Home Assistant installer's and configuration's pure parts (no Home Assistant runs)."""

import os
import stat
from datetime import UTC, datetime

import pytest
import yaml

from service.bridge.ha_client import EntityState, apply_compressed_diff, state_from_compressed
from service.bridge.ha_instance import HouseEntities, config_yaml, constraint_pins, newest_python


def test_the_configuration_names_each_house_s_entities():
    houses = [HouseEntities("h1", q_max_w=2500.0), HouseEntities("h2", cold_tolerance_c=0.5)]
    config = yaml.safe_load(config_yaml(houses, 18123))
    assert config["http"] == {"server_host": "127.0.0.1", "server_port": 18123}
    assert config["homeassistant"]["time_zone"] == "Europe/Oslo"
    assert config["homeassistant"]["unit_system"] == "metric"
    assert config["input_number"]["h1_heater_power"]["max"] == 2500.0
    assert config["input_number"]["h1_heater_power"]["unit_of_measurement"] == "W"
    assert set(config["input_boolean"]) == {"h1_heater", "h1_relay", "h2_heater", "h2_relay"}
    thermostats = {c["name"]: c for c in config["climate"]}
    assert thermostats["h1"]["heater"] == "input_boolean.h1_heater"
    assert thermostats["h1"]["target_sensor"] == "sensor.h1_indoor_temperature"
    assert thermostats["h2"]["cold_tolerance"] == 0.5
    switches = [s["switches"] for s in config["switch"]]
    assert [list(s) for s in switches] == [["h1_relay"], ["h2_relay"]]
    assert switches[0]["h1_relay"]["turn_on"]["target"] == {"entity_id": "input_boolean.h1_relay"}
    weather = config["weather"][0]
    assert "sensor.h1_outdoor_temperature" in weather["forecast_hourly_template"]


@pytest.mark.parametrize(
    ("house_id", "q_max_w", "message"),
    [("H 1", 1000.0, "house_id"), ("h1", 0.0, "q_max_w")],
)
def test_a_house_refuses_what_is_no_entity_id_or_no_power(house_id, q_max_w, message):
    with pytest.raises(ValueError, match=message):
        HouseEntities(house_id, q_max_w=q_max_w)


def test_the_constraints_pins_are_read_by_name():
    text = "# a comment\nhome-assistant-frontend==20250411.0\nPyYAML==6.0.2\npandas~=2.2.3\n"
    assert constraint_pins(text) == {"home-assistant-frontend": "20250411.0", "pyyaml": "6.0.2"}


def test_the_newest_python_at_or_above_the_minimum_is_found(tmp_path, monkeypatch):
    for minor in (12, 13, 14):
        script = tmp_path / f"python3.{minor}"
        script.write_text(f"#!/bin/sh\necho 3 {minor}\n")
        script.chmod(script.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", str(tmp_path) + os.pathsep + "/usr/bin")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert newest_python((3, 13)) == tmp_path / "python3.14"
    assert newest_python((3, 15)) is None


def test_compressed_states_and_their_diffs_merge_into_whole_states():
    at = datetime(2026, 1, 10, 12, tzinfo=UTC).timestamp()
    first = state_from_compressed("sensor.t", {"s": "20.5", "a": {"unit": "°C", "x": 1}, "lc": at})
    assert first == EntityState(
        "sensor.t", "20.5", {"unit": "°C", "x": 1}, datetime.fromtimestamp(at, UTC)
    )
    changed = apply_compressed_diff(first, {"+": {"s": "21.0", "lc": at + 60}, "-": {"a": ["x"]}})
    assert (changed.state, changed.attributes) == ("21.0", {"unit": "°C"})
    assert changed.last_updated == datetime.fromtimestamp(at + 60, UTC)
    attribute_only = apply_compressed_diff(changed, {"+": {"a": {"y": 2}, "lu": at + 90}})
    assert attribute_only.state == "21.0"
    assert attribute_only.attributes == {"unit": "°C", "y": 2}
    assert attribute_only.last_updated == datetime.fromtimestamp(at + 90, UTC)
    context_only = apply_compressed_diff(attribute_only, {"+": {"c": "01J..."}})
    assert context_only == attribute_only
