"""The back-off learned from a version's own open-loop errors, against cases with known answers."""

from dataclasses import replace

import numpy as np
import pytest

from service.core.backoff import (
    Backoff,
    BackoffSettings,
    floored,
    lead_time_errors,
    learned,
    learned_backoff,
    prior_backoff,
    with_predecessor,
)
from service.core.gains import GainsProfile
from service.core.series import SLOT_S, Series
from service.sim.rc_plant import EXAMPLE_HOUSE, EXAMPLE_START_S, RCPlant, example_series
from service.sim.weather import synthetic_weather

HORIZON = 96


def noiseless_series(days: float) -> Series:
    """The example house under a PRBS-free square wave of heating, with no noise at all."""
    n = round(days * 96)
    times = EXAMPLE_START_S + SLOT_S * np.arange(n + 1, dtype=np.int64)
    rng = np.random.default_rng(2)
    weather = synthetic_weather(times, rng)
    q_int = GainsProfile().q_int_w(times, "Europe/Oslo")
    plant = RCPlant(
        EXAMPLE_HOUSE, weather, q_int, rng, disturbance_kw=(0.0, 0.0), measurement_std_c=0.0
    )
    heat = np.where((np.arange(n) // 16) % 2 == 0, 2000.0, 0.0)
    t_in = np.empty(n)
    for k in range(n):
        t_in[k] = plant.measure().t_in_c
        plant.apply(float(heat[k]))
    return Series(
        time_s=times[:n],
        t_in_c=t_in,
        t_out_c=weather.t_out_c[:n],
        ghi_wm2=weather.ghi_wm2[:n],
        q_heat_w=heat,
        q_int_w=q_int[:n],
    )


def test_the_prior_grows_like_a_random_walk_to_its_cap():
    prior = prior_backoff(HORIZON, BackoffSettings())
    assert prior.shape == (HORIZON,)
    assert prior[0] == pytest.approx(0.05)
    assert prior[3] == pytest.approx(0.10)  # 0.05 K · √4
    assert np.all(np.diff(prior) >= 0.0)
    assert prior[-1] == pytest.approx(0.05 * np.sqrt(96))  # about 0.5 K a day ahead
    assert np.all(prior_backoff(400, BackoffSettings()) <= 0.5)


def test_without_history_the_prior_holds():
    settings = BackoffSettings()
    expected = prior_backoff(HORIZON, settings)
    np.testing.assert_array_equal(learned_backoff(EXAMPLE_HOUSE, None, HORIZON), expected)
    short = example_series(days=0.5)
    np.testing.assert_array_equal(learned_backoff(EXAMPLE_HOUSE, short, HORIZON), expected)


def test_a_model_that_is_the_house_needs_no_back_off():
    series = noiseless_series(days=4.0)
    cold, lead, target_s = lead_time_errors(EXAMPLE_HOUSE, series, HORIZON)
    assert np.isin(target_s - 900 * lead, series.time_s).all()  # each from a start in the data
    assert cold.size == (len(series) - HORIZON) * HORIZON
    assert set(np.unique(lead)) == set(range(1, HORIZON + 1))
    assert np.abs(cold).max() < 0.02  # only the estimated envelope's start is unknown
    assert learned_backoff(EXAMPLE_HOUSE, series, HORIZON).max() < 0.02


def test_a_model_that_predicts_too_warm_learns_a_back_off_that_covers_its_errors():
    series = example_series(days=7.0, seed=3)
    warm = EXAMPLE_HOUSE.with_values(UAinf=0.01, Ai=5.0)  # loses less heat, gains more sun
    true_b = learned_backoff(EXAMPLE_HOUSE, series, HORIZON)
    warm_b = learned_backoff(warm, series, HORIZON)
    assert np.all(true_b >= 0.0) and np.all(warm_b <= BackoffSettings().cap_k)
    assert warm_b[-1] > true_b[-1] + 0.2  # a day ahead, the wrong model is far too warm
    assert warm_b[-1] > warm_b[0]  # and its error grows with the lead time
    # The chance constraint: at each lead, about 95 % of the cold errors lie below b.
    cold, lead, _ = lead_time_errors(warm, series, HORIZON)
    for h in (1, 12, 48, 96):
        covered = np.mean(cold[lead == h] <= warm_b[h - 1])
        assert covered == pytest.approx(0.95, abs=0.01)


def test_the_quantile_is_a_setting():
    series = example_series(days=7.0, seed=3)
    median = learned_backoff(EXAMPLE_HOUSE, series, HORIZON, BackoffSettings(quantile=0.5))
    high = learned_backoff(EXAMPLE_HOUSE, series, HORIZON, BackoffSettings(quantile=0.99))
    assert np.all(median <= high)
    assert high.mean() > median.mean()


@pytest.mark.parametrize(
    "changes",
    [
        {"quantile": 0.3},
        {"quantile": 1.0},
        {"min_starts": 0},
        {"prior_cap_k": 3.0},
        {"clock_window": -1},
    ],
)
def test_settings_out_of_range_are_refused(changes):
    with pytest.raises(ValueError, match="must|expected"):
        BackoffSettings(**changes)


def test_an_error_that_comes_at_one_time_of_day_gets_its_own_margin():
    # The house read 0.5 K colder than it is at 07:15 UTC each day: the model's
    # predictions of that moment are too warm, from whatever start and lead.
    series = noiseless_series(days=8.0)
    dip = (series.time_s // 900) % 96 == 29  # 07:15 UTC
    series = replace(series, t_in_c=np.where(dip, series.t_in_c - 0.5, series.t_in_c))
    backoff = learned(EXAMPLE_HOUSE, series, HORIZON, BackoffSettings(clock_window=0))
    assert backoff.by_clock_k is not None
    assert backoff.by_clock_k[29] == pytest.approx(0.5, abs=0.05)
    others = np.delete(backoff.by_clock_k, 29)
    assert others.max() < 0.15
    assert backoff.by_lead_k.max() < 0.25  # pooled over the day, the dip is diluted
    start = int(series.time_s[-1]) // 86400 * 86400 + 6 * 3600  # 06:00 UTC
    horizon = backoff.for_horizon(start)
    j = 4  # the slot that ends at 07:15
    assert horizon[j] == backoff.by_clock_k[29]
    np.testing.assert_array_equal(np.delete(horizon, j) >= np.delete(backoff.by_lead_k, j), True)
    without = learned(EXAMPLE_HOUSE, series, HORIZON, BackoffSettings(by_clock=False))
    assert without.by_clock_k is None
    np.testing.assert_array_equal(without.for_horizon(start), without.by_lead_k)


def test_the_upper_limits_margin_comes_from_the_warm_errors():
    series = noiseless_series(days=8.0)
    spike = (series.time_s // 900) % 96 == 29  # the house read 0.5 K warmer at 07:15 UTC
    series = replace(series, t_in_c=np.where(spike, series.t_in_c + 0.5, series.t_in_c))
    own_slot = BackoffSettings(clock_window=0)  # the slot after a spike reads cold
    warm = learned(EXAMPLE_HOUSE, series, HORIZON, own_slot, warm=True)
    cold = learned(EXAMPLE_HOUSE, series, HORIZON, own_slot)
    assert warm.by_clock_k is not None and cold.by_clock_k is not None
    assert warm.by_clock_k[29] == pytest.approx(0.5, abs=0.05)
    assert cold.by_clock_k[29] < 0.05  # warmer than predicted is no cold room


def dipped(slot: int) -> Series:
    """The noiseless record, read 0.5 K colder at ``slot`` of each UTC day."""
    series = noiseless_series(days=8.0)
    dip = (series.time_s // 900) % 96 == slot
    return replace(series, t_in_c=np.where(dip, series.t_in_c - 0.5, series.t_in_c))


@pytest.mark.parametrize(("slot", "covered"), [(29, [28, 29, 30]), (0, [95, 0, 1])])
def test_each_time_of_day_takes_the_largest_margin_of_its_neighbours(slot, covered):
    own = learned(EXAMPLE_HOUSE, dipped(slot), HORIZON, BackoffSettings(clock_window=0))
    wide = learned(EXAMPLE_HOUSE, dipped(slot), HORIZON)  # clock_window 1
    assert own.by_clock_k is not None and wide.by_clock_k is not None
    # c[s] = max(c_q[s - 1], c_q[s], c_q[s + 1]), over midnight too.
    expected = np.max([np.roll(own.by_clock_k, shift) for shift in (-1, 0, 1)], axis=0)
    np.testing.assert_allclose(wide.by_clock_k, expected)
    assert np.all(wide.by_clock_k[covered] == pytest.approx(0.5, abs=0.05))
    assert np.delete(wide.by_clock_k, covered).max() < 0.15
    np.testing.assert_array_equal(wide.by_lead_k, own.by_lead_k)  # the lead margin is its own


def test_a_floor_raises_each_margin_to_its_own_and_no_further():
    backoff = Backoff(np.array([0.1, 0.4, 0.2]), np.r_[0.3, np.zeros(95)])
    floor = Backoff(np.array([0.2, 0.1, 0.2]), np.r_[0.0, 0.6, np.zeros(94)])
    both = floored(backoff, floor)
    np.testing.assert_array_equal(both.by_lead_k, [0.2, 0.4, 0.2])
    assert both.by_clock_k is not None
    np.testing.assert_array_equal(both.by_clock_k[:3], [0.3, 0.6, 0.0])
    assert floored(backoff, None) is backoff
    # A missing time-of-day margin is no margin: the other one holds.
    only_lead = Backoff(np.array([0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(floored(only_lead, floor).by_clock_k, floor.by_clock_k)
    np.testing.assert_array_equal(floored(backoff, only_lead).by_clock_k, backoff.by_clock_k)
    assert floored(only_lead, only_lead).by_clock_k is None
    with pytest.raises(ValueError, match="lead times"):
        floored(backoff, Backoff(np.zeros(4)))


def test_the_replaced_versions_margin_holds_while_the_history_overlaps_the_fit_days():
    settings = BackoffSettings(history_days=7.0)
    small, old = Backoff(np.full(3, 0.05)), Backoff(np.full(3, 0.3))
    fitted_until = EXAMPLE_START_S  # the end of the new version's training days

    def at(now_s, **changes):
        kwargs = {"now_s": now_s, "fitted_until_s": fitted_until, "settings": settings}
        return with_predecessor(small, old, **(kwargs | changes)).by_lead_k

    week = 7 * 86400
    np.testing.assert_array_equal(at(fitted_until), old.by_lead_k)  # all of it fit days
    np.testing.assert_array_equal(at(fitted_until + week - 900), old.by_lead_k)  # one slot
    np.testing.assert_array_equal(at(fitted_until + week), small.by_lead_k)  # only its own
    # No floor for a version not fitted to the record, without a predecessor, or when off.
    np.testing.assert_array_equal(at(fitted_until, fitted_until_s=None), small.by_lead_k)
    none = with_predecessor(
        small, None, now_s=fitted_until, fitted_until_s=fitted_until, settings=settings
    )
    assert none is small
    off = replace(settings, keep_predecessor=False)
    np.testing.assert_array_equal(at(fitted_until, settings=off), small.by_lead_k)
