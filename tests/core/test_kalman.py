import math

import numpy as np
import pytest

from service.core.kalman import correct, filter_series, filtered_states, kalman_step, predict
from service.core.model import (
    DEFAULT_MEASUREMENT_STD_C,
    Params3R2C,
    discretise_batch,
    process_noise_cov,
    steady_state_gain,
    steady_state_gain_batch,
)
from service.sim.rc_plant import EXAMPLE_HOUSE, example_series


@pytest.mark.parametrize(("a", "q", "r"), [(0.9, 0.1, 1.0), (0.99, 0.01, 0.04), (0.5, 2.0, 0.5)])
def test_scalar_gain_is_the_closed_form_riccati_solution(a, q, r):
    # P = a²P − a²P²/(P + r) + q  ⇔  P² + ((1 − a²) r − q) P − q r = 0
    b = (1 - a * a) * r - q
    p = (-b + math.sqrt(b * b + 4 * q * r)) / 2
    k = steady_state_gain(np.array([[a]]), np.array([1.0]), np.array([[q]]), r)
    assert k[0] == pytest.approx(a * p / (p + r), rel=1e-10)


def test_derived_gain_is_the_steady_state_of_the_default_noise_model():
    model = EXAMPLE_HOUSE.discretise()
    q = process_noise_cov(EXAMPLE_HOUSE)
    np.testing.assert_allclose(np.sqrt(np.diag(q)), [0.3 * 0.25 / 1.5, 0.3 * 0.25 / 12.0])
    k = steady_state_gain(model.F, np.array([1.0, 0.0]), q, DEFAULT_MEASUREMENT_STD_C**2)
    np.testing.assert_allclose(EXAMPLE_HOUSE.gain, k, rtol=1e-12)
    # A steady state: iterating the Riccati recursion from it stays put.
    P = np.eye(2)
    for _ in range(5000):
        S = P[0, 0] + DEFAULT_MEASUREMENT_STD_C**2
        K = model.F @ P[:, 0] / S
        P = model.F @ P @ model.F.T - np.outer(K, K) * S + q
    np.testing.assert_allclose(K, k, rtol=1e-8)


def test_batch_gains_solve_the_same_riccati_equation():
    rng = np.random.default_rng(0)
    thetas = EXAMPLE_HOUSE.vector() * np.exp(rng.normal(0.0, 0.5, (25, 7)))
    F, _ = discretise_batch(thetas, 0.25)
    Q = np.zeros((25, 2, 2))
    Q[:, 0, 0] = 10 ** rng.uniform(-3, 2, 25)
    Q[:, 1, 1] = 10 ** rng.uniform(-6, 1, 25)
    K = steady_state_gain_batch(F, Q)
    for p in range(25):
        np.testing.assert_allclose(
            K[p], steady_state_gain(F[p], np.array([1.0, 0.0]), Q[p], 1.0), rtol=1e-9, atol=1e-13
        )


def step_by_step(model, x0, y, u):
    x, xs, es = np.asarray(x0, dtype=float), [np.asarray(x0, dtype=float)], []
    for k in range(y.shape[0]):
        x, e = kalman_step(x, y[k], u[k], model)
        xs.append(x)
        es.append(e)
    return np.array(xs), np.array(es)


def test_the_series_filter_equals_the_step_by_step_predictor_with_gaps():
    series = example_series(4.0, seed=3)
    y = series.y.copy()
    y[10:30] = np.nan  # a 5-hour sensor outage
    y[0] = np.nan  # and no first reading
    y[-1] = np.nan
    model = EXAMPLE_HOUSE.discretise()
    x0 = np.array([20.0, 14.0])
    result = filter_series(model, x0, y, series.u)
    xs, es = step_by_step(model, x0, y, series.u)
    np.testing.assert_allclose(result.x_pred, xs, rtol=1e-11, atol=1e-10)
    np.testing.assert_allclose(result.innovations, es, atol=1e-10)
    assert np.isnan(result.innovations[10:30]).all()


def test_a_gap_is_open_loop_prediction():
    series = example_series(2.0, seed=4)
    y = series.y.copy()
    y[50:70] = np.nan
    model = EXAMPLE_HOUSE.discretise()
    result = filter_series(model, np.array([20.0, 14.0]), y, series.u)
    open_loop = model.simulate(result.x_pred[50], series.u[50:70])
    np.testing.assert_allclose(result.x_pred[50:71], open_loop, rtol=1e-12)


def test_correct_then_predict_is_the_innovation_form():
    model = EXAMPLE_HOUSE.discretise()
    x = np.array([20.5, 15.0])
    u = np.array([-3.0, 1.2, 0.5, 80.0])
    x_filt, e = correct(x, 21.0, model)
    assert e == pytest.approx(0.5)
    np.testing.assert_allclose(
        predict(x_filt, u, model), model.F @ x + model.G @ u + model.K * e, rtol=1e-12
    )
    unchanged, e_missing = correct(x, float("nan"), model)
    np.testing.assert_array_equal(unchanged, x)
    assert math.isnan(e_missing)


def test_filtered_states_take_each_innovation_in():
    series = example_series(2.0, seed=5)
    model = EXAMPLE_HOUSE.discretise()
    result = filter_series(model, np.array([20.0, 14.0]), series.y, series.u)
    filtered = filtered_states(model, result)
    for k in (0, 5, 100):
        expected, _ = correct(result.x_pred[k], series.y[k], model)
        np.testing.assert_allclose(filtered[k], expected, rtol=1e-12)


def test_the_predictor_tracks_the_true_state():
    series = example_series(7.0, seed=6)
    result = filter_series(EXAMPLE_HOUSE.discretise(), np.array([20.0, 10.0]), series.y, series.u)
    rmse = np.sqrt(np.mean(result.innovations[96:] ** 2))
    # Sensor noise (0.1 K) and the unmeasured gains bound it from below.
    assert 0.1 < rmse < 0.15


def test_filter_checks_its_inputs():
    model = Params3R2C(
        Ci=1.0, Ce=10.0, UAie=0.4, UAea=0.05, UAinf=0.02, Ai=2.0, Ae=1.0
    ).discretise()
    with pytest.raises(ValueError, match="y must be"):
        filter_series(model, np.zeros(2), np.zeros(5), np.zeros((4, 4)))
