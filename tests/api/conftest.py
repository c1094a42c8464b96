import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.settings import Settings

TOKEN = "s3cret-token"


@pytest.fixture
def client(tmp_path):
    settings = Settings(
        db_url=f"sqlite:///{tmp_path / 'heatmpc.db'}",
        zenoh_enabled=False,
        clock="sim",
        api_token=TOKEN,
    )
    with TestClient(create_app(settings)) as test_client:
        test_client.headers["Authorization"] = f"Bearer {TOKEN}"
        yield test_client


@pytest.fixture
def house(client):
    assert client.post("/api/v1/houses", json={"id": "h1"}).status_code == 201
    return "h1"
