"""The MPC's peak term: lower peaks for a little energy, the same in both formulations."""

from dataclasses import replace

import numpy as np
import pytest

from service.core.mpc import MPC, OPTIMAL, disagreement
from service.core.prices import hour_rows
from service.sim.rc_plant import EXAMPLE_HOUSE
from tests.support.horizons import START, cheap_nights, horizon


@pytest.fixture(scope="module")
def mpc():
    return MPC(EXAMPLE_HOUSE, version=1)


def peak_of(plan):
    return float((hour_rows(plan.start_s, 96, 0.25) @ plan.q_heat_w).max() / 1000)


def test_hour_rows_are_the_clock_hours_mean_power():
    rows = hour_rows(START, 96, 0.25)  # START is on the hour: 24 whole hours, one row unused
    assert rows.shape == (25, 96)
    q = np.arange(96, dtype=float)
    np.testing.assert_allclose((rows @ q)[:24], q.reshape(24, 4).mean(axis=1))
    assert not rows[24].any()
    late = hour_rows(START + 1800, 96, 0.25)  # from half past: two partial hours
    assert late[0].sum() == 0.5 and late[24].sum() == 0.5
    np.testing.assert_allclose(late.sum(axis=0), 0.25)  # every slot in exactly one hour


@pytest.mark.parametrize("start", [START, START + 2700])
@pytest.mark.parametrize("priced", [False, True])
def test_the_peak_term_lowers_the_peak_for_a_little_energy_in_both_formulations(mpc, start, priced):
    inputs = horizon(-5.0, start=start, seed=11)
    if priced:
        inputs = replace(inputs, price_per_kwh=cheap_nights(inputs))
    x0 = np.array([20.5, 16.0])
    plain = mpc.solve(x0, inputs)
    peaked = replace(inputs, peak_weight_per_kw=5.0)
    fast, reference = mpc.solve(x0, peaked), mpc.solve(x0, peaked, via_reference=True)
    assert fast.status == OPTIMAL and reference.status == OPTIMAL
    assert disagreement(fast, reference) is None
    assert fast.peak_kw == pytest.approx(reference.peak_kw, abs=1e-3)
    assert fast.peak_kw == pytest.approx(peak_of(fast))
    assert fast.peak_kw < 0.8 * peak_of(plain)  # a lower peak
    if priced:  # what it trades is cost (a priced plan stores heat: it may even use less energy)
        assert plain.cost <= fast.cost < 1.25 * plain.cost
    else:  # a little more energy
        assert plain.energy_kwh <= fast.energy_kwh < 1.15 * plain.energy_kwh
    assert fast.discomfort_kh <= plain.discomfort_kh + 1e-3  # comfort keeps its priority
    assert fast.as_dict()["peak_kw"] == fast.peak_kw


def test_a_heavier_weight_trades_more_energy_for_a_lower_peak(mpc):
    inputs = horizon(-5.0, seed=12)
    x0 = np.array([20.5, 16.0])
    plans = [mpc.solve(x0, replace(inputs, peak_weight_per_kw=w)) for w in (0.5, 2.0, 10.0)]
    peaks = [p.peak_kw for p in plans]
    energies = [p.energy_kwh for p in plans]
    assert peaks[0] > peaks[1] > peaks[2]
    assert energies[0] < energies[1] < energies[2]


def test_without_a_peak_weight_the_plan_is_the_same_as_before(mpc):
    inputs = horizon(-5.0, seed=8)
    x0 = np.array([19.5, 15.0])
    before = MPC(EXAMPLE_HOUSE).solve(x0, inputs)
    explicit = MPC(EXAMPLE_HOUSE).solve(x0, replace(inputs, peak_weight_per_kw=None))
    np.testing.assert_array_equal(explicit.q_heat_w, before.q_heat_w)
    assert before.peak_kw is None and "peak_kw" not in before.as_dict()
    reference = mpc.solve(x0, inputs, via_reference=True)
    assert mpc.reference.peak is False  # no peak variable in the paper's problem
    assert disagreement(before, reference) is None
    # A zero weight has the variable, and the same optimum.
    zero = mpc.solve(x0, replace(inputs, peak_weight_per_kw=0.0))
    np.testing.assert_allclose(zero.q_heat_w, before.q_heat_w, atol=1.0)


@pytest.mark.parametrize("weight", [-1.0, float("nan"), float("inf")])
def test_a_bad_peak_weight_is_refused(weight):
    with pytest.raises(ValueError, match="peak_weight_per_kw"):
        replace(horizon(), peak_weight_per_kw=weight)


def test_the_energy_already_used_in_the_first_hour_counts_toward_its_peak(mpc):
    inputs = horizon(-5.0, start=START + 2700, seed=13)  # from :45: one slot left of the hour
    x0 = np.array([20.5, 16.0])
    fresh = replace(inputs, peak_weight_per_kw=5.0)
    used = replace(fresh, peak_hour_used_kwh=2.25)  # three slots at 3 kW before this one
    for options in (fresh, used):
        fast, reference = mpc.solve(x0, options), mpc.solve(x0, options, via_reference=True)
        assert reference.status == OPTIMAL and disagreement(fast, reference) is None
        assert fast.peak_kw == pytest.approx(reference.peak_kw, abs=1e-3)
        first_hour_kw = options.peak_hour_used_kwh + fast.q_heat_w[0] * 0.25 / 1000
        assert first_hour_kw <= fast.peak_kw + 1e-6  # the whole hour, not its last slot alone
    assert mpc.solve(x0, used).peak_kw >= 2.25
    with pytest.raises(ValueError, match="peak_hour_used_kwh"):
        replace(fresh, peak_hour_used_kwh=-1.0)


@pytest.mark.parametrize("start", [START + 2700, START + 900])
def test_an_hour_already_above_q_max_is_planned_alike_in_both_formulations(mpc, start):
    # The hour's earlier slots drew more than q_max × 1 h (a report above the limit, or a
    # version with a larger one): its mean power is above q_max whatever the plan does.
    q_max_kw = mpc.settings.q_max_w / 1000
    inputs = horizon(-5.0, start=start, seed=14)
    used = replace(inputs, peak_weight_per_kw=5.0, peak_hour_used_kwh=q_max_kw + 0.5)
    x0 = np.array([20.5, 16.0])
    fast, reference = mpc.solve(x0, used), mpc.solve(x0, used, via_reference=True)
    assert fast.status == OPTIMAL and reference.status == OPTIMAL
    assert "safe_command" not in fast.fallbacks
    assert disagreement(fast, reference) is None
    assert fast.peak_kw == pytest.approx(reference.peak_kw, abs=1e-3)
    assert fast.peak_kw >= q_max_kw + 0.5  # the first hour's, the whole hour counted
