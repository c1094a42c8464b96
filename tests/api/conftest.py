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


def sample_rows(series, *, with_gains=True):
    """A series as the REST body's sample rows."""
    from service.schemas import from_s

    rows = []
    for k in range(len(series)):
        row = {
            "time": from_s(int(series.time_s[k])).isoformat(),
            "t_in_c": float(series.t_in_c[k]),
            "t_out_c": float(series.t_out_c[k]),
            "ghi_wm2": float(series.ghi_wm2[k]),
            "q_heat_w": float(series.q_heat_w[k]),
        }
        if with_gains:
            row["q_int_w"] = float(series.q_int_w[k])
        rows.append(row)
    return rows
