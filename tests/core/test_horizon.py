import numpy as np
import pytest

from service.core.comfort import ComfortSchedule
from service.core.horizon import HELD_LAST_VALUE, PERSISTENCE, Forecast, build_inputs
from service.sim.rc_plant import example_series

START = 1763856000  # 2025-11-23T00:00Z


def inputs(**kwargs):
    return build_inputs(START, 96, time_zone="Europe/Oslo", schedule=ComfortSchedule(), **kwargs)


def test_an_hourly_forecast_is_resampled_to_the_slots():
    hours = START + 3600 * np.arange(25, dtype=np.int64)
    forecast = Forecast(hours, np.arange(25, dtype=float), np.full(25, 100.0))
    got = inputs(forecast=forecast)
    np.testing.assert_allclose(got.t_out_c[:5], [0, 0.25, 0.5, 0.75, 1.0])
    assert got.fallbacks == ()
    assert got.ghi_wm2.tolist() == [100.0] * 96


def test_the_band_is_taken_at_the_end_of_each_slot():
    got = inputs(forecast=None, history=example_series(2.0, seed=1, start_s=START - 2 * 86400))
    # Slot 23 runs 06:45–07:00 local (05:45–06:00 UTC): the day band applies at its end.
    assert got.t_low_c[22] == 16.0
    assert got.t_low_c[23] == 20.0


def test_without_forecast_the_last_day_persists_and_is_flagged():
    history = example_series(2.0, seed=1, start_s=START - 2 * 86400)
    got = inputs(history=history)
    assert got.fallbacks == (PERSISTENCE,)
    np.testing.assert_array_equal(got.t_out_c, history.t_out_c[-96:])
    np.testing.assert_array_equal(got.ghi_wm2, history.ghi_wm2[-96:])


def test_a_short_forecast_is_completed_by_persistence():
    history = example_series(2.0, seed=1, start_s=START - 2 * 86400)
    half = START + 900 * np.arange(48, dtype=np.int64)
    got = inputs(forecast=Forecast(half, np.full(48, -5.0), np.zeros(48)), history=history)
    assert got.fallbacks == (PERSISTENCE,)
    assert got.t_out_c[:48].tolist() == [-5.0] * 48
    np.testing.assert_array_equal(got.t_out_c[48:], history.t_out_c[-48:])


def test_with_nothing_to_go_on_the_last_value_is_held():
    got = inputs(forecast=Forecast(np.array([START - 900]), np.array([3.0]), np.array([0.0])))
    assert got.fallbacks == (PERSISTENCE, HELD_LAST_VALUE)
    assert got.t_out_c.tolist() == [3.0] * 96


def test_gains_come_from_the_forecast_when_it_has_them():
    slots = START + 900 * np.arange(96, dtype=np.int64)
    forecast = Forecast(slots, np.zeros(96), np.zeros(96), q_int_w=np.full(96, 123.0))
    assert inputs(forecast=forecast).q_int_w.tolist() == [123.0] * 96
    profile = inputs(forecast=Forecast(slots, np.zeros(96), np.zeros(96))).q_int_w
    assert set(profile) == {240.0, 840.0}


def test_bad_forecasts_are_refused():
    with pytest.raises(ValueError, match="times must increase"):
        Forecast(np.array([2, 1]), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="must be finite"):
        Forecast(np.array([1, 2]), np.array([0.0, np.nan]), np.zeros(2))
