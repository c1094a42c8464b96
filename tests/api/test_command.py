"""GET /houses/{id}/command: the last step's command, signed as the bus carries it."""

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.bus.commands import RefusedCommandError, check_command
from service.bus.signing import house_key
from service.settings import Settings
from tests.support.auth import TOKEN

SECRET = "a command secret of this test, long enough"


def service(tmp_path, **settings):
    settings = Settings(
        db_url=f"sqlite:///{tmp_path / 'h.db'}",
        zenoh_enabled=False,
        clock="wall",
        api_token=TOKEN,
        **settings,
    )
    client = TestClient(create_app(settings))
    client.headers["Authorization"] = f"Bearer {TOKEN}"
    return client


def test_the_last_command_is_signed_with_the_house_key_and_passes_a_gateway(tmp_path):
    with service(tmp_path, command_secret=SECRET) as client:
        client.post("/api/v1/houses", json={"id": "h1", "mode": "mpc"}).raise_for_status()
        assert client.get("/api/v1/houses/h1/command").status_code == 404  # not stepped yet
        client.post("/api/v1/houses/h1/plan").raise_for_status()
        answer = client.get("/api/v1/houses/h1/command")
        assert answer.status_code == 200, answer.text
        key = house_key(SECRET.encode(), "h1")
        command = check_command(answer.content, "h1", key, 3220.0)
        steps = client.get("/api/v1/houses/h1/steps").json()
        assert command.slot.isoformat().replace("+00:00", "Z") == steps[-1]["slot"].replace(
            "+00:00", "Z"
        )
        assert command.q_heat_w == steps[-1]["command_w"]
        assert command.mode == "mpc" and command.parameter_version == steps[-1]["version"]
        with pytest.raises(RefusedCommandError, match="wrong signature"):
            check_command(answer.content, "h1", house_key(SECRET.encode(), "h2"), 3220.0)


def test_without_a_command_secret_there_is_no_command_to_sign(tmp_path):
    with service(tmp_path) as client:
        client.post("/api/v1/houses", json={"id": "h1", "mode": "mpc"}).raise_for_status()
        refused = client.get("/api/v1/houses/h1/command")
        assert refused.status_code == 409 and "command_secret" in refused.text
        assert client.get("/api/v1/houses/nobody/command").status_code == 404
