"""The house controller's rules: the horizon's inputs, when the back-off is learned, adoption."""

import numpy as np
import pytest

from service.core.backoff import Backoff, BackoffSettings, prior_backoff
from service.core.controller import (
    ControllerState,
    HouseConfig,
    Margins,
    adopt,
    horizon_inputs,
    hour_used_kwh,
    phase_of,
    prior,
    relearn,
    relearn_due,
    step,
)
from service.core.mpc import MPC, MPCSettings
from service.core.prices import known_until_s
from service.core.step import ModelVersion, StepRules
from service.sim.rc_plant import EXAMPLE_HOUSE, example_series

START = 1763856000  # 2025-11-23T00:00Z, a Sunday
N = 96


def config(**options):
    return HouseConfig(**{"backoff": BackoffSettings(), **options})


def version(number=1, params=EXAMPLE_HOUSE):
    return ModelVersion.of(number, params, MPC(params, MPCSettings(), version=number))


def test_a_house_starts_from_the_prior_and_learns_again_at_its_own_phase():
    house = config(phase_s=phase_of("house-1"))
    assert house.phase_s != phase_of("house-2")  # a fleet spreads over the day
    state = ControllerState(margins=prior(house, 1, START + 900))
    assert state.margins.upper is None
    assert np.allclose(state.margins.lower.by_lead_k, prior_backoff(N, BackoffSettings()))
    due = [relearn_due(house, state, 1, START + 900 * (1 + k)) for k in range(1, 97)]
    first = due.index(True)
    assert all(due[first:])
    assert (START + 900 * (first + 2) - house.phase_s) % 86400 == 0  # at the house's phase
    assert relearn_due(house, state, 2, START + 1800)  # another version's margins: at once
    assert relearn_due(config(), ControllerState(), 1, START)  # none yet
    upper_on = config(backoff=BackoffSettings(upper=True))
    assert relearn_due(upper_on, state, 1, START + 1800)  # the upper margin switched on
    off = HouseConfig()
    assert prior(off, 1, START) is None and not relearn_due(off, state, 1, START)


def test_the_horizon_carries_both_margins_the_known_prices_and_the_hour_so_far():
    house = config(
        backoff=BackoffSettings(upper=True), peak_weight_per_kw=2.0, price_publish_hour=13
    )
    lower = Backoff(np.full(N, 0.3), np.r_[np.zeros(95), 1.2])
    upper = Backoff(np.full(N, 0.2))
    state = ControllerState(margins=Margins(lower, upper, 1, START))
    slot = START + 10 * 3600  # 11:00 local: tomorrow's prices are not published yet
    price = np.arange(N, dtype=float)
    inputs = horizon_inputs(house, state, slot, price_per_kwh=price, hour_used_kwh=0.7)
    until = known_until_s(slot, "Europe/Oslo", 13)
    known = slot + 900 * np.arange(N) < until
    assert np.array_equal(np.isfinite(inputs.price_per_kwh), known)
    assert np.array_equal(inputs.price_per_kwh[known], price[known])
    assert np.allclose(inputs.backoff_k, lower.for_horizon(slot))
    assert inputs.backoff_k.max() == 1.2  # the time-of-day margin at midnight's slot
    assert np.allclose(inputs.backoff_up_k, 0.2)
    assert inputs.peak_weight_per_kw == 2.0 and inputs.peak_hour_used_kwh == 0.7
    # Without a publication hour every price held is known; none finite is no price.
    everything = horizon_inputs(config(), ControllerState(), slot, price_per_kwh=price)
    assert np.isfinite(everything.price_per_kwh).all()
    assert everything.peak_hour_used_kwh == 0.0  # no peak term: nothing carried
    assert np.allclose(everything.backoff_k, prior_backoff(N, BackoffSettings()))  # the prior
    unknown = horizon_inputs(config(), ControllerState(), slot, price_per_kwh=np.full(N, np.nan))
    assert unknown.price_per_kwh is None
    paper = horizon_inputs(HouseConfig(), state, slot)
    assert paper.backoff_k is None and paper.backoff_up_k is None  # the paper's band


def test_the_hour_so_far_counts_only_the_slots_of_the_clock_hour_before_this_one():
    times = START + 900 * np.arange(8)
    power = np.array([8000.0] * 4 + [2000.0, 3000.0, 4000.0, 9000.0])
    assert hour_used_kwh(int(times[7]), times, power) == pytest.approx((2 + 3 + 4) * 0.25)
    assert hour_used_kwh(int(times[4]), times, power) == 0.0  # the hour's first slot


def test_a_version_adopted_keeps_the_replaced_margins_as_a_floor_while_it_learns_on_its_fit():
    house = config()
    wide = Margins(Backoff(np.full(N, 1.9)), None, 1, START)
    adopted = adopt(ControllerState(margins=wide), np.array([20.5, 15.0]), START + 7 * 86400)
    assert adopted.step.x_pred == (20.5, 15.0) and adopted.predecessor == wide
    record = example_series(7.0, seed=5, start_s=START)
    now = int(record.time_s[-1]) + 900
    learned = relearn(house, adopted, version(2), record, now).margins
    assert learned.version == 2 and learned.learned_s == now
    assert np.all(learned.lower.by_lead_k >= 1.9)  # the history still overlaps the fit
    later = relearn(house, adopted, version(2), record, now + 8 * 86400).margins
    assert later.lower.by_lead_k.min() < 1.9  # past it: the version's own errors only
    assert not relearn_due(house, replace_margins(adopted, learned), 2, now)


def replace_margins(state, margins):
    from dataclasses import replace

    return replace(state, margins=margins)


def test_the_step_runs_under_the_houses_rules_or_the_ones_given():
    house = config(rules=StepRules(mode="shadow"))
    inputs = horizon_inputs(house, ControllerState(), START)
    state, decision = step(house, ControllerState(), 20.5, inputs, version())
    assert decision.plan is not None and decision.command_w is None  # shadow: nothing sent
    assert state.step.history_slots == 1 and state.margins is None
    _, manual = step(house, state, 20.4, inputs, version(), StepRules(mode="manual"))
    assert manual.plan is None and manual.status == "manual"
