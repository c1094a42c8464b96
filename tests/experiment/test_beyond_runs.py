"""The beyond runs' slots kept beside their reports: gzipped JSON that matches the results."""

import gzip
import json
from pathlib import Path

import pytest

BEYOND = Path(__file__).resolve().parents[2] / "docs" / "experiment" / "beyond"
COLUMNS = ("time_s", "t_in_c", "q_heat_w", "t_low_c", "t_up_c")


@pytest.mark.parametrize("folder", sorted(p.name for p in BEYOND.iterdir() if p.is_dir()))
def test_each_runs_slots_are_kept_gzipped_and_agree_with_its_results(folder):
    assert not (BEYOND / folder / "runs.json").exists()
    with gzip.open(BEYOND / folder / "runs.json.gz", "rt", encoding="utf-8") as file:
        runs = json.load(file)
    results = json.loads((BEYOND / folder / "results.json").read_text(encoding="utf-8"))
    assert set(runs) == set(results["controllers"])
    for name, run in runs.items():
        lengths = {len(run[column]) for column in COLUMNS}
        assert len(lengths) == 1 and lengths.pop() > 0, name
        assert run["kpis"]["energy_kwh"] == results["controllers"][name]["energy_kwh"], name
