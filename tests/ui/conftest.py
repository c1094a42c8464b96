"""A real ``heatmpc serve`` with a house that has stepped, re-identified and planned."""

import pytest

from service.demo import sample_rows
from service.schemas.common import from_s
from service.sim.rc_plant import example_series
from tests.support.dashboard import HOUSE, READ_TOKEN, STEPPED
from tests.support.rest import create_house, wait_job
from tests.support.services import Service


def forecast_from(start_s, hours=30):
    return [
        {"time": from_s(start_s + 900 * k).isoformat(), "t_out_c": -3.0, "ghi_wm2": 0.0}
        for k in range(hours * 4)
    ]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """The service, its client (write token) and the samples it holds, once per module."""
    folder = tmp_path_factory.mktemp("served")
    service = Service(folder, f"sqlite:///{folder / 'heatmpc.db'}")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("HEATMPC_READ_TOKEN", READ_TOKEN)
        client = service.start()
    try:
        series = example_series(days=8)
        rows = sample_rows(series)
        create_house(client, HOUSE)
        batch = {"samples": rows[:-STEPPED]}
        assert client.post(f"/api/v1/houses/{HOUSE}/samples", json=batch).status_code == 200
        forecast = {"forecast": forecast_from(int(series.time_s[-STEPPED]))}
        assert client.post(f"/api/v1/houses/{HOUSE}/forecasts", json=forecast).status_code == 200
        for row in rows[-STEPPED:]:
            r = client.post(f"/api/v1/houses/{HOUSE}/samples", json={"samples": [row]})
            assert r.status_code == 200
        job = client.post(f"/api/v1/houses/{HOUSE}/jobs", json={"strategy": "partial"}).json()
        wait_job(client, job["id"])
        yield service, client, rows
    finally:
        client.close()
        service.stop()
