"""The heat source: COP and limit from a datasheet, and the COP's scale learned from a meter."""

import numpy as np
import pytest

from service.core.heat_source import (
    COP_SCALE_BOUNDS,
    PRIOR_POINTS,
    RESISTANCE,
    HeatSource,
    HeatSourceError,
    cost_weights,
    fit_cop_scale,
    heat_pump_prior,
    refined,
)

PUMP = HeatSource(kind="heat_pump", t_out_c=(-7.0, 7.0), cop=(2.0, 4.0), q_max_kw=(4.0, 6.0))


def test_resistance_is_cop_one_at_the_radiators_limit():
    ta = np.array([-20.0, 0.0, 15.0])
    np.testing.assert_array_equal(RESISTANCE.cop_at(ta), 1.0)
    np.testing.assert_array_equal(RESISTANCE.limit_w(ta, 3220.0), 3220.0)
    np.testing.assert_array_equal(RESISTANCE.electric_w([1000.0, 0.0, 2.0], ta), [1000.0, 0, 2])


def test_a_pump_interpolates_between_its_points_and_holds_beyond_them():
    ta = np.array([-20.0, -7.0, 0.0, 7.0, 20.0])
    np.testing.assert_allclose(PUMP.cop_at(ta), [2.0, 2.0, 3.0, 4.0, 4.0])
    np.testing.assert_allclose(PUMP.limit_w(ta, 10_000.0), [4000, 4000, 5000, 6000, 6000])
    np.testing.assert_allclose(PUMP.limit_w(ta, 4500.0), [4000, 4000, 4500, 4500, 4500])
    np.testing.assert_allclose(PUMP.electric_w([3000.0], [0.0]), [1000.0])


def test_a_hotter_supply_lowers_the_cop_by_the_carnot_ratio():
    hot = HeatSource(**{**PUMP.as_dict(), "supply_c": 45.0})  # type: ignore[arg-type]
    ratio = (318.15 / 45.0) / (308.15 / 35.0)  # at 0 °C outside
    assert hot.cop_at(0.0) == pytest.approx(3.0 * ratio)
    assert 0.75 < ratio < 0.85  # some 2 % of COP per kelvin of supply


def test_the_prior_is_the_documented_datasheet_sized_at_a7():
    pump = heat_pump_prior(8.0)
    assert pump.t_out_c == tuple(p[0] for p in PRIOR_POINTS)
    assert pump.limit_w(7.0, 1e6) == pytest.approx(8000.0)
    assert pump.cop_at(2.0) == pytest.approx(3.6)
    assert np.all(np.diff(pump.cop_at(np.linspace(-20, 20, 41))) >= 0)  # milder, better


def test_cost_weights_divide_the_price_weights_by_the_cop():
    cop = np.array([2.0, 4.0])
    np.testing.assert_allclose(cost_weights(None, cop, 2), [0.5, 0.25])
    np.testing.assert_allclose(cost_weights(np.array([1.0, 3.0]), cop, 2), [0.25, 0.375])
    np.testing.assert_array_equal(cost_weights(None, None, 2), [1.0, 1.0])


@pytest.mark.parametrize(
    ("doc", "field"),
    [
        ({"kind": "boiler"}, "kind"),
        ({"kind": "heat_pump"}, "t_out_c"),
        ({"kind": "heat_pump", "t_out_c": [2, -7], "cop": [3, 2], "q_max_kw": [5, 4]}, "t_out_c"),
        ({"kind": "heat_pump", "t_out_c": [-7, 2], "cop": [3], "q_max_kw": [5, 4]}, "cop"),
        ({"kind": "heat_pump", "t_out_c": [-7], "cop": [0.5], "q_max_kw": [4]}, "cop"),
        ({"kind": "heat_pump", "t_out_c": [-7], "cop": [2], "q_max_kw": [0]}, "q_max_kw"),
        (
            {"kind": "heat_pump", "t_out_c": [-7], "cop": [2], "q_max_kw": [4], "supply_c": 90},
            "supply_c",
        ),
        ({"kind": "resistance", "cop": [2]}, "t_out_c"),
        ({"kind": "resistance", "colour": "red"}, "colour"),
        ({"kind": "heat_pump", "t_out_c": "cold"}, "t_out_c"),
    ],
)
def test_a_bad_source_is_refused_naming_the_field(doc, field):
    with pytest.raises(HeatSourceError, match=f"^{field}:"):
        HeatSource.from_dict(doc)


def test_a_source_round_trips_through_its_dict():
    assert HeatSource.from_dict(PUMP.as_dict()) == PUMP
    assert HeatSource.from_dict(None) == HeatSource.from_dict({}) == RESISTANCE


def metered(scale: float, slots: int, seed: int = 0):
    """``slots`` of a pump whose true COP is ``scale`` times the curve's, 1 % meter noise, and
    as many idle slots (no heat) the fit must leave out."""
    rng = np.random.default_rng(seed)
    ta = rng.uniform(-10.0, 10.0, 2 * slots)
    q = np.where(np.arange(2 * slots) < slots, rng.uniform(500.0, 4000.0, 2 * slots), 0.0)
    p = q / (scale * PUMP.cop_at(ta)) * (1.0 + 0.01 * rng.standard_normal(2 * slots))
    return q, p, ta


def test_the_scale_is_learned_from_the_meter():
    fit = fit_cop_scale(PUMP, *metered(0.85, 200))
    assert fit.moved and fit.slots == 200
    assert fit.scale == pytest.approx(0.85, rel=2e-3)
    assert fit.rms_rel == pytest.approx(0.01, rel=0.2)
    assert refined(PUMP, fit).cop_at(0.0) == pytest.approx(3.0 * fit.scale)


def test_with_too_few_slots_the_prior_holds_and_the_scale_is_bounded():
    few = fit_cop_scale(PUMP, *metered(0.85, 50))
    assert not few.moved and few.scale == 1.0 and few.slots == 50
    assert refined(PUMP, few) == PUMP
    assert fit_cop_scale(PUMP, *metered(0.3, 200)).scale == COP_SCALE_BOUNDS[0]
    assert fit_cop_scale(RESISTANCE, *metered(0.85, 200)).moved is False
    with pytest.raises(HeatSourceError, match="^p_elec_w:"):
        fit_cop_scale(PUMP, np.ones(3), np.ones(2), np.ones(3))
