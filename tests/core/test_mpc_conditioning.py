"""A fast model far above its band: the fast path's conditioning, the hot check, the fallback.

The data are a service's own record of a sunny house (a re-fit with both
capacities at their lower bounds, in force for 25 slots while the house was at
30-34 °C): DAQP cycled at every one of them until the soft rows' pivots were held
above its tolerance.
"""

import json
from dataclasses import replace
from pathlib import Path

from service.core.mpc import FAST_PATH_FAILED, MPC, OPTIMAL, MPCSettings
from service.core.mpc.check import hot_inputs
from service.core.mpc.fast import DAQP_SING_TOL, PIVOT_MARGIN, FastSolver
from service.io.params_json import params_from_dict

DATA = Path(__file__).parent / "data" / "hot_fast_model"


def fast_model():
    doc = json.loads((DATA / "params_v30.json").read_text())
    return params_from_dict(doc.get("params", doc))[0]


def test_every_soft_rows_pivot_stays_above_daqps_tolerance():
    mpc = MPC(fast_model(), MPCSettings(), version=30)
    qp, delta = mpc.fast.qp, mpc.fast.regularisation
    pivots = qp.soft_rho * delta / (qp.gamma**2).sum(axis=1)
    assert pivots.min() >= PIVOT_MARGIN * DAQP_SING_TOL * (1 - 1e-12)
    assert delta > MPCSettings().regularisation  # this model needs more than the default
    assert delta < 10 * MPCSettings().regularisation  # and not much more


def test_the_fast_model_plans_no_heat_far_above_its_band_on_the_fast_path():
    mpc = MPC(fast_model(), MPCSettings(), version=30)
    assert mpc.check_failed is None and not mpc.via_reference  # the hot case included
    x0, inputs = hot_inputs(mpc.settings)
    plan = mpc.solve(x0, inputs)
    assert plan.status == OPTIMAL and FAST_PATH_FAILED not in plan.fallbacks
    assert plan.q_heat_w.max() < 0.01  # W: none (a solver's zero)


def test_the_failing_slot_plans_optimal_through_the_command_line(heatmpc, tmp_path):
    done = heatmpc(
        "plan",
        "--params",
        str(DATA / "params_v30.json"),
        "--data",
        str(DATA / "recent.csv"),
        "--forecast",
        str(DATA / "forecast.csv"),
        "--at",
        "2026-11-19T16:45:00Z",
        "--time-zone",
        "Etc/GMT+7",
        "--out",
        str(tmp_path / "plan.json"),
    )
    assert done.returncode == 0, done.stderr
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["status"] == "optimal", plan["fallbacks"]
    assert plan["q_heat_w"][0] == 0.0
    assert "safe_command" not in plan["fallbacks"]


def test_a_fast_solve_that_fails_is_solved_by_the_reference_in_the_same_call():
    mpc = MPC(fast_model(), MPCSettings(), version=30)
    # A workspace that cannot finish (a time limit no solve meets): the fast path fails.
    mpc.fast = FastSolver(mpc.fast.qp, replace(mpc.settings, time_limit_s=1e-12), mpc.shape)
    x0, inputs = hot_inputs(mpc.settings)
    plan = mpc.solve(x0, inputs)
    assert plan.status == OPTIMAL
    assert FAST_PATH_FAILED in plan.fallbacks and "safe_command" not in plan.fallbacks
    assert plan.detail.startswith("fast path: time_limit")
    assert plan.q_heat_w.max() < 0.01  # W: none (a solver's zero)
    without = mpc.solve(x0, inputs, fallback=False)
    assert without.status == "time_limit" and "safe_command" in without.fallbacks
