"""The local on-off thermostat of an electric radiator, with a deadband.

Heats at full power below ``setpoint − deadband/2``, stops above
``setpoint + deadband/2`` and keeps its last state in between. The
setpoint follows the comfort band's lower limit plus an offset, so that
the night setback of the schedule is the thermostat's too.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class OnOffThermostat:
    offset_k: float = 1.0
    deadband_k: float = 0.5

    def step(self, heating: bool, t_in_c: float, t_low_c: float) -> bool:
        """The next on/off state from the current one and the reading."""
        setpoint = t_low_c + self.offset_k
        if t_in_c < setpoint - self.deadband_k / 2:
            return True
        if t_in_c > setpoint + self.deadband_k / 2:
            return False
        return heating


@dataclass(frozen=True, slots=True)
class PIController:
    """A PI thermostat on the lower comfort limit plus an offset, its output in watts.

    ``q = kp e + ki ∫e dt`` with ``e = setpoint − T``, clipped to ``[0, q_max]``,
    the integral frozen while the output saturates (no wind-up).
    """

    q_max_w: float = 3220.0
    kp_w_per_k: float = 1500.0
    ki_w_per_kh: float = 300.0
    offset_k: float = 0.5

    def step(
        self, integral_kh: float, t_in_c: float, t_low_c: float, dt_h: float
    ) -> tuple[float, float]:
        """``(power W, new integral K·h)`` for this slot."""
        error = t_low_c + self.offset_k - t_in_c
        raw = self.kp_w_per_k * error + self.ki_w_per_kh * (integral_kh + error * dt_h)
        if 0.0 < raw < self.q_max_w:
            integral_kh += error * dt_h
        return min(max(raw, 0.0), self.q_max_w), integral_kh


def setpoint_follower(q_max_w: float) -> PIController:
    """The thermostat of a device that takes setpoints: a PI on the setpoint itself.

    The gateway's and the closed loop's alike (no offset, the integral frozen
    while saturated); the setpoint goes in as ``t_low_c``.
    """
    return PIController(q_max_w=q_max_w, offset_k=0.0)


@dataclass(frozen=True, slots=True)
class DutyCycle:
    """A slot's energy through an on/off relay: on from the slot's start, then off.

    A power ``q`` of a heater of ``q_max`` is ``d = q / q_max`` of the slot on. The relay
    never stays on for less than ``min_on_s`` nor off for less than ``min_off_s`` (a
    contactor's or a heat pump's own limits): an on-time that would break them is rounded
    to none or all of the slot, and what that rounding took or gave is carried into the next
    slot (``carry_s``, within one slot), so that over slots the energy is the commands'.
    """

    slot_s: float = 900.0
    min_on_s: float = 120.0
    min_off_s: float = 120.0

    def __post_init__(self) -> None:
        if not (self.min_on_s >= 0 and self.min_off_s >= 0):
            raise ValueError("min_on_s and min_off_s must be ≥ 0")
        if self.min_on_s + self.min_off_s > self.slot_s:
            raise ValueError(
                f"min_on_s + min_off_s ({self.min_on_s + self.min_off_s:g} s) must fit in a "
                f"slot of {self.slot_s:g} s"
            )

    def on_s(self, q_heat_w: float, q_max_w: float, carry_s: float) -> tuple[float, float]:
        """``(seconds on from the slot's start, the carry into the next slot)``."""
        wanted = min(max(q_heat_w / q_max_w, 0.0), 1.0) * self.slot_s + carry_s
        on = min(max(wanted, 0.0), self.slot_s)
        if 0.0 < on < self.min_on_s:
            on = 0.0 if on < self.min_on_s / 2 else self.min_on_s
        if 0.0 < self.slot_s - on < self.min_off_s:
            on = (
                self.slot_s
                if self.slot_s - on < self.min_off_s / 2
                else self.slot_s - self.min_off_s
            )
        carry = min(max(wanted - on, -self.slot_s), self.slot_s)
        return on, carry
