from dataclasses import replace

import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp

from service.bench.clarabel_direct import DirectClarabelMPC
from service.core.comfort import ComfortSchedule
from service.core.horizon import Forecast, build_inputs
from service.core.mpc import (
    FAILED,
    MPC,
    OPTIMAL,
    SAFE_COMMAND,
    TIME_LIMIT,
    MPCSettings,
    fallback_power_w,
)
from service.sim.rc_plant import EXAMPLE_HOUSE

START = 1763856000  # 2025-11-23T00:00Z, 01:00 in Oslo


def horizon(t_out_c=0.0, start=START, seed=0):
    rng = np.random.default_rng(seed)
    times = start + 900 * np.arange(120, dtype=np.int64)
    forecast = Forecast(
        times,
        t_out_c + rng.normal(0.0, 1.0, 120),
        np.clip(rng.normal(80.0, 80.0, 120), 0.0, None),
    )
    return build_inputs(
        start, 96, time_zone="Europe/Oslo", schedule=ComfortSchedule(), forecast=forecast
    )


@pytest.fixture(scope="module")
def mpc():
    return MPC(EXAMPLE_HOUSE, version=1)


CASES = [
    (np.array([20.5, 15.0]), 0.0),  # in the band at night
    (np.array([12.0, 8.0]), -5.0),  # a cold start far below the band
    (np.array([5.0, 2.0]), -30.0),  # far below, and full power cannot keep up
    (np.array([27.0, 20.0]), 8.0),  # too warm: nothing to do but wait
    (np.array([19.0, 14.0]), -15.0),
]

OTHER_HOUSE = replace(EXAMPLE_HOUSE, Ci=3.0, Ce=20.0, UAea=0.08, Ai=1.0)
HOUSES = [(EXAMPLE_HOUSE, 3220.0), (OTHER_HOUSE, 5000.0)]


def test_the_problem_is_dpp_and_compiled_once_for_every_house(mpc):
    assert mpc.problem.is_dpp()
    assert mpc.template.ready and mpc.compiled is not None
    other = MPC(replace(EXAMPLE_HOUSE, Ci=3.0, UAea=0.08), MPCSettings(q_max_w=5000.0))
    assert other.template is mpc.template
    assert MPC(EXAMPLE_HOUSE, MPCSettings(horizon=48)).template is not mpc.template


def test_a_houses_qp_is_the_data_cvxpy_compiles_for_it():
    mpc = MPC(OTHER_HOUSE, MPCSettings(q_max_w=5000.0))
    inputs = horizon(-5.0, seed=2)
    x0 = np.array([19.0, 12.0])
    disturbance = inputs.disturbances() @ mpc.G_dist.T
    step = np.concatenate([x0, disturbance.ravel(), inputs.t_low_c, inputs.t_up_c])
    mpc.template.set(np.concatenate([mpc.house, step]))
    data = mpc.problem.get_problem_data(cp.CLARABEL)[0]
    qp = mpc.compiled
    np.testing.assert_allclose(qp.P.toarray(), sp.triu(data["P"]).toarray(), rtol=1e-12)
    np.testing.assert_allclose(qp.c, data["c"], rtol=1e-12)
    np.testing.assert_allclose(qp.A.toarray(), data["A"].toarray(), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(qp.b(step), data["b"], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("x0", "t_out"), CASES)
def test_plans_agree_with_an_independent_formulation(mpc, x0, t_out):
    inputs = horizon(t_out)
    plan = mpc.solve(x0, inputs)
    q_ref, status_ref, _ = DirectClarabelMPC(EXAMPLE_HOUSE).solve(x0, inputs)
    assert status_ref == "Solved"
    assert plan.status == OPTIMAL
    t_ref = mpc.predict(x0, q_ref, inputs)
    energy_ref = q_ref.sum() * 0.25 / 1000
    violation_ref = np.maximum(inputs.t_low_c - t_ref, 0) + np.maximum(t_ref - inputs.t_up_c, 0)
    assert plan.energy_kwh == pytest.approx(energy_ref, rel=1e-5, abs=1e-4)
    assert plan.discomfort_kh == pytest.approx(violation_ref.sum() * 0.25, rel=1e-5, abs=1e-5)
    assert np.all(plan.q_heat_w >= 0.0)
    assert np.all(plan.q_heat_w <= 3220.0)
    assert plan.parameter_version == 1


@pytest.mark.parametrize(("house", "q_max_w"), HOUSES, ids=["example", "other"])
@pytest.mark.parametrize(("x0", "t_out"), CASES)
def test_the_compiled_resolve_is_cvxpys_own_solution(house, q_max_w, x0, t_out):
    # Both houses solve through the one cvxpy problem, one after the other.
    mpc = MPC(house, MPCSettings(q_max_w=q_max_w))
    inputs = horizon(t_out, seed=1)
    fast = mpc.solve(x0, inputs)
    reference = mpc.solve(x0, inputs, via_cvxpy=True)
    assert reference.status == fast.status == OPTIMAL
    np.testing.assert_allclose(fast.q_heat_w, reference.q_heat_w, atol=1e-6)
    q_direct, status, _ = DirectClarabelMPC(house, MPCSettings(q_max_w=q_max_w)).solve(x0, inputs)
    assert status == "Solved"
    assert fast.energy_kwh == pytest.approx(q_direct.sum() * 0.25 / 1000, rel=1e-5, abs=1e-4)


def lexicographic_reference(x0, inputs):
    """Least squared violation first, then least energy for it: two solves, condensed form."""
    model = EXAMPLE_HOUSE.discretise()
    n = 96
    g_heat = model.G[:, 1]
    impulse = np.empty(n)
    power = np.eye(2)
    for j in range(n):
        impulse[j] = (power @ g_heat)[0]
        power = model.F @ power
    gamma = np.zeros((n, n))
    for i in range(n):
        gamma[i, : i + 1] = impulse[i::-1]
    free = MPC(EXAMPLE_HOUSE).predict(x0, np.zeros(n), inputs)
    q = cp.Variable(n)
    t_in = free + gamma @ (q * 1000.0) / 1000.0
    violation = cp.pos(inputs.t_low_c - t_in) + cp.pos(t_in - inputs.t_up_c)
    bounds = [q >= 0, q <= 3.22]
    least = cp.Problem(cp.Minimize(cp.sum_squares(violation)), bounds)
    least.solve(solver=cp.CLARABEL)
    budget = least.value
    energy = cp.Problem(
        cp.Minimize(cp.sum(q) * 0.25), [*bounds, cp.sum_squares(violation) <= budget + 1e-6]
    )
    energy.solve(solver=cp.CLARABEL)
    return budget, energy.value


# The reference's second stage (a quadratic constraint at its own optimum) is
# hard for an interior point: Clarabel may call it inaccurate while agreeing.
@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
@pytest.mark.parametrize(("x0", "t_out"), CASES[1:3])
def test_from_a_cold_start_the_violation_is_the_least_possible_then_the_energy(mpc, x0, t_out):
    inputs = horizon(t_out)
    plan = mpc.solve(x0, inputs)
    assert plan.status == OPTIMAL
    least_violation, least_energy = lexicographic_reference(x0, inputs)
    violation = np.maximum(inputs.t_low_c - plan.t_in_c, 0) + np.maximum(
        plan.t_in_c - inputs.t_up_c, 0
    )
    assert least_violation > 1.0  # the case is infeasible without slack
    assert np.sum(violation**2) == pytest.approx(least_violation, rel=1e-4)
    assert plan.energy_kwh == pytest.approx(least_energy, rel=1e-3)
    assert plan.command_w == pytest.approx(3220.0, abs=0.01)  # all in, from the first slot


def test_inside_the_band_the_plan_uses_the_setback_and_preheats(mpc):
    plan = mpc.solve(np.array([20.5, 15.0]), horizon(0.0))
    assert plan.discomfort_kh < 1e-3
    # 01:00 local: the setback lets the house cool; heat comes before 07:00.
    assert plan.t_in_c[:8].max() < 20.5
    morning = slice(20, 24)  # the slots that end at 06:15 ... 07:00 local
    assert plan.q_heat_w[morning].sum() > 0
    assert plan.t_in_c[23] >= 20.0 - 1e-3


def test_the_night_setback_follows_local_time_across_daylight_saving(mpc):
    # 2025-10-26, summer time has ended: 23:00 local is 22:00 UTC.
    start = 1761508800  # 2025-10-26T20:00Z = 21:00 local
    plan = mpc.solve(np.array([20.5, 15.0]), horizon(5.0, start=start))
    # The band at the end of slot j (20:15Z + 15 min · j): setback from 22:00Z.
    assert plan.t_low_c[6] == 20.0  # ends 21:45Z = 22:45 local
    assert plan.t_low_c[7] == 16.0  # ends 22:00Z = 23:00 local
    assert plan.t_low_c[38] == 16.0  # ends 05:45Z = 06:45 local
    assert plan.t_low_c[39] == 20.0  # ends 06:00Z = 07:00 local


def test_a_solver_time_out_gives_the_safe_command_in_the_same_step():
    impatient = MPC(EXAMPLE_HOUSE, MPCSettings(time_limit_s=1e-7))
    inputs = horizon(0.0)
    plan = impatient.solve(np.array([20.5, 15.0]), inputs)
    assert plan.status == TIME_LIMIT
    assert SAFE_COMMAND in plan.fallbacks
    expected = fallback_power_w(EXAMPLE_HOUSE, 20.5, inputs, 3220.0)
    assert plan.command_w == expected
    assert 0 < expected < 3220.0


def test_a_failed_solve_is_a_status_not_an_exception(mpc):
    inputs = horizon(0.0)
    plan = mpc.solve(np.array([np.nan, 15.0]), inputs)
    assert plan.status == FAILED
    assert SAFE_COMMAND in plan.fallbacks
    assert np.isfinite(plan.command_w)


def test_the_fallback_heats_a_cold_house_and_stops_in_a_warm_one():
    inputs = horizon(-10.0)
    assert fallback_power_w(EXAMPLE_HOUSE, 15.0, inputs, 3220.0) == 3220.0
    assert fallback_power_w(EXAMPLE_HOUSE, 25.0, inputs, 3220.0) == 0.0
