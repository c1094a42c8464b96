import logging
from dataclasses import replace

import cvxpy as cp
import numpy as np
import pytest

from service.bench.clarabel_direct import DirectClarabelMPC
from service.bench.mpc import OTHER_HOUSE, stress_cases
from service.core.mpc import (
    FAILED,
    MPC,
    OPTIMAL,
    SAFE_COMMAND,
    TIME_LIMIT,
    MPCSettings,
    disagreement,
    discomfort_kh,
    fallback_power_w,
)
from service.sim.rc_plant import EXAMPLE_HOUSE
from tests.support.horizons import START, cheap_nights, horizon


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

HOUSES = [(EXAMPLE_HOUSE, 3220.0), (OTHER_HOUSE, 5000.0)]


def assert_same_optimum(plan, energy_kwh, discomfort_kh):
    """The module's check: the energy within 0.1 %, no more discomfort than + 1e-3 Kh."""
    assert plan.status == OPTIMAL
    assert plan.energy_kwh == pytest.approx(energy_kwh, rel=1e-3, abs=1e-3)
    assert plan.discomfort_kh <= discomfort_kh + 1e-3


def test_the_reference_is_dpp_and_compiled_once_for_every_house(mpc):
    assert mpc.reference.problem.is_dpp()
    assert not mpc.via_reference and mpc.check_failed is None
    other = MPC(replace(EXAMPLE_HOUSE, Ci=3.0, UAea=0.08), MPCSettings(q_max_w=5000.0))
    assert other.reference is mpc.reference
    assert MPC(EXAMPLE_HOUSE, MPCSettings(horizon=48)).reference is not mpc.reference


@pytest.mark.parametrize(("house", "q_max_w"), HOUSES, ids=["example", "other"])
def test_the_condensed_qp_predicts_what_the_model_does(house, q_max_w):
    mpc = MPC(house, MPCSettings(q_max_w=q_max_w))
    inputs = horizon(-5.0, seed=3)
    x0 = np.array([19.0, 12.0])
    q_w = np.random.default_rng(4).uniform(0.0, q_max_w, 96)
    qp = mpc.fast.qp
    t_in = qp.free_response(x0, inputs.disturbances()) + qp.gamma @ (q_w / 1000.0)
    np.testing.assert_allclose(t_in, mpc.predict(x0, q_w, inputs), rtol=0, atol=1e-9)
    assert qp.q_max_kw == q_max_w / 1000.0
    assert np.all(np.triu(qp.gamma, 1) == 0.0)  # the heating acts on later slots only


@pytest.mark.parametrize(("x0", "t_out"), CASES)
def test_plans_agree_with_an_independent_formulation(mpc, x0, t_out):
    inputs = horizon(t_out)
    plan = mpc.solve(x0, inputs)
    q_ref, status_ref, _ = DirectClarabelMPC(EXAMPLE_HOUSE, MPCSettings(tolerance=1e-10)).solve(
        x0, inputs
    )
    assert status_ref == "Solved"
    t_ref = mpc.predict(x0, q_ref, inputs)
    assert_same_optimum(
        plan, q_ref.sum() * 0.25 / 1000, discomfort_kh(t_ref, inputs.t_low_c, inputs.t_up_c, 0.25)
    )
    assert np.all(plan.q_heat_w >= 0.0)
    assert np.all(plan.q_heat_w <= 3220.0)
    assert plan.parameter_version == 1


@pytest.mark.parametrize("case", stress_cases(), ids=lambda case: case.label)
def test_the_fast_path_finds_the_references_optimum(case):
    mpc = MPC(case.house, case.settings)
    reference = mpc.solve(case.x0, case.inputs, via_reference=True)
    assert reference.status == OPTIMAL
    assert_same_optimum(
        mpc.solve(case.x0, case.inputs), reference.energy_kwh, reference.discomfort_kh
    )


def test_warm_resolves_along_a_closed_loop_keep_the_optimum():
    # Each step from the last one's working set; the plant is the model, with noise.
    mpc = MPC(EXAMPLE_HOUSE)
    tight = DirectClarabelMPC(EXAMPLE_HOUSE, MPCSettings(tolerance=1e-10))
    rng = np.random.default_rng(5)
    x = np.array([17.0, 12.0])
    for k in range(24):
        inputs = horizon(-8.0, start=START + 6 * 3600 + 900 * k, seed=6)
        plan = mpc.solve(x, inputs)
        q_ref, status, _ = tight.solve(x, inputs)
        assert status == "Solved"
        t_ref = mpc.predict(x, q_ref, inputs)
        assert_same_optimum(
            plan,
            q_ref.sum() * 0.25 / 1000,
            discomfort_kh(t_ref, inputs.t_low_c, inputs.t_up_c, 0.25),
        )
        u = np.array([inputs.t_out_c[0], plan.command_w / 1000, inputs.q_int_w[0] / 1000, 0.0])
        x = mpc.F @ x + mpc.model.G @ u + rng.normal(0.0, [0.1, 0.03])


def test_a_version_that_fails_its_check_solves_through_the_reference(caplog):
    # A regularisation this large moves the fast path's optimum: a real disagreement.
    with caplog.at_level(logging.WARNING, logger="service.core.mpc"):
        mpc = MPC(EXAMPLE_HOUSE, MPCSettings(regularisation=1.0), version="v7")
    assert mpc.via_reference
    assert mpc.check_failed is not None
    warning = caplog.records[-1].getMessage()
    assert "MPC v7" in warning and mpc.check_failed in warning and "reference" in warning
    x0, inputs = np.array([12.0, 8.0]), horizon(-5.0)
    plan = mpc.solve(x0, inputs)
    reference = MPC(EXAMPLE_HOUSE).solve(x0, inputs, via_reference=True)
    assert plan.status == OPTIMAL
    np.testing.assert_allclose(plan.q_heat_w, reference.q_heat_w, atol=1e-6)


def test_the_shared_reference_keeps_nothing_of_the_house_before():
    house_b = MPC(OTHER_HOUSE, MPCSettings(q_max_w=5000.0))
    x0, inputs = np.array([19.0, 14.0]), horizon(-15.0, seed=2)
    alone = house_b.solve(x0, inputs, via_reference=True)
    MPC(EXAMPLE_HOUSE).solve(np.array([5.0, 2.0]), horizon(-30.0), via_reference=True)
    after_a = house_b.solve(x0, inputs, via_reference=True)
    np.testing.assert_array_equal(after_a.q_heat_w, alone.q_heat_w)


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


@pytest.mark.parametrize("via_reference", [False, True], ids=["fast", "reference"])
def test_a_solver_time_out_gives_the_safe_command_in_the_same_step(via_reference):
    impatient = MPC(EXAMPLE_HOUSE, MPCSettings(time_limit_s=1e-7))
    assert impatient.check_failed == "the reference solved time_limit"
    assert not impatient.via_reference  # nothing to judge the fast path by
    inputs = horizon(0.0)
    plan = impatient.solve(np.array([20.5, 15.0]), inputs, via_reference=via_reference)
    assert plan.status == TIME_LIMIT
    assert SAFE_COMMAND in plan.fallbacks
    expected = fallback_power_w(EXAMPLE_HOUSE, 20.5, inputs, 3220.0)
    assert plan.command_w == expected
    assert 0 < expected < 3220.0


@pytest.mark.parametrize("via_reference", [False, True], ids=["fast", "reference"])
def test_a_failed_solve_is_a_status_and_the_next_step_solves_again(via_reference):
    mpc = MPC(EXAMPLE_HOUSE)
    inputs = horizon(0.0)
    plan = mpc.solve(np.array([np.nan, 15.0]), inputs, via_reference=via_reference)
    assert plan.status == FAILED
    assert SAFE_COMMAND in plan.fallbacks
    assert np.isfinite(plan.command_w)
    again = mpc.solve(np.array([20.5, 15.0]), inputs, via_reference=via_reference)
    assert again.status == OPTIMAL and SAFE_COMMAND not in again.fallbacks


def test_the_fallback_heats_a_cold_house_and_stops_in_a_warm_one():
    inputs = horizon(-10.0)
    assert fallback_power_w(EXAMPLE_HOUSE, 15.0, inputs, 3220.0) == 3220.0
    assert fallback_power_w(EXAMPLE_HOUSE, 25.0, inputs, 3220.0) == 0.0


def with_options(inputs, backoff_k=None, price_per_kwh=None):
    return replace(inputs, backoff_k=backoff_k, price_per_kwh=price_per_kwh)


def test_without_prices_or_back_off_the_plan_is_the_papers_exactly(mpc):
    inputs = horizon(-5.0, seed=8)
    x0 = np.array([19.5, 15.0])
    paper = MPC(EXAMPLE_HOUSE).solve(x0, inputs)
    for options in (
        {"price_per_kwh": np.full(96, np.nan)},  # no price known
        {"price_per_kwh": np.full(96, 2.0)},  # one price: cost is energy times a constant
        {"backoff_k": np.zeros(96)},
    ):
        plan = MPC(EXAMPLE_HOUSE).solve(x0, with_options(inputs, **options))
        np.testing.assert_array_equal(plan.q_heat_w, paper.q_heat_w)
        reference = mpc.solve(x0, with_options(inputs, **options), via_reference=True)
        paper_reference = mpc.solve(x0, inputs, via_reference=True)
        np.testing.assert_array_equal(reference.q_heat_w, paper_reference.q_heat_w)
    assert "t_low_effective_c" not in paper.as_dict() and "cost" not in paper.as_dict()


def test_the_back_off_raises_the_lower_limit_in_both_formulations(mpc):
    inputs = horizon(-5.0, seed=9)
    x0 = np.array([20.5, 16.0])
    backoff = np.linspace(0.05, 0.6, 96)
    held = with_options(inputs, backoff_k=backoff)
    fast, reference = mpc.solve(x0, held), mpc.solve(x0, held, via_reference=True)
    assert reference.status == OPTIMAL
    assert disagreement(fast, reference) is None
    effective = np.minimum(inputs.t_low_c + backoff, inputs.t_up_c)
    np.testing.assert_array_equal(fast.t_low_effective_c, effective)
    assert np.all(fast.t_in_c >= effective - 1e-3)  # reachable from here: held, not violated
    plain = mpc.solve(x0, inputs)
    assert fast.energy_kwh > plain.energy_kwh  # a margin costs energy
    assert fast.discomfort_kh == 0.0  # judged on the real band
    assert fast.as_dict()["t_low_effective_c"] == [round(float(v), 4) for v in effective]


def test_a_back_off_never_inverts_the_band(mpc):
    inputs = horizon(0.0, seed=10)
    held = with_options(inputs, backoff_k=np.full(96, 10.0))
    np.testing.assert_array_equal(held.t_low_effective_c, inputs.t_up_c)
    plan = mpc.solve(np.array([22.0, 18.0]), held)
    assert plan.status == OPTIMAL


def test_with_prices_the_plan_is_cheaper_and_agrees_with_the_reference(mpc):
    inputs = horizon(-5.0, seed=11)
    x0 = np.array([20.5, 16.0])
    price = cheap_nights(inputs)
    priced = with_options(inputs, price_per_kwh=price, backoff_k=np.full(96, 0.2))
    fast, reference = mpc.solve(x0, priced), mpc.solve(x0, priced, via_reference=True)
    assert reference.status == OPTIMAL and disagreement(fast, reference) is None
    energy_only = mpc.solve(x0, with_options(inputs, backoff_k=np.full(96, 0.2)))
    known = np.isfinite(price)

    def cost_of(plan):
        return float(np.sum(price[known] * plan.q_heat_w[known]) * 0.25 / 1000)

    assert fast.cost == pytest.approx(cost_of(fast))
    assert fast.cost < 0.95 * cost_of(energy_only)  # it heats in the cheap hours instead
    assert fast.discomfort_kh <= energy_only.discomfort_kh + 1e-3
    assert fast.as_dict()["cost"] == fast.cost


def test_warm_resolves_follow_changing_prices():
    # The fast path's workspace keeps its cost vector; a new price must reach the solver.
    mpc = MPC(EXAMPLE_HOUSE)
    inputs = horizon(-5.0, seed=12)
    x0 = np.array([20.5, 16.0])
    for price in (cheap_nights(inputs), np.full(96, np.nan), cheap_nights(inputs)[::-1]):
        priced = with_options(inputs, price_per_kwh=price)
        fast = mpc.solve(x0, priced)
        reference = mpc.solve(x0, priced, via_reference=True)
        np.testing.assert_allclose(fast.q_heat_w, reference.q_heat_w, atol=5.0)


@pytest.mark.parametrize(
    "options",
    [
        {"backoff_k": np.full(95, 0.1)},
        {"backoff_k": np.full(96, -0.1)},
        {"backoff_k": np.full(96, np.nan)},
        {"price_per_kwh": np.full(96, np.inf)},
        {"price_per_kwh": np.ones(3)},
    ],
)
def test_bad_options_of_the_horizon_are_refused(options):
    with pytest.raises(ValueError, match="backoff_k|price_per_kwh"):
        with_options(horizon(), **options)


def test_a_back_off_of_the_upper_limit_lowers_it_in_both_formulations(mpc):
    inputs = horizon(-5.0, seed=13)
    x0 = np.array([23.8, 19.0])  # near the top of the band
    price = cheap_nights(inputs)  # cheap hours invite storing heat up to the limit
    held = with_options(inputs, price_per_kwh=price)
    held = replace(held, backoff_up_k=np.full(96, 0.8))
    fast, reference = mpc.solve(x0, held), mpc.solve(x0, held, via_reference=True)
    assert reference.status == OPTIMAL and disagreement(fast, reference) is None
    np.testing.assert_array_equal(fast.t_up_effective_c, inputs.t_up_c - 0.8)
    assert fast.t_low_effective_c is None
    assert np.all(fast.t_in_c[8:] <= inputs.t_up_c[8:] - 0.8 + 1e-3)  # once it has cooled
    wide = replace(held, backoff_k=np.full(96, 3.0), backoff_up_k=np.full(96, 3.0))
    assert np.all(wide.t_up_effective_c >= wide.t_low_effective_c)  # never inverted
    day = inputs.t_low_c == 20.0  # 23 °C above 21 °C: the band closes on the lower limit
    np.testing.assert_array_equal(wide.t_up_effective_c[day], wide.t_low_effective_c[day])
    assert "t_up_effective_c" in fast.as_dict()
