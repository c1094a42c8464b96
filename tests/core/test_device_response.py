"""The response of a device that takes setpoints: fitted to a known PI, its prior, its inverse."""

import numpy as np
import pytest

from service.core.device_response import (
    SATURATE_FRACTION,
    SETPOINT_RANGE_C,
    DeviceResponse,
    DeviceResponseError,
    DeviceTrack,
    broken,
    fit,
    fitted,
    observe,
    prior_response,
)
from service.core.local_control import PIController

DT_H = 0.25
Q_MAX = 3220.0


def followed(pi: PIController, setpoints: np.ndarray, readings: np.ndarray) -> np.ndarray:
    """The power a PI thermostat draws slot after slot for these setpoints and readings."""
    integral, q = 0.0, []
    for sp, y in zip(setpoints, readings, strict=True):
        power, integral = pi.step(integral, float(y), float(sp), DT_H)
        q.append(power)
    return np.array(q)


def record(pi: PIController, n: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    readings = 20.5 + rng.normal(0.0, 0.4, n)
    setpoints = 21.0 + rng.normal(0.0, 0.8, n)
    return setpoints, readings, followed(pi, setpoints, readings)


@pytest.mark.parametrize(("kp", "ki"), [(1500.0, 300.0), (1200.0, 600.0), (800.0, 0.0)])
def test_the_fit_finds_a_known_pi_thermostats_gains(kp, ki):
    pi = PIController(q_max_w=Q_MAX, kp_w_per_k=kp, ki_w_per_kh=ki, offset_k=0.0)
    setpoints, readings, q = record(pi, 96)
    unsaturated = int(((q > 1.0) & (q < Q_MAX - 1.0)).sum())
    assert 0 < unsaturated < 96  # some slots saturate: the fit leaves them out
    response = fit(setpoints, readings, q, Q_MAX, DT_H)
    assert response.pairs == unsaturated - 1
    # The prior weighs as one pair of 0.1 K steps: against 96 slots of ~1 K, nothing.
    assert response.kp_w_per_k == pytest.approx(kp, rel=1e-3)
    assert response.ki_w_per_kh == pytest.approx(ki, rel=0.01, abs=1.0)


def test_a_new_device_starts_from_the_prior_and_a_few_pairs_move_it_to_the_truth():
    pi = PIController(q_max_w=Q_MAX, kp_w_per_k=1500.0, ki_w_per_kh=300.0, offset_k=0.0)
    setpoints, readings, q = record(pi, 96)
    prior = prior_response(Q_MAX)
    assert prior == DeviceResponse(Q_MAX / 1.5, Q_MAX / 1.5 / 4.0, Q_MAX)  # the documented one
    assert fitted(DeviceTrack(), Q_MAX) == prior
    track, k, errors = DeviceTrack(), 0, []
    while track.pairs < 4:
        track = observe(track, setpoints[k], readings[k], q[k], Q_MAX, DT_H)
        k += 1
        if track.pairs:
            errors.append(abs(fitted(track, Q_MAX).kp_w_per_k - 1500.0))
    assert errors[0] < abs(prior.kp_w_per_k - 1500.0) / 2 and errors[-1] < 15.0  # 1 %
    # A record the device never followed unsaturated teaches nothing.
    assert fit(np.full(50, 25.0), np.full(50, 15.0), np.full(50, Q_MAX), Q_MAX, DT_H) == prior
    # A constant error at a constant power: no integral (Ki 0), and Kp, never excited,
    # stays the prior's.
    flat = np.full(50, 21.0)
    p_only = fit(flat, flat - 0.5, np.full(50, 750.0), Q_MAX, DT_H)
    assert p_only.kp_w_per_k == pytest.approx(prior.kp_w_per_k)
    assert p_only.ki_w_per_kh == pytest.approx(0.0, abs=1.0)


def test_gains_out_of_range_keep_the_prior():
    rng = np.random.default_rng(1)
    e = rng.normal(0.0, 1.0, 60)
    q = np.clip(1500.0 - 2000.0 * e, 1.1, Q_MAX - 1.1)  # more setpoint, less power
    assert fit(20.0 + e, np.full(60, 20.0), q, Q_MAX, DT_H) == prior_response(Q_MAX)


def test_the_inverse_gives_the_planned_power_on_the_model():
    response = DeviceResponse(1500.0, 300.0, Q_MAX)
    for offset_w in (0.0, 700.0, 2500.0):
        for q_plan in (50.0, 900.0, 2000.0, 3000.0):
            sp = response.setpoint_c(q_plan, 20.3, offset_w, DT_H)
            assert response.power_w(sp, 20.3, offset_w, DT_H) == pytest.approx(q_plan)
    # Off and flat out: aimed beyond, so that a device a little off the model saturates too.
    off = response.setpoint_c(0.0, 20.3, 700.0, DT_H)
    assert off == pytest.approx(20.3 + (-SATURATE_FRACTION * Q_MAX - 700.0) / 1575.0)
    assert response.power_w(off, 20.3, 700.0, DT_H) == 0.0
    full = response.setpoint_c(Q_MAX, 20.3, 700.0, DT_H)
    assert response.power_w(full, 20.3, 700.0, DT_H) == Q_MAX
    # Never outside the device's range.
    assert response.setpoint_c(Q_MAX, 27.5, 0.0, DT_H) == SETPOINT_RANGE_C[1]
    assert response.setpoint_c(0.0, 6.0, 3000.0, DT_H) == SETPOINT_RANGE_C[0]


def test_the_inverse_on_the_learned_state_drives_the_real_pi_to_the_plan():
    """Setpoints chosen slot after slot on the fitted response and the state read off the
    measured power: the PI then draws the planned power, its integral unseen."""
    pi = PIController(q_max_w=Q_MAX, kp_w_per_k=1200.0, ki_w_per_kh=600.0, offset_k=0.0)
    setpoints, readings, q = record(pi, 48, seed=2)
    response = fit(setpoints, readings, q, Q_MAX, DT_H)
    track, integral = DeviceTrack(), 0.0
    rng = np.random.default_rng(3)
    drawn, planned = [], rng.uniform(100.0, 3000.0, 40)
    for q_plan in planned:
        y = float(20.0 + rng.normal(0.0, 0.3))
        sp = response.setpoint_c(float(q_plan), y, track.offset_w(response), DT_H)
        power, integral = pi.step(integral, y, sp, DT_H)
        drawn.append(power)
        track = observe(track, sp, y, power, Q_MAX, DT_H)
    # The first slot starts from no integral, as the PI does: every slot is the plan's.
    np.testing.assert_allclose(drawn, planned, rtol=0, atol=2.0)  # W; the prior weighs a trace


def test_a_slot_not_followed_ends_the_run_and_its_state():
    track = observe(DeviceTrack(), 21.0, 20.0, 1000.0, Q_MAX, DT_H)
    response = prior_response(Q_MAX)
    assert track.offset_w(response) == pytest.approx(1000.0 - response.kp_w_per_k)
    assert broken(track).offset_w(response) == 0.0
    assert observe(track, float("nan"), 20.0, 1000.0, Q_MAX, DT_H).last is None
    saturated = observe(track, 25.0, 20.0, Q_MAX, Q_MAX, DT_H)
    assert saturated == track  # the integral holds while saturated


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"kp_w_per_k": 0.0}, "kp_w_per_k"),
        ({"ki_w_per_kh": -1.0}, "ki_w_per_kh"),
        ({"q_max_w": float("nan")}, "q_max_w"),
    ],
)
def test_an_impossible_response_is_refused_naming_the_field(kwargs, field):
    values = {"kp_w_per_k": 1500.0, "ki_w_per_kh": 300.0, "q_max_w": Q_MAX, **kwargs}
    with pytest.raises(DeviceResponseError, match=field):
        DeviceResponse(**values)
    with pytest.raises(ValueError, match="equal shapes"):
        fit(np.zeros(3), np.zeros(4), np.zeros(3), Q_MAX, DT_H)
