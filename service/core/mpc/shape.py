"""What the MPCs of one shape share: the Hessian and the compiled reference, nothing warm.

A shape is what the problem's matrices are sized and weighted by, the same
for every house of a fleet: the horizon, the slot, the comfort weight and
the fast path's regularisation. A house's own solver state (its DAQP
workspace and working set, its condensed matrices) is its MPC's; a shape
holds only what every house of the shape may read without a trace of the
others' solves:

- the Hessian ``δ I`` (74 kB at N = 96), which DAQP only reads;
- the reference problems (the paper's, and with the peak term), compiled on
  first use, whose solves go one at a time each from cold, so that nothing
  of one house's solve is left for the next.

No working set: a house's first solve starts from cold, whatever the
others solved before (:class:`~service.core.mpc.fast.FastSolver`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

import numpy as np

from service.core.mpc.settings import MPCSettings

if TYPE_CHECKING:
    from service.core.mpc.reference import ReferenceQP


@dataclass(frozen=True, slots=True)
class ShapeKey:
    """The settings that size and weigh the problem: equal keys, one shape."""

    horizon: int
    dt_h: float
    comfort_weight: float
    regularisation: float

    @staticmethod
    def of(settings: MPCSettings) -> ShapeKey:
        return ShapeKey(
            settings.horizon, settings.dt_h, settings.comfort_weight, settings.regularisation
        )


class QPShape:
    """What the MPCs of one :class:`ShapeKey` share, nothing warm (module docstring)."""

    def __init__(self, key: ShapeKey):
        self.key = key
        self.hessian = key.regularisation * np.eye(key.horizon)
        """``δ I`` (N, N): DAQP holds a reference to the Hessian it was set up with."""
        self._lock = threading.Lock()
        self._references: dict[bool, ReferenceQP] = {}

    def reference(self, *, peak: bool = False) -> ReferenceQP:
        """The :class:`ReferenceQP` of this shape, compiled on first use.

        Under a lock: the steps of many houses start at once, and each would
        otherwise compile (and keep) a problem of its own.
        """
        from service.core.mpc.reference import ReferenceQP  # cvxpy, imported when first needed

        with self._lock:
            found = self._references.get(peak)
            if found is None:
                key = self.key
                found = ReferenceQP(key.horizon, key.dt_h, key.comfort_weight, peak)
                self._references[peak] = found
            return found


class Shapes:
    """The shapes of a process's MPCs, each built on first use."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._shapes: dict[ShapeKey, QPShape] = {}

    def of(self, settings: MPCSettings) -> QPShape:
        key = ShapeKey.of(settings)
        with self._lock:
            found = self._shapes.get(key)
            if found is None:
                found = self._shapes[key] = QPShape(key)
            return found


SHAPES: Final = Shapes()
"""The shapes an MPC built without one of its own uses: one compiled reference, one Hessian
per shape in the process, however many houses."""
