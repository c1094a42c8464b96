"""The Kalman gain of a fit: from a noise model searched through zero, inside its search, stable."""

from datetime import date

import numpy as np
import pytest

from service.core.identify import (
    GAIN,
    NOISE_SCALE,
    SEARCH_BOX,
    identify,
    noise_coordinates,
    noise_covariance,
    noise_for_gain,
    predictor_radius,
)
from service.core.model import (
    DEFAULT_MEASUREMENT_STD_C,
    discretise_batch,
    process_noise_cov,
    steady_state_gain_batch,
)
from service.emulator.plant import EnergyPlusPlant, emulate, thermostat_controller
from service.sim.rc_plant import EXAMPLE_HOUSE, example_series
from tests.support.paths import OSLO_EPW


def assert_gain_inside_and_stable(result):
    fit = result.fit
    assert fit.noise_std is not None
    assert not set(GAIN) & set(fit.at_bounds), fit.at_bounds
    for name, sigma in zip(GAIN, fit.noise_std, strict=True):
        low, high, _ = SEARCH_BOX[name]
        w = np.arcsinh(sigma / NOISE_SCALE)
        margin = 0.01 * (high - low)
        assert low + margin < w < high - margin, (name, sigma)
    assert fit.predictor_radius == pytest.approx(predictor_radius(result.params))
    assert 0.0 < fit.predictor_radius < 1.0
    assert fit.predictor_det > 0.0


def test_the_noise_coordinates_give_back_the_noise_model():
    Q = process_noise_cov(EXAMPLE_HOUSE) / DEFAULT_MEASUREMENT_STD_C**2
    w = noise_coordinates(Q)
    assert noise_covariance(w[None, :])[0] == pytest.approx(Q, rel=1e-12)
    # No noise on a node is the middle of its search, not an end of it.
    assert noise_coordinates(np.diag([0.0, 1.0]))[0] == 0.0


def test_the_gain_of_a_fit_of_the_example_house_is_inside_its_search_and_stable():
    result = identify(example_series(7.0, seed=3), seed=0)
    assert_gain_inside_and_stable(result)
    # A re-fit's seed: the noise whose gain a set has, found again from the gain alone.
    w = noise_for_gain(result.params)
    F, _ = discretise_batch(result.params.vector()[None, :], 0.25)
    K = steady_state_gain_batch(F, noise_covariance(w[None, :]))[0]
    assert K == pytest.approx(result.params.gain, abs=1e-6)


@pytest.mark.slow
def test_the_gain_of_a_fit_of_the_emulated_house_is_inside_its_search_and_stable(tmp_path):
    # A winter fortnight under the local thermostat: the data the paper's FullWinter fit
    # pressed against the lower end of q_Ti's search, every time.
    plant = EnergyPlusPlant(OSLO_EPW, date(2025, 12, 1), date(2025, 12, 14), folder=tmp_path)
    try:
        data = emulate(plant, thermostat_controller_for(plant.start_s, plant.spec.q_max_w))
    finally:
        plant.close()
    result = identify(data, seed=0)
    assert_gain_inside_and_stable(result)
    assert result.fit.rmse_one_step_c < 0.15


def thermostat_controller_for(start_s, q_max_w):
    from service.core.comfort import ComfortSchedule

    return thermostat_controller(
        ComfortSchedule(), "Europe/Oslo", q_max_w=q_max_w, pi_hours=12, start_s=start_s
    )
