"""The in-process loop with the learned back-off and with prices, against the drifting house."""

import numpy as np
import pytest

from service.core.adaptation import AdaptationSettings
from service.core.backoff import BackoffSettings, prior_backoff
from service.core.closed_loop import LoopSettings, run_closed_loop
from service.core.prices import run_cost, synthetic_day_ahead
from service.sim.rc_plant import EXAMPLE_HOUSE, drifting_example_plant

START = 1761955200  # 2025-11-01T00:00Z
DAYS = 6
PRICES = synthetic_day_ahead(START, DAYS + 3, "Europe/Oslo", seed=4)
WRONG = EXAMPLE_HOUSE.with_values(UAinf=0.012, Ai=4.5)
"""A model that predicts the house warmer than it is: the MPC's cold mornings."""


def run(**options):
    plant = drifting_example_plant(START, DAYS, drift_after_days=DAYS + 1)
    settings = LoopSettings(days=DAYS, adaptation=AdaptationSettings(strategy="lti"), **options)
    return run_closed_loop(plant, WRONG, settings)


@pytest.fixture(scope="module")
def loops():
    return {
        "paper": run(),
        "backoff": run(backoff=BackoffSettings()),
        "prices": run(backoff=BackoffSettings(), prices=PRICES),
    }


def below_kh(result):
    return float(np.sum(np.maximum(result.t_low_c - result.t_in_c, 0.0)) * 0.25)


def test_every_step_solves_to_optimal(loops):
    for result in loops.values():
        assert result.kpis()["not_optimal_steps"] == 0


def test_the_back_off_starts_from_the_prior_and_is_learned_from_the_records(loops):
    backoff = loops["backoff"].backoff_k
    warmup = 48  # 12 h under the PI thermostat, then a day with too little history
    first_day = backoff[: 96 + warmup]
    assert np.all(first_day == prior_backoff(96, BackoffSettings())[0])
    learned = backoff[3 * 96 :]
    assert np.isfinite(learned).all()
    assert np.any(learned != first_day[0])
    assert len(np.unique(learned)) > DAYS  # by the time of day too, not by lead alone
    assert loops["paper"].backoff_k is None


def test_a_back_off_learned_from_the_errors_keeps_the_house_out_of_the_cold(loops):
    paper, robust = loops["paper"], loops["backoff"]
    after = slice(3 * 96, None)  # once it has learned
    cold_paper = np.sum(np.maximum(paper.t_low_c - paper.t_in_c, 0.0)[after]) * 0.25
    cold_robust = np.sum(np.maximum(robust.t_low_c - robust.t_in_c, 0.0)[after]) * 0.25
    assert cold_robust < 0.5 * cold_paper
    assert robust.kpis()["energy_kwh"] > paper.kpis()["energy_kwh"]


def test_prices_make_the_heating_cheaper_with_the_same_comfort(loops):
    robust, priced = loops["backoff"], loops["prices"]
    robust_cost = run_cost(PRICES, robust.time_s, robust.q_heat_w)
    assert priced.kpis()["cost"] == pytest.approx(run_cost(PRICES, priced.time_s, priced.q_heat_w))
    assert priced.kpis()["cost"] < 0.95 * robust_cost
    assert below_kh(priced) <= below_kh(robust) + 1.0
    assert robust.kpis()["cost"] is None
    assert priced.kpis()["peak_kw"] <= 3.22
