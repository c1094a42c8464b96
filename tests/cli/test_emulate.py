import fcntl
import json
import os
import pty
import struct
import subprocess
import termios

import numpy as np
import pytest

from service.emulator.epw import read_epw
from service.io.timeseries import read_series_csv
from tests.support.cli import heatmpc_executable
from tests.support.paths import OSLO_EPW


def test_emulate_writes_training_data_in_the_csv_of_design_md(heatmpc, tmp_path):
    out = tmp_path / "prbs.csv"
    done = heatmpc(
        "emulate",
        "--mode",
        "prbs",
        "--start",
        "2025-11-23",
        "--end",
        "2025-11-24",
        "--epw",
        str(OSLO_EPW),
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    assert "slot/s" not in done.stderr  # no progress bar where stderr is not a terminal
    series = read_series_csv(out)
    assert len(series) == 192
    assert set(np.unique(series.q_heat_w)) <= {0.0, 1600.0}


def on_a_terminal(*args):
    """``heatmpc ARGS`` with stderr on a pseudo-terminal, as a person runs it; what it showed."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # 24 x 100
    process = subprocess.Popen(
        [heatmpc_executable(), *args], stdout=subprocess.DEVNULL, stderr=slave
    )
    os.close(slave)
    shown = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the terminal's other end closed: the process is done
            break
        if not chunk:
            break
        shown += chunk
    os.close(master)
    assert process.wait(120) == 0, shown.decode(errors="replace")
    return shown.decode(errors="replace")


def test_emulate_shows_its_progress_on_a_terminal_unless_quiet(tmp_path):
    args = ("emulate", "--mode", "prbs", "--start", "2025-11-23", "--end", "2025-11-23")
    args += ("--epw", str(OSLO_EPW), "--out", str(tmp_path / "prbs.csv"))
    shown = on_a_terminal(*args)
    assert "emulated slots" in shown and "/96 [" in shown
    assert "emulated slots" not in on_a_terminal(*args, "--quiet")


def _emulate_thermostat_day(heatmpc, out, *weather):
    done = heatmpc(
        "emulate",
        "--mode",
        "thermostat",
        "--start",
        "2025-12-01",
        "--end",
        "2025-12-01",
        *weather,
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    series = read_series_csv(out)
    assert len(series) == 96 and series.t_in_c.min() > 15.0
    return series


def test_without_a_weather_file_the_bundled_oslo_year_is_used(heatmpc, tmp_path):
    series = _emulate_thermostat_day(heatmpc, tmp_path / "thermostat.csv")
    assert [p.name for p in tmp_path.iterdir()] == ["thermostat.csv"]
    # The engine's outdoor temperature is the file's at the first zone step of each slot.
    t_out_c, _ = read_epw(OSLO_EPW).at(series.time_s + 300)
    assert np.mean(np.abs(series.t_out_c - t_out_c)) < 0.1


@pytest.mark.slow  # a second EnergyPlus day; the fast tier runs the bundled year's
def test_epw_generated_runs_on_the_synthetic_oslo_year(heatmpc, tmp_path):
    series = _emulate_thermostat_day(heatmpc, tmp_path / "thermostat.csv", "--epw", "generated")
    generated = tmp_path / "generated_oslo.epw"
    t_out_c, _ = read_epw(generated).at(series.time_s + 300)
    assert np.mean(np.abs(series.t_out_c - t_out_c)) < 0.1


def test_bad_emulate_options_exit_2(heatmpc_here, tmp_path):
    done = heatmpc_here(
        "emulate",
        "--mode",
        "prbs",
        "--start",
        "2025-11-23",
        "--end",
        "2025-11-20",
        "--out",
        str(tmp_path / "x.csv"),
    )
    assert done.returncode == 2 and "--end" in done.stderr
    bad = tmp_path / "bad.epw"
    bad.write_text("nonsense\n")
    done = heatmpc_here(
        "emulate",
        "--mode",
        "prbs",
        "--start",
        "2025-11-23",
        "--end",
        "2025-11-23",
        "--epw",
        str(bad),
        "--out",
        str(tmp_path / "x.csv"),
    )
    assert done.returncode == 2 and "--epw" in done.stderr


@pytest.mark.slow
def test_the_paper_experiment_runs_end_to_end(heatmpc, tmp_path):
    out = tmp_path / "paper"
    done = heatmpc("experiment", "paper", "--days", "2", "--out", str(out), timeout=600)
    assert done.returncode == 0, done.stderr
    results = json.loads((out / "results.json").read_text())
    assert set(results["controllers"]) == {
        "FullWinter",
        "PRBSNOV",
        "PartiallyAdaptive",
        "FullyAdaptive",
        "Thermostat",
    }
    for kpis in results["controllers"].values():
        assert kpis["energy_kwh"] >= 0 and kpis["discomfort_kh"] >= 0
    assert set(results["error_modes"]) == {"one_step", "open_loop"}
    report = (out / "report.md").read_text()
    assert "| FullWinter |" in report and "803.73" in report
    for figure in ("fig4_indoor_temperature.png", "fig5_closeup.png", "fig6_ai_and_errors.png"):
        assert (out / figure).stat().st_size > 10_000
    assert (out / "models" / "FullWinter.json").exists()
