"""The in-process loop with a device that takes setpoints, and with the peak term."""

import numpy as np
import pytest

from service.core.adaptation import AdaptationSettings
from service.core.closed_loop import LoopSettings, run_closed_loop
from service.core.local_control import PIController, setpoint_follower
from service.core.prices import peak_hour_kw
from service.sim.rc_plant import EXAMPLE_HOUSE, drifting_example_plant

START = 1761955200  # 2025-11-01T00:00Z
DAYS = 4
WARMUP = 48  # slots: the 12 h under the PI thermostat


def run(**options):
    plant = drifting_example_plant(START, DAYS, drift_after_days=DAYS + 1)
    settings = LoopSettings(days=DAYS, adaptation=AdaptationSettings(strategy="lti"), **options)
    return run_closed_loop(plant, EXAMPLE_HOUSE, settings)


@pytest.fixture(scope="module")
def loops():
    return {
        "power": run(),
        "setpoint": run(command="setpoint"),
        "peak": run(peak_weight_per_kw=3.0),
    }


def test_every_step_of_every_mode_solves_to_optimal(loops):
    for result in loops.values():
        assert result.kpis()["not_optimal_steps"] == 0
        assert result.kpis()["mpc_steps"] == DAYS * 96 - WARMUP


def test_in_setpoint_mode_the_thermostat_follows_the_setpoints_chosen_for_the_plan(loops):
    result = loops["setpoint"]
    assert loops["power"].setpoint_c is None
    setpoint = result.setpoint_c
    assert setpoint is not None and result.device_w is not None
    assert result.device_gains is not None
    assert np.isfinite(setpoint).all()  # the warm-up's too: the device heard them
    assert np.all((setpoint >= 5.0) & (setpoint <= 28.0))  # the device's range
    # The power applied is the device's PI on each slot's reading, following the plan's
    # setpoints from the first (as the gateway's does, while the warm-up's PI heats).
    warmup, pi, integral, following = PIController(), setpoint_follower(3220.0), 0.0, 0.0
    for k in range(DAYS * 96):
        followed, following = pi.step(following, result.t_in_c[k], setpoint[k], 0.25)
        if k < WARMUP:
            power, integral = warmup.step(integral, result.t_in_c[k], result.t_low_c[k], 0.25)
        else:
            power = followed
        assert result.q_heat_w[k] == pytest.approx(power)
    # Learned from the slots it followed: the PI's own gains, the prior's only at first.
    assert result.device_gains[WARMUP, 2] == 0  # no pair yet: the prior
    kp, ki, pairs = result.device_gains[-1]
    assert kp == pytest.approx(1500.0, rel=0.01) and ki == pytest.approx(300.0, rel=0.05)
    assert pairs > 100
    # Once learned, each slot draws what its setpoint was expected to (the plan's power).
    late = slice(WARMUP + 96, None)
    np.testing.assert_allclose(result.q_heat_w[late], result.device_w[late], atol=0.01 * 3220)


def test_the_learned_setpoint_device_keeps_power_modes_comfort_and_energy(loops):
    power, setpoint = loops["power"].kpis(), loops["setpoint"].kpis()
    # Measured: 72.60 kWh and 10.73 Kh against power mode's 72.60 kWh and 10.75 Kh (the
    # plan's morning warm-up lagged by the earlier rule cost +11.6 % energy here).
    assert setpoint["energy_kwh"] == pytest.approx(power["energy_kwh"], rel=0.01)
    assert setpoint["discomfort_kh"] <= power["discomfort_kh"] + 0.2
    assert setpoint["device_power_miss_w_mean"] < 0.01 * 3220


def test_the_peak_term_lowers_the_runs_peak_for_a_little_energy(loops):
    power, peak = loops["power"], loops["peak"]
    after = slice(WARMUP, None)
    peak_power = peak_hour_kw(power.time_s[after], power.q_heat_w[after])
    peak_peak = peak_hour_kw(peak.time_s[after], peak.q_heat_w[after])
    assert peak_peak < 0.75 * peak_power  # measured: 1.95 kW against 3.22 kW
    energy = power.kpis()["energy_kwh"], peak.kpis()["energy_kwh"]
    assert energy[0] < energy[1] < 1.08 * energy[0]  # measured: +3.3 %
    assert peak.kpis()["discomfort_kh"] <= power.kpis()["discomfort_kh"] + 0.5
