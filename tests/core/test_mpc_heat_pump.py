"""The MPC with a heat pump: heat where the COP is high, the pump's limit, both formulations."""

from dataclasses import replace

import numpy as np
import pytest

from service.core.comfort import ComfortSchedule
from service.core.heat_source import heat_pump_prior
from service.core.horizon import Forecast, build_inputs
from service.core.mpc import MPC, OPTIMAL, disagreement
from service.sim.rc_plant import EXAMPLE_HOUSE
from tests.support.horizons import START, cheap_nights, horizon

PUMP = heat_pump_prior(3.22)  # the example house's radiators at A7


@pytest.fixture(scope="module")
def mpc():
    return MPC(EXAMPLE_HOUSE, version=1)


def with_pump(inputs, pump=PUMP):
    return replace(
        inputs, cop=pump.cop_at(inputs.t_out_c), q_heat_max_w=pump.limit_w(inputs.t_out_c, 3220.0)
    )


def mild_then_cold():
    """A day whose first 12 h are at +10 °C and its last 12 h at −12 °C, no sun: heat made
    in the mild half can be stored for the cold one, never the other way round."""
    times = START + 900 * np.arange(97, dtype=np.int64)
    t_out = np.where(np.arange(97) < 48, 10.0, -12.0)
    forecast = Forecast(times, t_out, np.zeros(97))
    return build_inputs(
        START, 96, time_zone="Europe/Oslo", schedule=ComfortSchedule(), forecast=forecast
    )


def test_a_pump_plans_more_of_its_heat_in_the_mild_slots_than_resistance(mpc):
    inputs = mild_then_cold()
    x0 = np.array([21.0, 17.0])
    resistance, pump = mpc.solve(x0, inputs), mpc.solve(x0, with_pump(inputs))
    assert resistance.status == OPTIMAL and pump.status == OPTIMAL
    mild = slice(0, 48)

    def mild_share(plan):
        return plan.q_heat_w[mild].sum() / plan.q_heat_w.sum()

    assert mild_share(pump) > mild_share(resistance) + 0.02
    assert pump.electricity_kwh < pump.energy_kwh / 2.0  # a COP above 2 throughout
    assert pump.electricity_kwh == pytest.approx(
        float((pump.q_heat_w / PUMP.cop_at(inputs.t_out_c)).sum()) * 0.25 / 1000
    )
    assert resistance.electricity_kwh is None and resistance.p_elec_w is None
    assert pump.as_dict()["electricity_kwh"] == pump.electricity_kwh
    assert pump.discomfort_kh <= resistance.discomfort_kh + 1e-3


def test_the_plan_keeps_the_pumps_limit_of_each_slot(mpc):
    inputs = with_pump(horizon(-12.0, seed=4))
    plan = mpc.solve(np.array([16.0, 14.0]), inputs)  # cold: the pump flat out at first
    assert plan.status == OPTIMAL
    assert np.all(plan.q_heat_w <= inputs.q_heat_max_w + 1e-6)
    assert plan.q_heat_w[0] == pytest.approx(inputs.q_heat_max_w[0], rel=1e-6)
    assert inputs.q_heat_max_w[0] < 3220.0 * 0.8


@pytest.mark.parametrize("extra", ["none", "prices", "peak"])
def test_fast_and_reference_agree_with_cop_weights(mpc, extra):
    inputs = with_pump(horizon(-3.0, seed=7))
    if extra == "prices":
        inputs = replace(inputs, price_per_kwh=cheap_nights(inputs))
    if extra == "peak":
        inputs = replace(inputs, peak_weight_per_kw=2.0)
    x0 = np.array([20.2, 16.0])
    fast, reference = mpc.solve(x0, inputs), mpc.solve(x0, inputs, via_reference=True)
    assert fast.status == OPTIMAL and reference.status == OPTIMAL
    assert disagreement(fast, reference) is None
    assert fast.electricity_kwh == pytest.approx(reference.electricity_kwh, rel=1e-3, abs=1e-3)
    # and back to resistance: the workspace's bounds are the radiators' again
    plain = horizon(-3.0, seed=7)
    again, ref = mpc.solve(x0, plain), mpc.solve(x0, plain, via_reference=True)
    assert disagreement(again, ref) is None


def test_the_reference_stays_dpp():
    reference = MPC(EXAMPLE_HOUSE, version=1).shape.reference()
    assert reference.problem.is_dcp(dpp=True)
    assert reference.q_max_kw.shape == (96,)


def test_the_closed_loop_with_a_pump_uses_less_electricity_than_its_heat_within_the_limit():
    from service.core.adaptation import AdaptationSettings
    from service.core.closed_loop import LoopSettings, run_closed_loop
    from service.sim.rc_plant import drifting_example_plant

    start, days = 1764547200, 2  # 2025-12-01T00:00Z
    results = {}
    for name, source in (("resistance", None), ("pump", PUMP)):
        plant = drifting_example_plant(start, days, drift_after_days=days + 1)
        options = {} if source is None else {"heat_source": source}
        settings = LoopSettings(
            days=days, adaptation=AdaptationSettings(strategy="lti"), warmup_h=6.0, **options
        )
        results[name] = run_closed_loop(plant, EXAMPLE_HOUSE, settings)
    resistance, pump = results["resistance"], results["pump"]
    kpis = pump.kpis()
    assert kpis["not_optimal_steps"] == 0
    assert resistance.p_elec_w is None
    assert resistance.kpis()["electricity_kwh"] == resistance.kpis()["energy_kwh"]
    limit = PUMP.limit_w(pump.t_out_c, 3220.0)
    assert np.all(pump.q_heat_w <= limit + 1e-6)  # the warm-up's thermostat too
    np.testing.assert_allclose(pump.p_elec_w, pump.q_heat_w / PUMP.cop_at(pump.t_out_c))
    assert kpis["electricity_kwh"] < kpis["energy_kwh"] / 2.0
    assert kpis["electricity_kwh"] < 0.6 * resistance.kpis()["electricity_kwh"]
