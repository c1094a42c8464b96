"""Is the indoor reading to be believed? The verdict each control step gives it.

``ok`` readings correct the predictor and train the next re-identification;
the others do neither (the predictor runs open loop through them):

- ``missing``: no indoor reading for the slot.
- ``spike``: farther than ``spike_k`` from both the prediction and the last
  believed reading. A house does not jump 3 K in 15 minutes; a loose wire,
  a radio glitch or a sensor held in the sun does. A jump that persists
  (``resync_slots`` far readings in a row that agree with each other within
  ``resync_k``, not all the same value) is believed again: the house really
  is there. A sensor failed to a constant stays a spike until it is stuck.
- ``stuck``: the same value, to the last digit, for ``stuck_slots`` slots
  while the model, run open loop over the same slots from the state at
  their start, says the temperature moved by more than ``stuck_change_k``.
  A steady house reads steady; a frozen sensor reads steady whatever the
  radiators do.

After ``silent_limit_slots`` steps in a row without a believed reading, the
predictor has run open loop too long to plan on: the step commands the safe
fallback power and the house shows an alarm until readings return.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.core.kalman import predict
from service.core.model import DiscreteModel

OK, MISSING, SPIKE, STUCK = "ok", "missing", "spike", "stuck"
FloatArray = NDArray[np.float64]

SENSOR_LIMIT = "sensor_limit"
"""Plan flag: no believed reading for too long; the command is the safe fallback."""


@dataclass(frozen=True, slots=True)
class SensorRules:
    spike_k: float = 3.0
    resync_slots: int = 4
    resync_k: float = 1.0
    stuck_slots: int = 8
    stuck_change_k: float = 0.3
    silent_limit_slots: int = 4

    @property
    def memory_slots(self) -> int:
        """How many slots before this one a verdict looks at."""
        return max(self.stuck_slots, self.resync_slots, self.silent_limit_slots + 1) - 1


@dataclass(frozen=True, slots=True)
class Recent:
    """What a verdict needs of the slots before this one, oldest first.

    ``raw`` are the readings as received (NaN where none), ``verdicts`` the
    steps' verdicts (``None`` where no step ran). Only when the last
    ``stuck_slots − 1`` readings equal this one: ``u``, the inputs applied
    over those slots (shape (stuck_slots − 1, 4)), and ``x_start``, the
    filtered state at the first of them.
    """

    raw: Sequence[float]
    verdicts: Sequence[str | None]
    u: FloatArray | None
    x_start: tuple[float, float] | None


def judge_reading(
    y: float, x_pred: np.ndarray, recent: Recent, model: DiscreteModel, rules: SensorRules
) -> str:
    if not np.isfinite(y):
        return MISSING
    if _stuck(y, recent, model, rules):
        return STUCK
    believed = [r for r, v in zip(recent.raw, recent.verdicts, strict=True) if v in (OK, None)]
    believed = [r for r in believed if np.isfinite(r)]
    far_from_prediction = abs(y - float(x_pred[0])) > rules.spike_k
    far_from_last = not believed or abs(y - believed[-1]) > rules.spike_k
    if not (far_from_prediction and far_from_last):
        return OK
    # A jump that persists is believed: the last readings all spiked, and agree with this one.
    last = list(zip(recent.raw, recent.verdicts, strict=True))[-(rules.resync_slots - 1) :]
    agree = all(v == SPIKE and np.isfinite(r) and abs(r - y) <= rules.resync_k for r, v in last)
    alive = any(r != y for r, _ in last)  # a live sensor, not one failed to a constant
    if len(last) == rules.resync_slots - 1 and agree and alive:
        return OK
    return SPIKE


def _stuck(y: float, recent: Recent, model: DiscreteModel, rules: SensorRules) -> bool:
    window = list(recent.raw)[-(rules.stuck_slots - 1) :]
    if len(window) < rules.stuck_slots - 1 or not all(r == y for r in window):
        return False
    if recent.u is None or recent.x_start is None:
        return False
    # What the model says the house did over those slots, with no reading to lean on.
    x = np.array(recent.x_start, dtype=float)
    path = [float(x[0])]
    for u in recent.u[-len(window) :]:
        x = predict(x, u, model)
        path.append(float(x[0]))
    return max(path) - min(path) > rules.stuck_change_k


def silent_slots(verdict: str, previous: Sequence[str | None]) -> int:
    """Steps in a row, this one included, without a believed reading."""
    if verdict == OK:
        return 0
    count = 1
    for v in reversed(previous):
        if v == OK or v is None:
            break
        count += 1
    return count
