"""The experiment's figures: local time on a labelled axis, the thermostat and the weather in
Fig. 4, ErrorS legible, SVG beside PNG."""

import re

import numpy as np

from service.experiment.report import ORDER, write_figures

START = 1761951600  # 2025-10-31T23:00Z: 1 November, 00:00 in Oslo
DAYS = 6
MODES = ("one_step", "open_loop")


def run(name, rng):
    n = DAYS * 96
    time_s = START + 900 * np.arange(n)
    low = np.where((time_s // 3600 + 1) % 24 < 7, 16.0, 20.0)
    return {
        "name": name,
        "time_s": time_s.tolist(),
        "t_in_c": (20.5 + rng.normal(0, 0.3, n)).tolist(),
        "t_out_c": (2 + 3 * np.sin(np.arange(n) / 15)).tolist(),
        "q_heat_w": rng.uniform(0, 3220, n).tolist(),
        "t_low_c": low.tolist(),
        "t_up_c": [24.0] * n,
        "error_s": [None] * 12 + rng.uniform(0, 7, n - 12).tolist(),
        "updates": [{"time_s": START + 2 * 86400, "accepted": True, "reason": "", "Ai": 3.0}],
        "initial_ai": 2.5,
    }


def test_the_figures_are_in_local_time_with_the_thermostat_the_weather_and_svgs(tmp_path):
    rng = np.random.default_rng(1)
    runs = {name: run(name, rng) for name in ("FullWinter", "PRBSNOV", "Thermostat")}
    for name in ("PartiallyAdaptive", "FullyAdaptive"):
        for mode in MODES:
            runs[f"{name}:{mode}"] = run(name, rng)
    files = write_figures(tmp_path, runs, "open_loop", MODES)
    assert files == ["fig4_indoor_temperature.png", "fig5_closeup.png", "fig6_ai_and_errors.png"]
    svg = {}
    for png in files:
        assert (tmp_path / png).stat().st_size > 10_000
        svg[png] = (tmp_path / png.replace(".png", ".svg")).read_text()
        assert "local time (Europe/Oslo)" in svg[png], png
    fig4 = svg["fig4_indoor_temperature.png"]
    assert "outdoor (°C)" in fig4 and "household thermostat" in fig4
    assert all(f"{name} MPC" in fig4 for name in ORDER)
    assert "01 Nov" in fig4 and "31 Oct" not in fig4  # the first day in Oslo, not in UTC
    fig5 = svg["fig5_closeup.png"]
    assert re.search(r"\d\d \w{3} 00:00", fig5)  # local midnights on the close-up's ticks
    fig6 = svg["fig6_ai_and_errors.png"]
    assert "threshold 5 K" in fig6 and fig6.count("ErrorS (K)") == 2  # a panel each
