import numpy as np
import pytest

from service.core.identify import IdentificationError, evaluate, identify
from service.sim.rc_plant import EXAMPLE_HOUSE, example_series


@pytest.fixture(scope="module")
def two_weeks():
    return example_series(14.0, seed=11)


def next_week_ratio(seed: int) -> tuple[float, object]:
    """24 h-ahead RMSE on the week after the training week, identified over true parameters.

    Both predictors run through the training week into the next one, as the
    service's would; only the second week is scored.
    """
    data = example_series(14.0, seed=seed)
    train, _ = data.split_days(7)
    result = identify(train, seed=0)
    ours = evaluate(result.params, data, te0_c=result.fit.te0_c, score_from=len(train))
    truth = evaluate(EXAMPLE_HOUSE, data, te0_c=15.0, score_from=len(train))
    return ours["rmse_24h_c"] / truth["rmse_24h_c"], result


def test_full_identification_predicts_the_next_week_as_well_as_the_truth():
    # One week cannot pin down the envelope's slow mode in every noise
    # realisation, so the claim is made of the median over five houses'
    # weeks, with no week far off.
    ratios = []
    for seed in range(1, 6):
        ratio, result = next_week_ratio(seed)
        ratios.append(ratio)
        fit = result.fit
        assert fit.objective == "one_step"
        assert fit.rmse_one_step_c < fit.rmse_24h_c < 0.5
        assert fit.pso_iterations > 0 and fit.polish_evaluations > 0
        assert 0.8 < ua_total(result.params) / ua_total(EXAMPLE_HOUSE) < 1.2
    assert np.median(ratios) <= 1.15
    assert max(ratios) < 2.0


def ua_total(p):
    """The house's total heat-loss coefficient, the figure an energy audit checks."""
    return p.UAinf + p.UAie * p.UAea / (p.UAie + p.UAea)


def test_multi_step_objective_reports_both_figures(two_weeks):
    train, valid = two_weeks.split_days(7)
    result = identify(train, objective="multi_step", seed=0)
    assert result.fit.objective == "multi_step"
    one_step = identify(train, seed=0)
    # Each objective wins on its own figure of the training data.
    assert result.fit.rmse_24h_c <= one_step.fit.rmse_24h_c + 1e-9
    assert one_step.fit.rmse_one_step_c <= result.fit.rmse_one_step_c + 1e-9
    truth = evaluate(EXAMPLE_HOUSE, valid)["rmse_24h_c"]
    assert evaluate(result.params, valid)["rmse_24h_c"] <= 2.0 * truth


def test_ai_only_recovers_a_changed_window_area_with_the_rest_held():
    sunny = EXAMPLE_HOUSE.with_values(Ai=6.0)
    data = example_series(7.0, seed=12, params=sunny)
    result = identify(data, only=["Ai"], init=EXAMPLE_HOUSE, seed=0)
    assert result.params.Ai == pytest.approx(6.0, rel=0.15)
    for name in ("Ci", "Ce", "UAie", "UAea", "UAinf", "Ae"):
        assert getattr(result.params, name) == getattr(EXAMPLE_HOUSE, name)
    assert result.params.K == EXAMPLE_HOUSE.K
    assert result.fit.estimated == ("Ai", "Te0")


def test_the_same_seed_gives_the_same_fit(two_weeks):
    train, _ = two_weeks.split_days(7)
    a = identify(train, seed=5, iterations=10)
    b = identify(train, seed=5, iterations=10)
    assert a.params == b.params


def test_identification_runs_through_missing_measurements(two_weeks):
    train, _ = two_weeks.split_days(7)
    y = train.y.copy()
    y[200:260] = np.nan  # 15 h without the indoor sensor
    holed = type(train)(
        time_s=train.time_s,
        t_in_c=y,
        t_out_c=train.t_out_c,
        ghi_wm2=train.ghi_wm2,
        q_heat_w=train.q_heat_w,
        q_int_w=train.q_int_w,
    )
    with_gap = identify(holed, seed=0)
    without = identify(train, seed=0)
    assert with_gap.fit.samples == len(train) - 60
    scores = [
        evaluate(r.params, two_weeks, te0_c=r.fit.te0_c, score_from=len(train))["rmse_24h_c"]
        for r in (with_gap, without)
    ]
    assert scores[0] <= 1.25 * scores[1]


def test_a_subset_needs_a_starting_set(two_weeks):
    train, _ = two_weeks.split_days(7)
    with pytest.raises(IdentificationError, match="only: fitting a subset needs a starting set"):
        identify(train, only=["Ai"])
    with pytest.raises(IdentificationError, match="unknown parameter.*Aj"):
        identify(train, only=["Aj"], init=EXAMPLE_HOUSE)


def test_too_little_data_is_refused(two_weeks):
    with pytest.raises(IdentificationError, match="at least 2 days"):
        identify(two_weeks.slice(0, 100))


@pytest.mark.slow
def test_a_fit_of_the_3h_open_loop_error_wins_on_it_and_reports_every_figure(two_weeks):
    train, _ = two_weeks.split_days(7)
    judged = identify(train, objective="multi_step", horizon=12, stride=1, seed=0)
    one_step = identify(train, seed=0)
    fit = judged.fit
    assert (fit.objective, fit.horizon_slots, fit.stride_slots) == ("multi_step", 12, 1)
    assert fit.rmse_3h_c <= one_step.fit.rmse_3h_c + 1e-9
    # The 24-h figure is over 96 steps whatever the objective's horizon.
    assert fit.rmse_3h_c < fit.rmse_24h_c
    assert one_step.fit.rmse_one_step_c <= fit.rmse_one_step_c + 1e-9
    with pytest.raises(IdentificationError, match="horizon and stride"):
        identify(train, objective="multi_step", horizon=0)
