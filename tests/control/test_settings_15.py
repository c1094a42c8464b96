"""The back-off, peak and command settings: a round trip over REST, and the migration that
adds them (with prices and back-offs) on SQLite and PostgreSQL."""

import pytest
from alembic import command
from fastapi.testclient import TestClient
from sqlalchemy import inspect, text

from service.api.app import create_app
from service.control.data import house_config
from service.core.readings import SensorRules
from service.settings import Settings
from service.store.db import alembic_config, make_engine, make_sessions, upgrade
from service.store.models import House

TOKEN = "settings-token"


@pytest.fixture
def client(db_url):
    settings = Settings(db_url=db_url, zenoh_enabled=False, clock="sim", api_token=TOKEN)
    with TestClient(create_app(settings)) as test_client:
        test_client.headers["Authorization"] = f"Bearer {TOKEN}"
        test_client.db_url = db_url
        yield test_client


def test_the_settings_round_trip_and_null_switches_them_off(client):
    new = {"id": "s1", "peak_weight_per_kw": 0.5, "command": "setpoint"}
    created = client.post("/api/v1/houses", json=new).json()
    assert created["backoff_quantile"] == 0.95  # the default: the back-off on
    assert created["peak_weight_per_kw"] == 0.5 and created["command"] == "setpoint"
    assert client.get("/api/v1/houses/s1").json() == created
    patched = client.patch("/api/v1/houses/s1", json={"backoff_quantile": 0.9}).json()
    assert patched["backoff_quantile"] == 0.9 and patched["peak_weight_per_kw"] == 0.5
    # null means off for the back-off and the peak; for other settings, unchanged
    off = client.patch(
        "/api/v1/houses/s1",
        json={"backoff_quantile": None, "peak_weight_per_kw": None, "mode": None, "command": None},
    ).json()
    assert off["backoff_quantile"] is None and off["peak_weight_per_kw"] is None
    assert off["command"] == "setpoint" and off["mode"] == created["mode"]
    back = client.patch("/api/v1/houses/s1", json={"command": "power"}).json()
    assert back["command"] == "power"
    assert client.get("/api/v1/houses/s1").json() == back
    default = client.post("/api/v1/houses", json={"id": "s2"}).json()
    assert default["peak_weight_per_kw"] is None and default["command"] == "power"


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("backoff_quantile", 1.0),
        ("backoff_quantile", 0.2),
        ("backoff_quantile", "0.9"),
        ("peak_weight_per_kw", -1.0),
        ("peak_weight_per_kw", 1e9),
        ("command", "heat"),
    ],
)
def test_bad_settings_are_refused_naming_the_field(client, field, value):
    refused = client.post("/api/v1/houses", json={"id": "bad", field: value})
    assert refused.status_code == 422
    assert refused.json()["detail"][0]["loc"] == ["body", field]
    assert client.get("/api/v1/houses/bad").status_code == 404
    client.post("/api/v1/houses", json={"id": "ok"}).raise_for_status()
    before = client.get("/api/v1/houses/ok").json()
    refused = client.patch("/api/v1/houses/ok", json={field: value})
    assert refused.status_code == 422 and refused.json()["detail"][0]["loc"] == ["body", field]
    assert client.get("/api/v1/houses/ok").json() == before


def test_the_step_rules_carry_the_command_setting(client):
    client.post("/api/v1/houses", json={"id": "c1", "command": "setpoint"}).raise_for_status()
    sessions = make_sessions(make_engine(client.db_url))
    with sessions() as db:
        house = db.get(House, "c1")
        assert house_config(house, SensorRules()).rules.command == "setpoint"


def test_the_migration_adds_the_settings_with_defaults_and_the_tables(db_url):
    config = alembic_config(db_url)
    command.upgrade(config, "0005")
    engine = make_engine(db_url)
    with engine.begin() as connection:
        connection.execute(
            text(
                "insert into houses (id, time_zone, latitude_deg, longitude_deg, floor_area_m2, "
                "q_max_w, mode, manual_setpoint_c, strategy, error_mode, error_window, "
                "error_threshold_k, comfort, active_version, window_start_s, created_s) values "
                "('old', 'Europe/Oslo', 59.9, 10.7, 160, 3220, 'mpc', 21, 'lti', 'open_loop', "
                "12, 5, '{}', null, 0, 0)"
            )
        )
    upgrade(db_url)
    with engine.connect() as connection:
        row = connection.execute(
            text("select backoff_quantile, peak_weight_per_kw, command, backoff_upper from houses")
        ).one()
        version = connection.execute(text("select version_num from alembic_version")).scalar()
    # A house stored before: the new defaults (0007), and no upper margin (0008).
    assert tuple(row) == (0.95, None, "power", False)
    assert version == "0010"
    tables = set(inspect(engine).get_table_names())
    assert {"prices", "backoffs"} <= tables
    command.downgrade(config, "0005")
    tables = set(inspect(engine).get_table_names())
    assert not {"prices", "backoffs"} & tables
    columns = {c["name"] for c in inspect(engine).get_columns("houses")}
    assert not {"backoff_quantile", "peak_weight_per_kw", "command"} & columns
    engine.dispose()
