"""Setpoint command mode through the control step: the decision carries a setpoint, no power,
chosen on the device's learned response so that it draws the plan's first slot."""

from dataclasses import replace

import numpy as np
import pytest

from service.core.device_response import SETPOINT_RANGE_C, DeviceTrack, prior_response
from service.core.local_control import setpoint_follower
from service.core.mpc import FAILED, INACCURATE, OPTIMAL, SAFE_COMMAND, TIME_LIMIT
from service.core.readings import SENSOR_LIMIT
from service.core.series import SLOT_S
from service.core.step import (
    HouseState,
    StepRules,
    applied,
    control_step,
    device_setpoint,
    safe_setpoint_c,
)
from tests.support.horizons import START, inputs_at
from tests.support.steps import run


def test_in_setpoint_mode_the_setpoint_draws_the_plans_power_on_the_prior(version):
    readings = [20.4, 20.3, 20.2]
    power_state, power = run(version, StepRules(), readings)
    state, setpoint = run(version, StepRules(command="setpoint"), readings)
    prior = prior_response(StepRules().q_max_w)
    for p, s, y in zip(power, setpoint, readings, strict=True):
        assert s.command_w is None and p.setpoint_c is None and s.device == prior
        assert s.plan is not None and p.plan is not None
        np.testing.assert_allclose(s.plan.q_heat_w, p.plan.q_heat_w, atol=1e-3)  # the same plan
        # A new device: the prior, no integral; the setpoint whose power is the plan's.
        assert s.setpoint_c == pytest.approx(
            prior.setpoint_c(float(s.plan.q_heat_w[0]), y, 0.0, SLOT_S / 3600)
        )
        assert s.expected_w == pytest.approx(p.plan.command_w, abs=1e-6)
    # The state assumes that power, as in power mode, until applied() knows better.
    assert state.x_pred == pytest.approx(power_state.x_pred, abs=1e-6)


def test_a_cold_house_asks_its_device_for_full_power(version):
    state = HouseState(x_pred=(12.0, 8.0))
    inputs = inputs_at(START + 7 * 3600, t_out_c=-10.0)  # 08:00 in Oslo: the day's band
    _, decision = control_step(state, 12.0, inputs, version, StepRules(command="setpoint"))
    assert decision.plan is not None and decision.plan.command_w == pytest.approx(3220.0)
    prior = prior_response(3220.0)
    assert decision.setpoint_c == pytest.approx(12.0 + 1.1 * 3220.0 / prior.gain_w_per_k(0.25))
    assert decision.expected_w == 3220.0 and decision.command_w is None
    too_cold = device_setpoint(decision.plan, 27.0, prior, DeviceTrack())
    assert too_cold is not None and too_cold[0] == SETPOINT_RANGE_C[1]  # the device's range


def test_the_step_learns_its_device_from_the_slots_it_followed(version):
    """A PI device with other gains than the prior's: the step takes in each slot's setpoint,
    reading and power, and from the first pairs its setpoints draw the plan's power."""
    device = replace(setpoint_follower(3220.0), kp_w_per_k=900.0, ki_w_per_kh=150.0)
    rules, state, integral = StepRules(command="setpoint"), HouseState(x_pred=(19.6, 15.0)), 0.0
    t_in, misses = 19.6, []
    for k in range(12):
        inputs = inputs_at(START + 7 * 3600 + k * SLOT_S, t_out_c=-2.0)
        state, decision = control_step(state, t_in, inputs, version, rules)
        assert decision.setpoint_c is not None and decision.expected_w is not None
        drawn, integral = device.step(integral, t_in, decision.setpoint_c, 0.25)
        misses.append(abs(drawn - decision.expected_w))
        u = np.array([-2.0, drawn / 1000.0, 0.3, 0.0])
        state = applied(state, u, version.model)
        t_in += 0.1 if drawn > 1500.0 else -0.05
    assert state.device.pairs >= 3
    assert decision.device is not None and decision.device.pairs == state.device.pairs
    assert decision.device.kp_w_per_k == pytest.approx(900.0, rel=0.02)
    assert misses[-1] < 0.01 * 3220.0 < misses[0]


def test_a_slot_the_device_did_not_follow_teaches_nothing(version):
    rules = StepRules(command="setpoint")
    state, _ = run(version, rules, [20.4])
    unheard = applied(state, np.array([0.0, 2.5, 0.3, 0.0]), version.model, followed=False)
    assert unheard.recent[-1].setpoint_c is None
    after, _ = control_step(unheard, 20.3, inputs_at(START + SLOT_S), version, rules)
    assert after.device == DeviceTrack()


def test_shadow_and_manual_send_no_setpoint(version):
    for mode in ("shadow", "manual"):
        _, decisions = run(version, StepRules(mode=mode, command="setpoint"), [20.4])
        assert decisions[0].setpoint_c is None and decisions[0].command_w is None


def test_silent_too_long_the_setpoint_holds_the_lower_limit_plus_half_a_kelvin(version):
    rules = StepRules(command="setpoint")
    _, decisions = run(version, rules, [float("nan")] * (rules.sensor.silent_limit_slots + 2))
    last = decisions[-1]
    assert SENSOR_LIMIT in last.flags and SAFE_COMMAND in last.flags
    assert last.setpoint_c == 16.5  # the night band's 16 °C + 0.5 K
    assert last.command_w is None


class Solved:
    """The MPC of a version, its plans' status and trajectory replaced by the test's."""

    def __init__(self, mpc, status, *, finite):
        self.mpc, self.status, self.finite = mpc, status, finite

    def solve(self, x0, inputs):
        plan = self.mpc.solve(x0, inputs)
        if self.finite:
            return replace(plan, status=self.status)
        nan = np.full_like(plan.q_heat_w, np.nan)
        return replace(plan, status=self.status, t_in_c=nan, q_heat_w=nan)


@pytest.mark.parametrize(
    ("status", "finite"), [(FAILED, False), (TIME_LIMIT, True), (OPTIMAL, False)]
)
def test_without_a_plan_to_follow_the_setpoint_is_the_safe_one_and_flagged(version, status, finite):
    failing = replace(version, mpc=Solved(version.mpc, status, finite=finite))
    _, decisions = run(failing, StepRules(command="setpoint"), [20.4, 20.3])
    for decision in decisions:
        assert decision.setpoint_c == 16.5  # the night band's 16 °C + 0.5 K, never NaN
        assert SAFE_COMMAND in decision.flags and decision.command_w is None
        assert decision.plan is not None and SAFE_COMMAND in decision.plan.fallbacks
        assert device_setpoint(decision.plan, 20.3, prior_response(3220.0), DeviceTrack()) is None


def test_an_inaccurate_plan_is_still_followed(version):
    _, followed = run(version, StepRules(command="setpoint"), [20.4])
    inaccurate = replace(version, mpc=Solved(version.mpc, INACCURATE, finite=True))
    _, decisions = run(inaccurate, StepRules(command="setpoint"), [20.4])
    assert decisions[0].setpoint_c == pytest.approx(followed[0].setpoint_c)
    assert decisions[0].setpoint_c != safe_setpoint_c(inputs_at(START))
    assert SAFE_COMMAND not in decisions[0].flags


def test_the_safe_setpoint_is_at_most_the_upper_limit():
    inputs = inputs_at(START)
    narrow = replace(inputs, t_up_c=inputs.t_low_c + 0.2)
    assert safe_setpoint_c(inputs) == float(inputs.t_low_c[0]) + 0.5
    assert safe_setpoint_c(narrow) == pytest.approx(float(inputs.t_low_c[0]) + 0.2)


def test_an_unknown_command_kind_is_refused():
    with pytest.raises(ValueError, match="command"):
        StepRules(command="percent")
