"""Closed-loop regression: the whole controller against a 3R2C house that drifts."""

import numpy as np
import pytest

from service.core.adaptation import AdaptationSettings
from service.core.closed_loop import LoopSettings, run_closed_loop
from service.sim.rc_plant import EXAMPLE_HOUSE, drifting_example_plant

START = 1761955200  # 2025-11-01T00:00Z
DAYS, DRIFT_DAY = 18, 8

pytestmark = pytest.mark.slow  # three 18-day loops with their re-identifications


def run(strategy: str):
    plant = drifting_example_plant(START, DAYS, drift_after_days=DRIFT_DAY)
    settings = LoopSettings(
        days=DAYS, adaptation=AdaptationSettings(strategy=strategy, error_mode="open_loop")
    )
    return run_closed_loop(plant, EXAMPLE_HOUSE, settings)


@pytest.fixture(scope="module")
def loops():
    return {strategy: run(strategy) for strategy in ("lti", "partial", "full")}


AFTER = slice((DRIFT_DAY + 2) * 96, None)  # two days after the drift, to the end


def discomfort_after(result):
    low, high, t_in = result.t_low_c[AFTER], result.t_up_c[AFTER], result.t_in_c[AFTER]
    return float(np.sum(np.maximum(low - t_in, 0) + np.maximum(t_in - high, 0)) * 0.25)


def test_every_slot_is_controlled_and_every_plan_optimal(loops):
    for result in loops.values():
        assert result.time_s.shape == (DAYS * 96,)
        assert np.all(np.diff(result.time_s) == 900)
        assert result.plan_status[:48] == ("warmup",) * 48
        assert set(result.plan_status[48:]) == {"optimal"}
        assert np.all((result.q_heat_w >= 0) & (result.q_heat_w <= 3220))


def test_lti_never_refits(loops):
    lti = loops["lti"]
    assert lti.updates == ()
    assert set(lti.version) == {0}


def test_full_adaptation_refits_and_beats_lti_after_the_drift(loops):
    lti, full = loops["lti"], loops["full"]
    accepted = [u for u in full.updates if u.accepted]
    assert accepted
    assert min(u.time_s for u in full.updates) > START + 7 * 86400  # not before 7 days
    assert np.nanmean(full.error_s[AFTER]) < 0.7 * np.nanmean(lti.error_s[AFTER])
    assert discomfort_after(full) < 0.7 * discomfort_after(lti)
    assert full.kpis()["parameter_updates"] == len(accepted)
    assert full.version[-1] == len(accepted)


def test_partial_adaptation_refits_ai_alone(loops):
    partial = loops["partial"]
    assert partial.updates
    for update in partial.updates:
        assert update.params is not None
        assert update.params.with_values(Ai=EXAMPLE_HOUSE.Ai) == EXAMPLE_HOUSE
    # Ai alone cannot explain a leakier house: the error stays above full's.
    assert np.nanmean(partial.error_s[AFTER]) > np.nanmean(loops["full"].error_s[AFTER])
