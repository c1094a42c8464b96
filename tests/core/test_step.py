"""The control step's rules, one at a time, on the example house (no service, no loop)."""

from dataclasses import replace

import numpy as np
import pytest

from service.core.adaptation import AdaptationSettings, Monitor, StepRecord
from service.core.kalman import correct, predict
from service.core.mpc import SAFE_COMMAND, fallback_power_w
from service.core.readings import MISSING, OK, SENSOR_LIMIT, SPIKE
from service.core.series import SLOT_S
from service.core.step import (
    NO_MEASUREMENT,
    HouseState,
    StepRules,
    applied,
    at_rest,
    carried,
    control_step,
    restart_window,
)
from service.sim.rc_plant import EXAMPLE_HOUSE, example_series
from tests.support.horizons import START, inputs_at
from tests.support.steps import run

WEEK = 7 * 96


def test_a_believed_reading_corrects_the_state_and_a_missing_one_runs_open_loop(version):
    rules = StepRules()
    state = HouseState(x_pred=(20.5, 15.0))
    _, seen = control_step(state, 20.9, inputs_at(START), version, rules)
    x_filt, e = correct(np.array([20.5, 15.0]), 20.9, version.model)
    assert seen.verdict == OK and seen.reading_c == 20.9
    assert seen.x_filt == pytest.approx(tuple(x_filt)) and seen.innovation_c == pytest.approx(e)
    assert seen.status == "optimal" and NO_MEASUREMENT not in seen.flags
    assert seen.command_w == seen.plan.command_w and seen.version == 3

    _, blind = control_step(state, float("nan"), inputs_at(START), version, rules)
    assert blind.verdict == MISSING and np.isnan(blind.reading_c)
    assert blind.x_filt == blind.x_pred == (20.5, 15.0)
    assert NO_MEASUREMENT in blind.flags and NO_MEASUREMENT in blind.plan.fallbacks


def test_the_state_returned_assumes_the_plan_and_applied_replaces_it(version):
    state, [decision] = run(version, StepRules(), [20.9])
    inputs = inputs_at(START)
    d = inputs.disturbances()[0]
    assumed = np.array([d[0], decision.command_w / 1000, d[1], d[2]])
    assert state.x_pred == pytest.approx(
        tuple(predict(np.array(decision.x_filt), assumed, version.model))
    )
    u = np.array([-3.0, 1.5, 0.2, 50.0])
    after = applied(state, u, version.model)
    assert after.x_pred == pytest.approx(
        tuple(predict(np.array(decision.x_filt), u, version.model))
    )
    assert after.recent[-1].u == tuple(u) and after.recent[-1].verdict == OK


def test_a_house_without_an_estimate_starts_from_its_first_reading(version):
    _, [decision] = run(version, StepRules(), [18.2], state=HouseState())
    assert decision.x_pred == pytest.approx(tuple(at_rest(EXAMPLE_HOUSE, 18.2, 0.0)))


def test_too_long_without_a_believed_reading_commands_the_safe_power(version):
    rules = StepRules()
    limit = rules.sensor.silent_limit_slots
    _, decisions = run(version, rules, [20.5] + [float("nan")] * (limit + 1))
    for d in decisions[1 : limit + 1]:
        assert SENSOR_LIMIT not in d.flags
    last = decisions[-1]
    assert SENSOR_LIMIT in last.flags and SAFE_COMMAND in last.flags
    inputs = inputs_at(last.slot_s)
    assert last.command_w == pytest.approx(
        fallback_power_w(EXAMPLE_HOUSE, float("nan"), inputs, rules.q_max_w)
    )
    assert last.plan.q_heat_w[0] == last.command_w


def test_a_spike_is_not_believed(version):
    _, decisions = run(version, StepRules(), [20.5, 20.5, 27.0])
    assert decisions[-1].verdict == SPIKE and np.isnan(decisions[-1].reading_c)
    assert "reading_spike" in decisions[-1].flags


def test_shadow_plans_without_commanding_and_manual_does_not_plan(version):
    _, [shadow] = run(version, StepRules(mode="shadow"), [20.5])
    assert shadow.plan is not None and shadow.status == "optimal" and shadow.command_w is None
    _, [manual] = run(version, StepRules(mode="manual"), [20.5])
    assert manual.plan is None and manual.status == "manual" and manual.command_w is None
    assert manual.flags == ()
    with pytest.raises(ValueError, match="mode"):
        StepRules(mode="auto")


def readings_of_the_example_house(n):
    return example_series(1.0, seed=4, start_s=START).t_in_c[:n].tolist()


def test_error_s_over_a_full_window_is_the_monitors(version):
    window = 12
    rules = StepRules(adaptation=AdaptationSettings(window=window, error_mode="open_loop"))
    ys = readings_of_the_example_house(window + 3)
    state, decisions = run(version, rules, ys[:-1])
    assert all(d.error_s is None for d in decisions[:window])
    assert all(d.error_s is not None for d in decisions[window:])
    slot = START + (len(ys) - 1) * SLOT_S
    _, last = control_step(state, ys[-1], inputs_at(slot), version, rules)
    # The same window through the monitor itself.
    records = state.recent[-window:]
    monitor = Monitor(tuple(StepRecord(r.believed, r.x_filt, r.u) for r in records))
    monitor = monitor.push(StepRecord(last.reading_c, last.x_filt, (0.0,) * 4), window)
    assert last.error_s == pytest.approx(monitor.error_s(version.model, "open_loop", window))


def test_a_restarted_window_counts_only_the_steps_after_it(version):
    rules = StepRules(adaptation=AdaptationSettings(window=4))
    state, decisions = run(version, rules, readings_of_the_example_house(6))
    assert decisions[-1].error_s is not None
    state = restart_window(state, decisions[-1].slot_s)
    after = START + 6 * SLOT_S
    state, more = run(version, rules, readings_of_the_example_house(5), state=state, start=after)
    assert [d.error_s is None for d in more] == [True] * 4 + [False]


def test_a_gap_in_the_record_empties_the_window(version):
    rules = StepRules(adaptation=AdaptationSettings(window=4))
    state, _ = run(version, rules, readings_of_the_example_house(6))
    later = START + 10 * SLOT_S  # four slots without a step
    _, decisions = run(version, rules, readings_of_the_example_house(3), state=state, start=later)
    assert all(d.error_s is None for d in decisions)


def test_a_reidentification_is_due_on_the_paper_rule_and_once(version):
    adaptive = AdaptationSettings(strategy="full", window=2, threshold_k=0.01)
    rules = StepRules(adaptation=adaptive)
    young = HouseState(x_pred=(20.5, 15.0), history_slots=WEEK - 10)
    _, early = run(version, rules, [20.5, 22.0, 19.0, 22.5], state=young)
    assert not any(d.reidentify for d in early)  # less than 7 days of operation

    old = replace(young, history_slots=WEEK)
    state, decisions = run(version, rules, [20.5, 22.0, 19.0, 22.5, 19.5], state=old)
    due = [d.reidentify for d in decisions]
    assert due.count(True) == 1 and state.job_open  # a job is open: no second one
    assert not restart_window(state, decisions[-1].slot_s).job_open

    lti = StepRules(adaptation=replace(adaptive, strategy="lti"))
    _, never = run(version, lti, [20.5, 22.0, 19.0, 22.5], state=old)
    assert not any(d.reidentify for d in never)


def test_carried_runs_the_predictor_through_the_slots_since_the_last_step(version):
    record = example_series(1.0, seed=2, start_s=START).slice(0, 5)
    x0 = np.array([20.0, 14.0])
    expected = x0.copy()
    u = record.u
    expected = predict(expected, u[0], version.model)
    for k in range(1, 5):
        expected, _ = correct(expected, float(record.y[k]), version.model)
        expected = predict(expected, u[k], version.model)
    got = carried(x0, record, version.model, take_first=False)
    assert got == pytest.approx(expected)
    late = carried(x0, record, version.model, take_first=True)
    assert not np.allclose(late, got)  # the first slot's late reading was taken in
