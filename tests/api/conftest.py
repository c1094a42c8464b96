import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.settings import Settings

TOKEN = "s3cret-token"


@pytest.fixture
def client(db_url):
    """The service (no bus, sim clock) on each engine: SQLite, then PostgreSQL."""
    settings = Settings(
        db_url=db_url,
        zenoh_enabled=False,
        clock="sim",
        api_token=TOKEN,
    )
    with TestClient(create_app(settings)) as test_client:
        test_client.headers["Authorization"] = f"Bearer {TOKEN}"
        yield test_client


@pytest.fixture
def house(client):
    assert client.post("/api/v1/houses", json={"id": "h1", "mode": "mpc"}).status_code == 201
    return "h1"


def sample_rows(series, *, with_gains=True):
    """A series as the REST body's sample rows (without the gains column if asked)."""
    from service.schemas import sample_rows as rows_of

    rows = rows_of(series)
    if not with_gains:
        for row in rows:
            del row["q_int_w"]
    return rows
