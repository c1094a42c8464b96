"""What a device that takes setpoints draws: its thermostat's response, learned and inverted.

A radiator valve or an electric heater's thermostat turns the setpoint it is
sent into power by its own loop. The model here is a PI acting once a slot
on the reading at the slot's start, its integral frozen while the output
saturates (no wind-up)::

    e[k]  = sp[k] − y[k]                                   (K)
    raw   = Kp·e[k] + b[k−1] + Ki·dt·e[k]                  (W)
    q[k]  = clip(raw, 0, q_max)
    b[k]  = b[k−1] + Ki·dt·e[k]   if 0 < raw < q_max, else b[k−1]

with ``b = Ki·∫e dt`` the integral's share of the output (W). A proportional
valve with a fixed offset is the case ``Ki = 0``. After a slot where the
device was neither off nor saturated, ``b[k] = q[k] − Kp·e[k]`` exactly: the
state is read off the measured power; while it saturates it holds.

Learning (:func:`observe`, :func:`fitted`): between two unsaturated slots
``j < k`` of one unbroken run of setpoints (the slots between them, if any,
saturated), ``q[k] − q[j] = Kp·(e[k] − e[j]) + Ki·dt·e[k]``: a linear least
squares in ``(Kp, Ki)`` that needs no knowledge of the integral's start,
accumulated as the house runs (its normal equations, so that the record is
never kept). The prior enters as :data:`PRIOR_PAIRS` pairs' worth of
evidence (a ridge towards it: ``(XᵀX + Λ) θ = Xᵀd + Λ θ₀``, ``Λ`` that many
pairs of :data:`PRIOR_STEP_K` steps), so that the first pairs move the gains at once and a
direction the data do not excite stays at the prior (a negative ``Ki`` is a
proportional device: ``Kp`` alone is fitted); the fit replaces the prior from
the first pair as long as its gains lie within
:data:`KP_RANGE_PER_QMAX` and :data:`KI_MAX_PER_KP`, else the prior holds.

The prior (:func:`prior_response`): a typical room thermostat or valve,
full power 1.5 K below its setpoint (``Kp = q_max / 1.5``) with an integral
time of 4 h (``Ki = Kp / 4`` per hour), starting from no integral.

Inversion (:meth:`DeviceResponse.setpoint_c`): the setpoint that makes the
model's power of the slot ``q``: ``sp = y + (q − b) / (Kp + Ki·dt)``; a plan
that wants the device off (or flat out) asks for
:data:`SATURATE_FRACTION` of ``q_max`` beyond, so that a device a little
off the model still saturates (its integral holds there); then within the
device's range.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Final

import numpy as np

PRIOR_PAIRS: Final = 1.0
"""How many pairs of :data:`PRIOR_STEP_K` steps the prior weighs in the fit: the data
outweigh it within the first few unsaturated slots."""
PRIOR_STEP_K: Final = 0.1
"""The setpoint step (K) of the prior's pairs: a device that follows a plan sees steps of
tenths of a kelvin."""
KP_RANGE_PER_QMAX: Final = (0.02, 20.0)
"""``Kp / q_max`` per K a fit may have: full power from 50 K to 0.05 K below the setpoint."""
KI_MAX_PER_KP: Final = 4.0
"""``Ki / Kp`` per hour at most: an integral time of at least 15 min."""
PRIOR_FULL_POWER_K: Final = 1.5
"""The prior: full power this far below the setpoint."""
PRIOR_INTEGRAL_H: Final = 4.0
"""The prior's integral time (h): ``Ki = Kp / this``."""
SATURATE_FRACTION: Final = 0.1
"""How far beyond 0 or q_max a setpoint aims when the plan wants the device off or flat out."""
SETPOINT_RANGE_C: Final = (5.0, 28.0)
"""A device's setpoint range (°C): what the gateway and the bridges accept."""
SATURATED_W: Final = 1.0
"""A power within this of 0 or q_max is the device off or saturated (W)."""


class DeviceResponseError(ValueError):
    """A device response outside what a thermostat can be."""


@dataclass(frozen=True, slots=True)
class DeviceResponse:
    """A setpoint device's thermostat: ``Kp`` (W/K), ``Ki`` (W/(K·h)), its ``q_max`` (W).

    ``pairs`` is the number of slot pairs it was fitted to (0: the prior).
    """

    kp_w_per_k: float
    ki_w_per_kh: float
    q_max_w: float
    pairs: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.q_max_w) and self.q_max_w > 0):
            raise DeviceResponseError(f"q_max_w: expected > 0, got {self.q_max_w}")
        if not (np.isfinite(self.kp_w_per_k) and self.kp_w_per_k > 0):
            raise DeviceResponseError(f"kp_w_per_k: expected > 0, got {self.kp_w_per_k}")
        if not (np.isfinite(self.ki_w_per_kh) and self.ki_w_per_kh >= 0):
            raise DeviceResponseError(f"ki_w_per_kh: expected ≥ 0, got {self.ki_w_per_kh}")

    def gain_w_per_k(self, dt_h: float) -> float:
        """``Kp + Ki·dt``: the slot's power per kelvin of setpoint above the reading."""
        return self.kp_w_per_k + self.ki_w_per_kh * dt_h

    def power_w(self, setpoint_c: float, t_in_c: float, offset_w: float, dt_h: float) -> float:
        """The slot's power ``clip(Kp·e + b + Ki·dt·e, 0, q_max)`` for ``e = sp − y``."""
        raw = self.gain_w_per_k(dt_h) * (setpoint_c - t_in_c) + offset_w
        return min(max(raw, 0.0), self.q_max_w)

    def setpoint_c(
        self,
        q_w: float,
        t_in_c: float,
        offset_w: float,
        dt_h: float,
        limits_c: tuple[float, float] = SETPOINT_RANGE_C,
    ) -> float:
        """The setpoint whose power on the model is ``q_w``: ``y + (q − b) / (Kp + Ki·dt)``,
        aiming :data:`SATURATE_FRACTION` of q_max beyond 0 or q_max at the ends, held within
        ``limits_c``."""
        margin = SATURATE_FRACTION * self.q_max_w
        target = q_w
        if q_w <= SATURATED_W:
            target = -margin
        elif q_w >= self.q_max_w - SATURATED_W:
            target = self.q_max_w + margin
        setpoint = t_in_c + (target - offset_w) / self.gain_w_per_k(dt_h)
        return min(max(setpoint, limits_c[0]), limits_c[1])


def prior_response(q_max_w: float) -> DeviceResponse:
    """The documented prior: full power :data:`PRIOR_FULL_POWER_K` below the setpoint, an
    integral time of :data:`PRIOR_INTEGRAL_H`."""
    kp = q_max_w / PRIOR_FULL_POWER_K
    return DeviceResponse(kp, kp / PRIOR_INTEGRAL_H, q_max_w)


@dataclass(frozen=True, slots=True)
class DeviceTrack:
    """What a house learns of its device as it runs: the normal equations of the fit
    (``gram`` = ``(Σx₁², Σx₁x₂, Σx₂²)``, ``rhs`` = ``(Σx₁d, Σx₂d)`` over the pairs, with
    ``x = (e[k] − e[j], dt·e[k])`` and ``d = q[k] − q[j]``) and the last unsaturated slot
    of the run of setpoints in force, ``(e[j], q[j])`` (None: the run has none yet)."""

    gram: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rhs: tuple[float, float] = (0.0, 0.0)
    pairs: int = 0
    last: tuple[float, float] | None = None

    def offset_w(self, response: DeviceResponse) -> float:
        """``b``, the integral's share of the output now: ``q[j] − Kp·e[j]`` after the last
        unsaturated slot of the run; 0 (no integral) before any."""
        if self.last is None:
            return 0.0
        e, q = self.last
        return q - response.kp_w_per_k * e


def broken(track: DeviceTrack) -> DeviceTrack:
    """The run of setpoints ended (a slot the device did not follow): the next starts anew."""
    return replace(track, last=None)


def observe(
    track: DeviceTrack, setpoint_c: float, t_in_c: float, q_w: float, q_max_w: float, dt_h: float
) -> DeviceTrack:
    """``track`` after a slot the device followed: setpoint, the reading it acted on, the
    power it then drew. An unsaturated slot after another of the same run adds a pair."""
    if not (np.isfinite(setpoint_c) and np.isfinite(t_in_c) and np.isfinite(q_w)):
        return broken(track)
    if q_w <= SATURATED_W or q_w >= q_max_w - SATURATED_W:
        return track  # saturated: the integral holds, the pair waits for the next
    e = setpoint_c - t_in_c
    if track.last is None:
        return replace(track, last=(e, q_w))
    e_j, q_j = track.last
    x1, x2, d = e - e_j, dt_h * e, q_w - q_j
    g, r = track.gram, track.rhs
    return DeviceTrack(
        gram=(g[0] + x1 * x1, g[1] + x1 * x2, g[2] + x2 * x2),
        rhs=(r[0] + x1 * d, r[1] + x2 * d),
        pairs=track.pairs + 1,
        last=(e, q_w),
    )


def fitted(track: DeviceTrack, q_max_w: float, dt_h: float = 0.25) -> DeviceResponse:
    """The least-squares ``(Kp, Ki)`` of ``track``'s pairs with the prior as
    :data:`PRIOR_PAIRS` pairs of evidence, where its gains are in range; else the prior."""
    prior = prior_response(q_max_w)
    if track.pairs == 0:
        return prior
    weight = PRIOR_PAIRS * PRIOR_STEP_K**2 * np.diag([1.0, dt_h**2])
    a = np.array([[track.gram[0], track.gram[1]], [track.gram[1], track.gram[2]]]) + weight
    b = np.array(track.rhs) + weight @ np.array([prior.kp_w_per_k, prior.ki_w_per_kh])
    kp, ki = np.linalg.solve(a, b)
    if ki < 0.0:  # no integral: the best proportional gain alone
        kp, ki = b[0] / a[0, 0], 0.0
    low, high = KP_RANGE_PER_QMAX
    if not (low * q_max_w <= kp <= high * q_max_w and 0.0 <= ki <= KI_MAX_PER_KP * kp):
        return prior
    return DeviceResponse(float(kp), float(ki), q_max_w, pairs=track.pairs)


def fit(
    setpoint_c: np.ndarray,
    t_in_c: np.ndarray,
    q_w: np.ndarray,
    q_max_w: float,
    dt_h: float,
) -> DeviceResponse:
    """The response fitted to a record of consecutive slots (shape (n,) each; NaN where the
    device followed no setpoint): :func:`observe` over it, then :func:`fitted`."""
    sp, y, q = (np.asarray(a, dtype=float) for a in (setpoint_c, t_in_c, q_w))
    if not sp.shape == y.shape == q.shape or sp.ndim != 1:
        raise DeviceResponseError(
            f"setpoint_c, t_in_c, q_w: expected equal shapes (n,), got {sp.shape}, "
            f"{y.shape}, {q.shape}"
        )
    track = DeviceTrack()
    for k in range(sp.shape[0]):
        track = observe(track, float(sp[k]), float(y[k]), float(q[k]), q_max_w, dt_h)
    return fitted(track, q_max_w, dt_h)
