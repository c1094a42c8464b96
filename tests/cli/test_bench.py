import json

import pytest


def test_bench_prints_one_json_object_per_line_with_its_baseline(heatmpc_here):
    done = heatmpc_here("bench", "objective", "--runs", "1")
    assert done.returncode == 0, done.stderr
    records = [json.loads(line) for line in done.stdout.splitlines()]
    names = [r["bench"] for r in records]
    assert names == ["objective_one_step_7d", "objective_multi_step_7d"]
    one_step = records[0]
    assert one_step["median_s"] > 0 and one_step["runs"] == 20
    assert one_step["ratio"] == one_step["median_s"] / one_step["baseline_median_s"]
    # Both ways of running the predictor give the same figure.
    assert one_step["agreement_c"] < 1e-9


def test_unknown_bench_exits_2(heatmpc_here):
    done = heatmpc_here("bench", "nonsense")
    assert done.returncode == 2
    assert "unknown benchmark(s) nonsense" in done.stderr


@pytest.mark.slow
def test_mpc_bench_puts_each_solver_beside_clarabel_on_the_same_instances(heatmpc):
    done = heatmpc("bench", "mpc", "--runs", "1")
    assert done.returncode == 0, done.stderr
    records = [json.loads(line) for line in done.stdout.splitlines()]
    solved = [r for r in records if "skipped" not in r]
    for scenario in ("mpc_resolve", "mpc_resolve_cold_start"):
        rows = {r["solver"]: r for r in solved if r["bench"] == scenario}
        assert {"clarabel", "daqp", "mpc_solve"} <= set(rows)
        floor = rows["clarabel"]
        for rec in rows.values():
            assert rec["runs"] == 40 and rec["stress_cases"] == 32
            assert rec["baseline_median_s"] == floor["median_s"]
            assert rec["ratio"] == rec["median_s"] / floor["median_s"]
            assert rec["p99_s"] >= rec["median_s"] > 0
        # The solver the MPC uses gives the reference's optimum everywhere.
        for name in ("daqp", "mpc_solve"):
            assert rows[name]["same_optimum"], rows[name]
            assert rows[name]["failures"] == rows[name]["stress_failures"] == 0
    (build,) = [r for r in records if r["bench"] == "mpc_build"]
    assert build["runs"] == 10


def test_step_claims_bench_claims_every_house_on_each_engine(heatmpc_here, pg_url, monkeypatch):
    monkeypatch.setenv("HEATMPC_BENCH_PG_URL", pg_url)
    done = heatmpc_here("bench", "step_claims", "--runs", "1")
    assert done.returncode == 0, done.stderr
    records = [json.loads(line) for line in done.stdout.splitlines()]
    assert [(r["bench"], r["db"]) for r in records] == [
        ("step_claims_10000_houses", "sqlite"),
        ("step_claims_10000_houses", "postgresql"),
    ]
    assert all(r["runs"] == 1 and r["median_s"] > 0 for r in records)
