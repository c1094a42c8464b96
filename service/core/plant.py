"""The interface between the controller and a house, real or simulated."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from service.core.horizon import Forecast


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the house's sensors report at the start of a slot (UTC seconds)."""

    time_s: int
    t_in_c: float
    t_out_c: float
    ghi_wm2: float
    q_int_w: float


class Plant(Protocol):
    """A house driven one 15-min slot at a time: :meth:`measure`, then :meth:`apply`."""

    def measure(self) -> Measurement:
        """The readings at the start of the current slot."""
        ...

    def apply(self, q_heat_w: float) -> float:
        """Heat over the current slot, move to the next; returns the power actually applied."""
        ...

    def forecast(self, start_s: int, slots: int) -> Forecast:
        """The weather forecast for ``slots`` slots from ``start_s``."""
        ...
