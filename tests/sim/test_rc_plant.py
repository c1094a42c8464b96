import numpy as np
import pytest

from service.core.gains import GainsProfile
from service.sim.rc_plant import EXAMPLE_HOUSE, Change, RCPlant, example_series
from service.sim.weather import synthetic_weather


def test_a_noiseless_plant_is_the_model():
    time_s = 1763856000 + 900 * np.arange(200, dtype=np.int64)
    rng = np.random.default_rng(0)
    weather = synthetic_weather(time_s, rng)
    gains = GainsProfile().q_int_w(time_s, "Europe/Oslo")
    plant = RCPlant(EXAMPLE_HOUSE, weather, gains, rng, disturbance_kw=(0, 0), measurement_std_c=0)
    power = np.where(np.arange(199) % 8 < 4, 2000.0, 0.0)
    u = np.column_stack(
        [weather.t_out_c[:199], power / 1000, gains[:199] / 1000, weather.ghi_wm2[:199]]
    )
    expected = EXAMPLE_HOUSE.discretise().simulate(np.array([20.0, 15.0]), u)
    for k in range(199):
        assert plant.measure().t_in_c == pytest.approx(expected[k, 0], abs=1e-9)
        plant.apply(power[k])


def test_a_plant_follows_its_schedule_of_changes():
    time_s = 1763856000 + 900 * np.arange(10, dtype=np.int64)
    rng = np.random.default_rng(0)
    weather = synthetic_weather(time_s, rng)
    sunny = EXAMPLE_HOUSE.with_values(Ai=9.0)
    plant = RCPlant(
        EXAMPLE_HOUSE, weather, np.zeros(10), rng, changes=[Change(int(time_s[5]), sunny)]
    )
    for _ in range(5):
        plant.apply(0.0)
    assert plant.params == EXAMPLE_HOUSE
    plant.apply(0.0)
    assert plant.params == sunny


def test_example_data_is_seeded_and_stays_in_a_livable_range():
    a, b = example_series(7.0, seed=3), example_series(7.0, seed=3)
    np.testing.assert_array_equal(a.t_in_c, b.t_in_c)
    assert 15.0 < a.t_in_c.min() and a.t_in_c.max() < 27.0
    assert set(np.unique(a.q_heat_w)) == {0.0, 1600.0}
    assert a.ghi_wm2.max() > 50 and a.ghi_wm2.min() == 0.0
