"""The Home Assistant add-on (docker/homeassistant): its manifest, options and image."""

import json
import re
from importlib.metadata import version
from pathlib import Path

import pytest
import yaml

from service.bridge.config import DEVICE_KINDS, HaBridgeConfig, load_config

ADDON = Path(__file__).resolve().parents[2] / "docker" / "homeassistant"
MANIFEST = yaml.safe_load((ADDON / "config.yaml").read_text())


def test_the_manifest_has_what_the_supervisor_requires_at_this_release():
    for key in ("name", "version", "slug", "description", "arch", "startup", "boot"):
        assert MANIFEST.get(key), key
    assert MANIFEST["version"] == version("heatmpc")
    assert re.fullmatch(r"[a-z0-9_]+", MANIFEST["slug"])
    assert set(MANIFEST["arch"]) <= {"amd64", "aarch64", "armv7", "armhf", "i386"}
    assert MANIFEST["startup"] in ("initialize", "system", "services", "application", "once")
    assert MANIFEST["homeassistant_api"] is True  # the bridge talks to Home Assistant's API
    assert "ports" not in MANIFEST  # it listens on nothing


def _keys(tree, prefix=""):
    keys = set()
    for key, value in tree.items():
        path = f"{prefix}{key}"
        keys.add(path)
        if isinstance(value, dict):
            keys |= _keys(value, f"{path}.")
    return keys


def test_every_option_has_its_schema_and_every_schema_key_is_a_setting_of_the_bridge():
    options, schema = MANIFEST["options"], MANIFEST["schema"]
    assert _keys(options) <= _keys(schema)
    fields = {
        "service": HaBridgeConfig.model_fields["service"].annotation.model_fields,
        "home_assistant": HaBridgeConfig.model_fields["home_assistant"].annotation.model_fields,
        "sensors": HaBridgeConfig.model_fields["sensors"].annotation.model_fields,
        "device": HaBridgeConfig.model_fields["device"].annotation.model_fields,
    }
    for key in _keys(schema):
        section, _, name = key.partition(".")
        assert section in HaBridgeConfig.model_fields, key
        if name:
            assert name in fields[section], key
    kinds = re.fullmatch(r"list\((.*)\)", schema["device"]["kind"]).group(1).split("|")
    assert tuple(kinds) == DEVICE_KINDS


def test_the_default_options_are_a_bridge_configuration(tmp_path, monkeypatch):
    path = tmp_path / "options.json"
    path.write_text(json.dumps(MANIFEST["options"]))
    config = load_config(path)
    assert config.home_assistant.url == "http://supervisor/core"
    monkeypatch.setenv("SUPERVISOR_TOKEN", "the supervisor's token")
    assert config.ha_token().get_secret_value() == "the supervisor's token"
    assert config.service_token() is None  # empty: a service without a write token


def test_the_image_is_the_services_started_as_the_bridge_on_its_options():
    text = (ADDON / "Dockerfile").read_text()
    assert re.search(r"^ARG BUILD_FROM=heatmpc:latest$", text, re.M)
    assert re.search(r"^FROM \$\{BUILD_FROM\}$", text, re.M)
    assert 'CMD ["ha", "--config", "/data/options.json"]' in text
    assert f'io.hass.version="{version("heatmpc")}"' in text


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"device": {"kind": "climate", "entity": "switch.plug"}}, "entity of climate"),
        ({"sensors": {"indoor": []}}, "at least 1 item"),
        ({"service": {"house": "a house"}}, "service"),
    ],
)
def test_options_that_cannot_work_are_refused_naming_the_field(tmp_path, change, message):
    options = {**MANIFEST["options"], **change}
    if "service" in change:
        options["service"] = {**MANIFEST["options"]["service"], **change["service"]}
    path = tmp_path / "options.json"
    path.write_text(json.dumps(options))
    with pytest.raises(ValueError, match=message):
        load_config(path)
