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
