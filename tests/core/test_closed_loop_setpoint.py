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


def test_in_setpoint_mode_the_thermostat_follows_the_plans_targets(loops):
    result = loops["setpoint"]
    assert loops["power"].setpoint_c is None
    setpoint = result.setpoint_c
    assert np.isfinite(setpoint).all()  # the warm-up's too: the device heard them
    # Within the band at the slot's end (the band the loop records is at slot starts).
    mpc = slice(WARMUP, -1)
    assert np.all(setpoint[mpc] >= result.t_low_c[WARMUP + 1 :] - 1e-9)
    assert np.all(setpoint[mpc] <= result.t_up_c[WARMUP + 1 :] + 1e-9)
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
    colder = result.t_in_c[WARMUP:] < setpoint[WARMUP:] - 0.5
    assert np.all(result.q_heat_w[WARMUP:][colder] > 0.0)  # below its target, it heats


def test_setpoint_mode_costs_some_energy_and_keeps_comfort(loops):
    power, setpoint = loops["power"].kpis(), loops["setpoint"].kpis()
    # Measured: +11.6 % energy, -2.9 Kh on this house (a PI thermostat overshoots the
    # least-energy plan's trajectory; it also recovers faster from the model's cold errors).
    assert power["energy_kwh"] < setpoint["energy_kwh"] < 1.25 * power["energy_kwh"]
    assert setpoint["discomfort_kh"] <= power["discomfort_kh"] + 1.0


def test_the_peak_term_lowers_the_runs_peak_for_a_little_energy(loops):
    power, peak = loops["power"], loops["peak"]
    after = slice(WARMUP, None)
    peak_power = peak_hour_kw(power.time_s[after], power.q_heat_w[after])
    peak_peak = peak_hour_kw(peak.time_s[after], peak.q_heat_w[after])
    assert peak_peak < 0.75 * peak_power  # measured: 1.95 kW against 3.22 kW
    energy = power.kpis()["energy_kwh"], peak.kpis()["energy_kwh"]
    assert energy[0] < energy[1] < 1.08 * energy[0]  # measured: +3.3 %
    assert peak.kpis()["discomfort_kh"] <= power.kpis()["discomfort_kh"] + 0.5
