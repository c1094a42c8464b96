import json

import numpy as np
import pytest

from service.io.timeseries import format_time, read_series_csv


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    import subprocess

    from tests.support.cli import heatmpc_executable

    folder = tmp_path_factory.mktemp("plan")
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
    series = read_series_csv(folder / "recent.csv")
    at = int(series.time_s[-1])
    lines = ["time,t_out_c,ghi_wm2,q_int_w"]
    for j in range(0, 97, 4):  # hourly, from TIME on, resampled by the MPC
        lines.append(f"{format_time(at + 900 * j)},{-8.0 + 0.1 * j},{max(0.0, 50.0 - j)},300")
    (folder / "forecast.csv").write_text("\n".join(lines) + "\n")
    return folder, at


def test_plan_writes_the_plan_of_design_md(heatmpc, files, tmp_path):
    folder, at = files
    out = tmp_path / "plan.json"
    done = heatmpc(
        "plan",
        "--params",
        str(folder / "params.json"),
        "--data",
        str(folder / "recent.csv"),
        "--forecast",
        str(folder / "forecast.csv"),
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("optimal: ")
    plan = json.loads(out.read_text())
    assert plan["start"] == format_time(at)
    assert plan["status"] == "optimal"
    assert plan["fallbacks"] == []
    for key in ("q_heat_w", "t_in_c", "t_low_c", "t_up_c"):
        assert len(plan[key]) == 96
    assert all(0 <= q <= 3220 for q in plan["q_heat_w"])
    assert len(plan["x0"]) == 2
    assert plan["energy_kwh"] == pytest.approx(sum(plan["q_heat_w"]) * 0.25 / 1000, rel=1e-4)
    assert plan["parameter_version"] is None  # a file without a version number
    # The plan keeps the house in the band it reports.
    t_in, low = np.array(plan["t_in_c"]), np.array(plan["t_low_c"])
    assert np.all(t_in >= low - 0.01)


def test_without_forecast_the_plan_says_it_used_persistence(heatmpc_here, files, tmp_path):
    folder, at = files
    out = tmp_path / "plan.json"
    done = heatmpc_here(
        "plan",
        "--params",
        str(folder / "params.json"),
        "--data",
        str(folder / "recent.csv"),
        "--at",
        format_time(at - 86400),
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    plan = json.loads(out.read_text())
    assert plan["fallbacks"] == ["forecast_persistence"]
    assert plan["start"] == format_time(at - 86400)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--at", "2025-11-23T00:07:00Z"], "must be a slot of"),
        (["--at", "2031-01-01T00:00:00Z"], "must be a slot of"),
        (["--at", "tomorrow"], "--at: 'tomorrow' is not an RFC 3339 time"),
        (["--q-max-w", "0"], "--q-max-w: must be positive"),
        (["--time-zone", "Mars/X"], "'Mars/X' is not an IANA time zone"),
    ],
)
def test_bad_plan_options_exit_2(heatmpc_here, files, tmp_path, args, message):
    folder, _ = files
    out = tmp_path / "plan.json"
    done = heatmpc_here(
        "plan",
        "--params",
        str(folder / "params.json"),
        "--data",
        str(folder / "recent.csv"),
        "--out",
        str(out),
        *args,
    )
    assert done.returncode == 2
    assert message in done.stderr
    assert "Traceback" not in done.stderr
    assert not out.exists()


def test_a_bad_forecast_names_line_and_column(heatmpc_here, files, tmp_path):
    folder, at = files
    bad = tmp_path / "forecast.csv"
    bad.write_text(f"time,t_out_c,ghi_wm2\n{format_time(at)},cold,0\n")
    done = heatmpc_here(
        "plan",
        "--params",
        str(folder / "params.json"),
        "--data",
        str(folder / "recent.csv"),
        "--forecast",
        str(bad),
        "--out",
        str(tmp_path / "p.json"),
    )
    assert done.returncode == 2
    assert "line 2, column 't_out_c': 'cold' is not a number" in done.stderr
