"""``--prices FILE``: ``heatmpc plan`` plans for cost; the demo's prices reach the service."""

import json
import subprocess

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.core.prices import synthetic_day_ahead
from service.demo import put_prices
from service.io.timeseries import format_time, read_series_csv
from service.settings import Settings
from tests.support.cli import heatmpc_executable


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plan-prices")
    subprocess.run(
        [
            heatmpc_executable(),
            "example-data",
            "--days",
            "3",
            "--out",
            str(folder / "recent.csv"),
            "--truth",
            str(folder / "params.json"),
        ],
        check=True,
        capture_output=True,
    )
    at = int(read_series_csv(folder / "recent.csv").time_s[-1])
    # Cheap for the first six hours of the plan, dear after: hourly rows.
    lines = ["time,price_per_kwh"]
    lines += [f"{format_time(at + 3600 * h)},{0.2 if h < 6 else 2.0}" for h in range(24)]
    (folder / "prices.csv").write_text("\n".join(lines) + "\n")
    return folder


def plan(heatmpc, folder, out, *extra):
    done = heatmpc(
        "plan",
        "--params",
        str(folder / "params.json"),
        "--data",
        str(folder / "recent.csv"),
        "--out",
        str(out),
        *extra,
    )
    return done


@pytest.mark.slow
def test_plan_with_prices_moves_heat_to_the_cheap_hours_and_reports_the_cost(
    heatmpc, files, tmp_path
):
    plain = plan(heatmpc, files, tmp_path / "plain.json")
    priced = plan(heatmpc, files, tmp_path / "priced.json", "--prices", str(files / "prices.csv"))
    assert plain.returncode == 0 and priced.returncode == 0, priced.stderr
    assert "costing" in priced.stdout and "costing" not in plain.stdout
    a = json.loads((tmp_path / "plain.json").read_text())
    b = json.loads((tmp_path / "priced.json").read_text())
    assert "cost" not in a and b["cost"] > 0
    assert np.sum(b["q_heat_w"][:24]) > np.sum(a["q_heat_w"][:24])


@pytest.mark.slow
def test_a_bad_price_file_exits_2_naming_the_line_and_writes_nothing(heatmpc, files, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,price_per_kwh\n2025-11-23T00:00:00Z,1.0\n2025-11-23T01:00:00Z,cheap\n")
    out = tmp_path / "plan.json"
    done = plan(heatmpc, files, out, "--prices", str(bad))
    assert done.returncode == 2
    assert "--prices" in done.stderr and "line 3" in done.stderr
    assert not out.exists()


def test_the_demo_puts_its_prices_into_the_service_a_month_a_request(tmp_path):
    settings = Settings(db_url=f"sqlite:///{tmp_path / 'h.db'}", zenoh_enabled=False, clock="sim")
    with TestClient(create_app(settings)) as client:
        client.post("/api/v1/houses", json={"id": "demo"}).raise_for_status()
        prices = synthetic_day_ahead(1763856000, 40, "Europe/Oslo", seed=2)
        put_prices(client, "demo", prices)
        rows = client.get("/api/v1/houses/demo/prices").json()["prices"]
    assert len(rows) == 40 * 96
    assert rows[5]["price_per_kwh"] == pytest.approx(prices.price_per_kwh[1])
    assert rows[-1]["price_per_kwh"] == pytest.approx(prices.price_per_kwh[-1])


@pytest.mark.slow
@pytest.mark.parametrize(
    "command", [("demo", "--days", "1"), ("experiment", "paper", "--days", "2")]
)
def test_demo_and_experiment_refuse_a_bad_price_file_naming_its_line(heatmpc, tmp_path, command):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,price_per_kwh\n2025-11-23T00:00:00Z,NaN\n")
    out = tmp_path / "out"
    folder = ("--workdir", str(out)) if command[0] == "demo" else ("--out", str(out))
    done = heatmpc(*command, *folder, "--prices", str(bad))
    assert done.returncode == 2
    assert "--prices" in done.stderr and "line 2" in done.stderr
    assert not out.exists()
