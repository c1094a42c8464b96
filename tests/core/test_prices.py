"""Prices as a step function, what the day-ahead market has published, and the MPC's weights."""

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from service.core.prices import (
    PriceSeries,
    energy_weights,
    horizon_prices,
    known_until_s,
    peak_hour_kw,
    run_cost,
    slot_cost,
    synthetic_day_ahead,
)

OSLO = ZoneInfo("Europe/Oslo")
START = 1764543600  # 2025-12-01T00:00+01:00


def local(*args: int) -> int:
    return int(datetime(*args, tzinfo=OSLO).timestamp())


def test_a_price_holds_until_the_next_and_the_last_for_one_spacing():
    prices = PriceSeries(np.array([0, 3600, 7200]), np.array([1.0, 2.0, -0.5]))
    at = prices.at(np.array([-900, 0, 2700, 3600, 7200, 10800 - 900, 10800]))
    np.testing.assert_array_equal(at, [np.nan, 1.0, 1.0, 2.0, -0.5, -0.5, np.nan])


@pytest.mark.parametrize(
    ("now", "until"),
    [
        (local(2025, 12, 1, 12, 45), local(2025, 12, 2, 0, 0)),
        (local(2025, 12, 1, 13, 0), local(2025, 12, 3, 0, 0)),
        (local(2025, 12, 1, 23, 45), local(2025, 12, 3, 0, 0)),
        (local(2026, 3, 28, 14, 0), local(2026, 3, 30, 0, 0)),  # across the spring change
    ],
)
def test_the_next_days_prices_are_known_from_one_in_the_afternoon(now, until):
    assert known_until_s(now, "Europe/Oslo") == until


def test_a_horizon_sees_only_the_published_prices():
    prices = synthetic_day_ahead(START, 3, "Europe/Oslo")
    now = local(2025, 12, 1, 9, 0)
    starts = now + 900 * np.arange(96, dtype=np.int64)
    seen = horizon_prices(prices, starts, known_until_s(now, "Europe/Oslo"))
    known = starts < local(2025, 12, 2, 0, 0)
    assert np.isfinite(seen[known]).all() and np.isnan(seen[~known]).all()
    np.testing.assert_array_equal(horizon_prices(prices, starts), prices.at(starts))


def test_without_prices_every_slot_weighs_one():
    np.testing.assert_array_equal(energy_weights(None, 4), np.ones(4))
    np.testing.assert_array_equal(energy_weights(np.full(4, np.nan), 4), np.ones(4))
    np.testing.assert_array_equal(energy_weights(np.full(4, 2.0), 4), np.ones(4))


def test_weights_are_prices_over_their_typical_value_and_one_where_unknown():
    weights = energy_weights(np.array([1.0, 3.0, np.nan, -2.0]), 4)
    np.testing.assert_allclose(weights, [0.5, 1.5, 1.0, -1.0])
    assert slot_cost(None, np.ones(4), 0.25) is None
    assert slot_cost(np.array([1.0, np.nan, 2.0, 4.0]), np.full(4, 1000.0), 0.25) == 1.75


def test_cost_and_peak_of_a_run():
    prices = PriceSeries(np.array([0, 3600]), np.array([1.0, 3.0]))
    time_s = 900 * np.arange(8, dtype=np.int64)
    q = np.array([4000.0, 0, 0, 0, 1000, 1000, 1000, 1000])
    assert run_cost(prices, time_s, q) == pytest.approx(1.0 * 1.0 + 3.0 * 1.0)
    assert peak_hour_kw(time_s, q) == pytest.approx(1.0)  # both hours hold 1 kWh
    q[5] = 3000.0
    assert peak_hour_kw(time_s, q) == pytest.approx(1.5)


def test_the_synthetic_series_is_day_ahead_like_and_repeats():
    prices = synthetic_day_ahead(START, 30, "Europe/Oslo")
    again = synthetic_day_ahead(START, 30, "Europe/Oslo")
    np.testing.assert_array_equal(prices.price_per_kwh, again.price_per_kwh)
    assert prices.time_s.shape == (30 * 24,)
    hour = np.array([datetime.fromtimestamp(int(t), tz=OSLO).hour for t in prices.time_s])
    p = prices.price_per_kwh
    assert p[hour == 3].mean() < p[hour == 12].mean() < p[hour == 18].mean()
    assert (p > 0).all()


@pytest.mark.parametrize(
    ("times", "values"),
    [([], []), ([0, 0], [1.0, 1.0]), ([0, 900], [1.0, np.inf]), ([0], [1.0, 2.0])],
)
def test_a_bad_price_series_is_refused(times, values):
    with pytest.raises(ValueError, match="price"):
        PriceSeries(np.array(times, dtype=np.int64), np.array(values, dtype=float))
