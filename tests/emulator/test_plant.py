"""The EnergyPlus house against simple physical expectations (Oslo weather file)."""

from datetime import UTC, date, datetime

import numpy as np
import pytest

from service.core.comfort import ComfortSchedule
from service.emulator.eplus import LockStep
from service.emulator.house import FLOOR_AREA_M2, HouseSpec, house_idf
from service.emulator.plant import EnergyPlusPlant, emulate, thermostat_controller
from tests.support.paths import OSLO_EPW


def constant(power_w):
    return lambda _m: power_w


def test_slots_are_utc_on_the_grid_from_local_midnight(tmp_path):
    plant = EnergyPlusPlant(OSLO_EPW, date(2025, 11, 1), date(2025, 11, 2), folder=tmp_path)
    try:
        series = emulate(plant, constant(1000.0))
    finally:
        plant.close()
    assert len(series) == 192
    # Midnight in Oslo's standard time is 23:00 UTC the evening before.
    assert series.time_s[0] == int(datetime(2025, 10, 31, 23, tzinfo=UTC).timestamp())
    assert np.all(np.diff(series.time_s) == 900)
    assert np.all(series.q_heat_w == 1000.0)
    # The sensor reports in steps of 0.1 K.
    np.testing.assert_allclose(series.t_in_c * 10, np.round(series.t_in_c * 10), atol=1e-9)


def test_without_heating_the_house_cools_toward_outdoors_slowly(tmp_path):
    plant = EnergyPlusPlant(OSLO_EPW, date(2025, 12, 1), date(2025, 12, 4), folder=tmp_path)
    try:
        series = emulate(plant, constant(0.0))
    finally:
        plant.close()
    start, end = series.t_in_c[:4].mean(), series.t_in_c[-4:].mean()
    outdoor = series.t_out_c.mean()
    assert end < start - 2.0  # it cools ...
    assert end > outdoor + 5.0  # ... slowly: a passive house with internal gains
    # The drop over four days implies a time constant of days, not hours.
    tau_h = -96.0 / np.log((end - outdoor) / (start - outdoor))
    assert 50 < tau_h < 1000


def test_full_power_brings_a_cool_house_into_the_band_within_hours(tmp_path):
    idf = tmp_path / "house.idf"
    idf.write_text(house_idf(HouseSpec(), date(2025, 11, 15), date(2025, 11, 16)))
    run = LockStep(idf, OSLO_EPW, tmp_path, HouseSpec().radiator_share, warmup_setpoint_c=15.0)
    try:
        obs = run.start()
        readings = [obs.t_in_c]
        for _ in range(4 * 8):
            obs = run.advance(3220.0)
            readings.append(obs.t_in_c)
    finally:
        run.close()
    assert readings[0] < 17.0
    hours_to_20 = next(i for i, t in enumerate(readings) if t >= 20.0) / 4
    assert hours_to_20 < 6.0


def test_the_heat_balance_gives_a_passive_house_loss_coefficient(tmp_path):
    # Steady heating for a week: heat in ≈ UA (Ti − To) on average, storage aside.
    plant = EnergyPlusPlant(OSLO_EPW, date(2025, 12, 10), date(2025, 12, 16), folder=tmp_path)
    try:
        series = emulate(
            plant, thermostat_controller(ComfortSchedule(low_c=21.0, periods=()), "Europe/Oslo")
        )
    finally:
        plant.close()
    second_half = slice(len(series) // 2, None)
    heat_w = series.q_heat_w[second_half].mean() + series.q_int_w[second_half].mean()
    delta_k = (series.t_in_c - series.t_out_c)[second_half].mean()
    ua_w_per_k = heat_w / delta_k
    assert 40 < ua_w_per_k < 150
    assert series.q_int_w.max() == pytest.approx((1.95 + 1.80 + 1.50) * FLOOR_AREA_M2)
    assert series.q_int_w.min() == pytest.approx(1.50 * FLOOR_AREA_M2)


def test_the_forecast_is_what_the_engine_applies(tmp_path):
    plant = EnergyPlusPlant(OSLO_EPW, date(2025, 11, 20), date(2025, 11, 26), folder=tmp_path)
    try:
        forecast = plant.forecast(plant.start_s, 7 * 96)
        series = emulate(plant, constant(800.0))
    finally:
        plant.close()
    assert np.mean(np.abs(forecast.t_out_c - series.t_out_c)) < 0.1
    assert np.sqrt(np.mean((forecast.ghi_wm2 - series.ghi_wm2) ** 2)) < 10.0
    assert series.ghi_wm2.max() > 50.0


def test_a_bad_weather_file_is_refused_with_its_line(tmp_path):
    from service.emulator.epw import WeatherFileError, read_epw

    bad = tmp_path / "bad.epw"
    bad.write_text("not,an,epw\n")
    with pytest.raises(WeatherFileError, match="line 1"):
        read_epw(bad)


def test_forecast_errors_grow_with_the_lead_time_and_repeat(tmp_path):
    from service.emulator.plant import ForecastError

    error = ForecastError(seed=3)
    plant = EnergyPlusPlant(
        OSLO_EPW, date(2025, 11, 20), date(2025, 11, 21), folder=tmp_path, forecast_error=error
    )
    try:
        noisy = plant.forecast(plant.start_s, 96)
        again = plant.forecast(plant.start_s, 96)
        plant.forecast_error = None
        exact = plant.forecast(plant.start_s, 96)
    finally:
        plant.close()
    np.testing.assert_array_equal(noisy.t_out_c, again.t_out_c)
    gap = np.abs(noisy.t_out_c - exact.t_out_c)
    assert gap[0] == 0.0
    assert gap[:8].mean() < gap[-24:].mean()
    assert np.all(noisy.ghi_wm2 >= 0)
