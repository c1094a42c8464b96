from dataclasses import replace

import numpy as np
import pytest

from service.core.adaptation import (
    AdaptationSettings,
    Monitor,
    StepRecord,
    heat_problem,
    heat_response_k,
    judge,
    reidentify,
    wants_update,
)
from service.core.comfort import ComfortSchedule
from service.core.horizon import Forecast, build_inputs
from service.core.identify import bound_problems, identify
from service.core.kalman import correct, predict
from service.core.mpc import MPC
from service.core.series import SLOT_S
from service.core.step import (
    DEFAULT_TI_C,
    HouseState,
    ModelVersion,
    StepRules,
    applied,
    at_rest,
    control_step,
)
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


def test_a_refit_is_fitted_on_the_error_it_is_judged_on_and_never_loses_to_its_start():
    # The house's sun has changed: both objectives move Ai, but only the
    # judged one is sure to beat the active set on the fitted days' score.
    drifted = EXAMPLE_HOUSE.with_values(Ai=5.0)
    data = example_series(7.0, seed=23, params=drifted)
    judged = reidentify(AdaptationSettings(strategy="partial"), EXAMPLE_HOUSE, data, seed=0)
    one_step = reidentify(
        AdaptationSettings(strategy="partial", objective="one_step"), EXAMPLE_HOUSE, data, seed=0
    )
    fit = judged.candidate.fit
    assert fit.objective == "multi_step" and (fit.horizon_slots, fit.stride_slots) == (12, 1)
    (a_fit, _), (c_fit, _) = judged.verdict.active_scores_c, judged.verdict.candidate_scores_c
    assert c_fit < a_fit
    # Its 3-h figure is the judged score of the fitted days, and the best of the two fits'.
    assert fit.rmse_3h_c == pytest.approx(c_fit, rel=1e-9)
    assert c_fit <= one_step.verdict.candidate_scores_c[0] + 1e-12
    for settings in (AdaptationSettings(strategy="full"), AdaptationSettings(strategy="partial")):
        job = reidentify(settings, EXAMPLE_HOUSE, example_series(7.0, seed=24), seed=1)
        if job.candidate is not None and job.verdict.candidate_scores_c is not None:
            assert job.verdict.candidate_scores_c[0] <= job.verdict.active_scores_c[0] + 1e-9


def test_a_candidate_with_an_estimate_at_a_bound_gets_no_tolerance_and_is_named():
    # A dim house (Ai = 0.3 m2) whose fitted days say no sun at all: the re-fit
    # presses Ai against zero. Better on the fitted days, a little worse than the
    # truth on the held-out day: within the 10 % tolerance, but a value at a
    # bound is not an estimate, so it gets none.
    dim = EXAMPLE_HOUSE.with_values(Ai=0.3)
    data = example_series(7.0, seed=41, params=dim)
    split = 6 * 96
    candidate = identify(
        data.slice(0, split),
        objective="multi_step",
        horizon=12,
        stride=1,
        only=["Ai"],
        init=EXAMPLE_HOUSE,
        seed=0,
    )
    assert candidate.fit.at_bounds == ("Ai",) and candidate.params.Ai < 1e-6
    [problem] = bound_problems(candidate)
    assert problem.startswith("Ai = ") and problem.endswith(" m2 at the lower bound 0 m2")
    verdict = judge(dim, candidate, data, split, 12)
    (a_fit, a_held), (c_fit, c_held) = verdict.active_scores_c, verdict.candidate_scores_c
    assert c_fit < a_fit and a_held < c_held <= 1.1 * a_held
    assert not verdict.accepted
    assert verdict.reason == (
        f"rejected: worse on the held-out day ({a_held:.3f} -> {c_held:.3f} K) "
        f"with an estimate at a bound of the search ({problem})"
    )
    # The same candidate, its estimate inside the search, would have been accepted.
    inside = replace(candidate, fit=replace(candidate.fit, at_bounds=()))
    assert judge(dim, inside, data, split, 12).accepted


def test_an_estimate_at_a_bound_is_refused_unless_the_data_prove_it():
    # A house without sun (Ai = 0). From Ai = 1 the re-fit's Ai = 0 beats its
    # parent on the held-out day by 5 %: no proof (10 %), and with Ai held at the
    # parent's the fit is the parent itself, so it is refused.
    shaded = EXAMPLE_HOUSE.with_values(Ai=0.0)
    data = example_series(7.0, seed=20, params=shaded)
    near = reidentify(
        AdaptationSettings(strategy="partial"), EXAMPLE_HOUSE.with_values(Ai=1.0), data, seed=0
    )
    assert near.candidate.fit.at_bounds == ("Ai",)
    assert not near.verdict.accepted
    assert near.verdict.reason.startswith(
        "rejected: an estimate at a bound of the search (Ai = "
    ) and "not proved by the data (held-out 3-h RMSE 0.156 K for the parent, 0.148 K" in (
        near.verdict.reason
    )
    # From Ai = 4 the held-out day proves it: accepted, the proof in the reason.
    far = reidentify(
        AdaptationSettings(strategy="partial"), EXAMPLE_HOUSE.with_values(Ai=4.0), data, seed=0
    )
    assert far.verdict.accepted, far.verdict.reason
    assert "; proved by the data: an estimate at a bound (Ai = " in far.verdict.reason
    a_held, c_held = far.verdict.active_scores_c[1], far.verdict.candidate_scores_c[1]
    assert c_held <= 0.9 * a_held


def test_a_full_refit_at_a_bound_not_proved_keeps_the_parents_value_there():
    # The example house's full re-fits put Ae at zero; the data do not prove it,
    # so the candidate is the same fit with Ae held at the parent's.
    job = reidentify(
        AdaptationSettings(strategy="full"), EXAMPLE_HOUSE, example_series(7.0, seed=24), seed=1
    )
    assert job.verdict.accepted, job.verdict.reason
    assert "; Ae held at the parent's (an estimate at a bound of the search (Ae = " in (
        job.verdict.reason
    )
    assert job.candidate.params.Ae == EXAMPLE_HOUSE.Ae and job.candidate.fit.at_bounds == ()


def test_a_candidate_above_the_floor_is_refused_even_when_no_worse_than_its_parent():
    data = example_series(7.0, seed=22)
    split = 6 * 96
    honest = identify(data.slice(0, split), only=["Ai"], init=EXAMPLE_HOUSE)
    wrong = honest.params.with_values(Ai=20.0)
    assert judge(wrong, honest, data, split, 12, floor_k=1.0).accepted
    floored = judge(wrong, honest, data, split, 12, floor_k=0.1)
    c_held = floored.candidate_scores_c[1]
    assert c_held < floored.active_scores_c[1] and c_held > 0.1
    assert not floored.accepted
    assert floored.reason == (
        f"rejected: above the floor on the held-out day ({c_held:.3f} K > 0.1 K)"
    )
    assert AdaptationSettings().holdout_floor_k == 1.0


def test_a_response_to_heat_the_fitted_days_cannot_see_is_held_to_the_parents():
    data = example_series(7.0, seed=22)
    honest = identify(data.slice(0, 6 * 96), only=["Ai"], init=EXAMPLE_HOUSE)
    strong = replace(honest, params=honest.params.with_values(Ci=EXAMPLE_HOUSE.Ci / 10))
    settings = AdaptationSettings(strategy="full")
    assert heat_response_k(strong.params) > 3 * heat_response_k(EXAMPLE_HOUSE)
    # Under the PRBS the heater is seen: the fit is its own judge.
    assert heat_problem(settings, EXAMPLE_HOUSE, strong, data) is None
    unheated = replace(data, q_heat_w=np.full(len(data), 1600.0))  # on, never moving
    problem = heat_problem(settings, EXAMPLE_HOUSE, strong, unheated)
    assert problem is not None and problem.startswith("a response to heat ")
    assert problem.endswith(
        "on fitted days whose heating varied by 0 W, below the 150 W that shows the heater"
    )
    assert heat_problem(settings, EXAMPLE_HOUSE, honest, unheated) is None  # within a factor 2


def test_a_house_without_a_reading_starts_from_its_first_reading_not_a_default():
    version = ModelVersion.of(1, EXAMPLE_HOUSE, MPC(EXAMPLE_HOUSE, version=1))
    rules = StepRules()
    start = 1763856000
    state = HouseState()
    readings = [float("nan")] * 3 + [16.0, 16.1]
    decisions = []
    for k, y in enumerate(readings):
        n = 96
        slot_s = start + k * SLOT_S
        forecast = Forecast(
            time_s=slot_s + SLOT_S * np.arange(n + 1, dtype=np.int64),
            t_out_c=np.full(n + 1, -5.0),
            ghi_wm2=np.zeros(n + 1),
        )
        inputs = build_inputs(
            slot_s, n, time_zone="Europe/Oslo", schedule=ComfortSchedule(), forecast=forecast
        )
        state, decision = control_step(state, y, inputs, version, rules)
        assert decision.command_w is not None  # a plan all the same, from the default
        if k < 3:
            assert state.x_pred is None  # no estimate made of a default
            state = applied(
                state, np.array([-5.0, decision.command_w / 1000, 0.3, 0.0]), version.model
            )
            assert state.x_pred is None
        decisions.append(decision)
    assert decisions[0].x_pred[0] == DEFAULT_TI_C
    # The first reading, the envelope at rest between it and outdoors: not 20 C carried on.
    assert decisions[3].x_pred == pytest.approx(tuple(at_rest(EXAMPLE_HOUSE, 16.0, -5.0)))
    assert decisions[4].x_pred[0] < 17.0
