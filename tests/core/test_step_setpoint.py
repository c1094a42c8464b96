"""Setpoint command mode through the control step: the decision carries a setpoint, no power."""

from dataclasses import replace

import numpy as np
import pytest

from service.core.mpc import FAILED, INACCURATE, OPTIMAL, SAFE_COMMAND, TIME_LIMIT
from service.core.readings import SENSOR_LIMIT
from service.core.step import (
    SETPOINT_LEAD_SLOTS,
    HouseState,
    StepRules,
    control_step,
    plan_setpoint_c,
    safe_setpoint_c,
)
from tests.support.horizons import START, inputs_at
from tests.support.steps import run


def test_in_setpoint_mode_the_decision_is_the_plans_indoor_target_and_no_power(version):
    power_state, power = run(version, StepRules(), [20.4, 20.3, 20.2])
    state, setpoint = run(version, StepRules(command="setpoint"), [20.4, 20.3, 20.2])
    for p, s in zip(power, setpoint, strict=True):
        assert s.command_w is None and p.setpoint_c is None
        assert s.plan is not None and p.plan is not None
        np.testing.assert_allclose(s.plan.q_heat_w, p.plan.q_heat_w, atol=1e-3)  # the same plan
        expected = float(s.plan.t_in_c[SETPOINT_LEAD_SLOTS])
        low, high = float(s.plan.t_low_c[0]), float(s.plan.t_up_c[0])
        assert s.setpoint_c == pytest.approx(min(max(expected, low), high))
        assert low <= s.setpoint_c <= high
    # The state assumes the plan's power, as in power mode, until applied() knows better.
    assert state.x_pred == pytest.approx(power_state.x_pred)


def test_the_setpoint_asks_for_the_band_when_the_plan_cannot_reach_it(version):
    state = HouseState(x_pred=(12.0, 8.0))
    inputs = inputs_at(START + 7 * 3600, t_out_c=-10.0)  # 08:00 in Oslo: the day's band
    _, decision = control_step(state, 12.0, inputs, version, StepRules(command="setpoint"))
    assert decision.plan is not None and decision.plan.t_in_c[0] < 20.0
    assert decision.setpoint_c == 20.0 and decision.command_w is None
    assert plan_setpoint_c(decision.plan, lead_slots=1000) == pytest.approx(
        min(max(float(decision.plan.t_in_c[-1]), 20.0), 24.0)
    )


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
        t_in_c = plan.t_in_c if self.finite else np.full_like(plan.t_in_c, np.nan)
        return replace(plan, status=self.status, t_in_c=t_in_c)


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
        assert plan_setpoint_c(decision.plan) is None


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
