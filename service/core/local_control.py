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
