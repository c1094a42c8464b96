import numpy as np
import pytest

from service.core.adaptation import (
    AdaptationSettings,
    Monitor,
    StepRecord,
    judge,
    reidentify,
    wants_update,
)
from service.core.identify import identify
from service.core.kalman import correct, predict
from service.sim.rc_plant import EXAMPLE_HOUSE, example_series


def run_monitor(series, params, window=12):
    """Feed a series through the predictor and the monitor, as a control loop does."""
    model = params.discretise()
    monitor, x = Monitor(), np.array([series.y[0], 15.0])
    history = []
    for k in range(len(series)):
        x_filt, _ = correct(x, series.y[k], model)
        u = series.u[k]
        monitor = monitor.push(StepRecord(series.y[k], tuple(x_filt), tuple(u)), window)
        history.append((series.y[k], x_filt, u))
        x = predict(x_filt, u, model)
    return monitor, history, model


def test_error_s_one_step_sums_the_innovations_of_the_window():
    series = example_series(2.0, seed=1)
    monitor, history, model = run_monitor(series, EXAMPLE_HOUSE)
    expected = 0.0
    for k in range(len(history) - 12, len(history)):
        y = history[k][0]
        x_pred = model.F @ history[k - 1][1] + model.G @ history[k - 1][2]
        expected += abs(y - x_pred[0])
    assert monitor.error_s(model, "one_step", 12) == pytest.approx(expected, rel=1e-12)


def test_error_s_open_loop_runs_the_model_from_12_steps_back():
    series = example_series(2.0, seed=1)
    monitor, history, model = run_monitor(series, EXAMPLE_HOUSE)
    x = history[-13][1]
    expected = 0.0
    for k in range(len(history) - 12, len(history)):
        x = model.F @ x + model.G @ history[k - 1][2]
        expected += abs(history[k][0] - x[0])
    assert monitor.error_s(model, "open_loop", 12) == pytest.approx(expected, rel=1e-12)
    # Open loop accumulates: it is never smaller on a good model's noisy data.
    assert expected > monitor.error_s(model, "one_step", 12)


def test_error_s_waits_for_a_full_window_and_skips_missing_samples():
    model = EXAMPLE_HOUSE.discretise()
    record = StepRecord(20.0, (20.0, 15.0), (0.0, 1.0, 0.3, 0.0))
    monitor = Monitor()
    for _ in range(12):
        monitor = monitor.push(record, 12)
    assert monitor.error_s(model, "one_step", 12) is None
    monitor = monitor.push(StepRecord(float("nan"), (20.0, 15.0), record.u), 12)
    with_gap = monitor.error_s(model, "one_step", 12)
    assert with_gap is not None and np.isfinite(with_gap)
    assert len(monitor.records) == 13


@pytest.mark.parametrize(
    ("strategy", "error_s", "history", "running", "wanted"),
    [
        ("lti", 50.0, 2000, False, False),  # LTI never re-fits
        ("full", 5.1, 2000, False, True),
        ("full", 5.0, 2000, False, False),  # above the threshold, not at it
        ("partial", 9.0, 7 * 96 - 1, False, False),  # not before 7 days
        ("partial", 9.0, 7 * 96, False, True),
        ("full", 9.0, 2000, True, False),  # one job at a time
        ("full", None, 2000, False, False),  # window not full
    ],
)
def test_the_rule_of_algorithms_1_and_2(strategy, error_s, history, running, wanted):
    settings = AdaptationSettings(strategy=strategy)
    assert wants_update(settings, error_s, history, running) is wanted


def test_a_refit_of_a_drifted_house_is_accepted_and_partial_moves_ai_alone():
    drifted = EXAMPLE_HOUSE.with_values(Ai=7.0)
    data = example_series(7.0, seed=22, params=drifted)
    job = reidentify(AdaptationSettings(strategy="partial"), EXAMPLE_HOUSE, data, seed=0)
    assert job.verdict.accepted, job.verdict.reason
    assert job.verdict.reason.startswith("accepted: 3-h RMSE")
    params = job.candidate.params
    assert params.Ai == pytest.approx(7.0, rel=0.2)
    assert params.with_values(Ai=EXAMPLE_HOUSE.Ai) == EXAMPLE_HOUSE
    assert job.training_end_s - job.training_start_s == 7 * 86400


def test_a_candidate_that_predicts_worse_is_rejected_with_the_reason():
    data = example_series(7.0, seed=22)
    split = 6 * 96
    honest = identify(data.slice(0, split), only=["Ai"], init=EXAMPLE_HOUSE)
    wrong = honest.params.with_values(Ai=20.0)
    worse = type(honest)(params=wrong, fit=honest.fit)
    verdict = judge(EXAMPLE_HOUSE, worse, data, split, 12)
    assert not verdict.accepted
    assert "rejected: not better on the fitted days" in verdict.reason
    assert "worse on the held-out day" in verdict.reason
    assert verdict.candidate_scores_c[1] > verdict.active_scores_c[1]
    flipped = judge(wrong, honest, data, split, 12)
    assert flipped.accepted
    # Demanding a large gain on the held-out day (a negative tolerance) blocks it.
    strict = judge(wrong, honest, data, split, 12, tolerance=-0.99)
    assert not strict.accepted and "worse on the held-out day" in strict.reason


def test_settings_are_checked():
    with pytest.raises(ValueError, match="strategy"):
        AdaptationSettings(strategy="sometimes")
    with pytest.raises(ValueError, match="holdout_days"):
        AdaptationSettings(holdout_days=7.0)
