"""Global-best particle swarm optimisation on the unit box.

The global stage of the paper's identification routine. Particles move in
``z ∈ [0, 1]^d`` (the caller maps the box to its parameters)::

    v ← w v + c1 r1 (p_best − z) + c2 r2 (g_best − z),    z ← clip(z + v, 0, 1)

with the inertia ``w`` falling linearly from 0.9 to 0.4 over the run and
``c1 = c2 = 1.49``. The whole swarm is evaluated in one call of the
objective, so that it can vectorise over particles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

C_COGNITIVE = 1.49
C_SOCIAL = 1.49
W_START, W_END = 0.9, 0.4
V_MAX = 0.25


@dataclass(frozen=True, slots=True)
class SwarmResult:
    z: FloatArray
    value: float
    iterations: int
    evaluations: int


def particle_swarm(
    objective: Callable[[FloatArray], FloatArray],
    dim: int,
    rng: np.random.Generator,
    *,
    particles: int,
    iterations: int,
    seeds: FloatArray | None = None,
    patience: int = 15,
    tolerance: float = 1e-6,
) -> SwarmResult:
    """Minimise ``objective`` (swarm (P, d) → values (P,)) over the unit box.

    ``seeds`` (S, d) places the first S particles (a previous estimate, say).
    Stops after ``iterations`` or when the best value has improved by less
    than ``tolerance`` (relative) for ``patience`` iterations.
    """
    z = rng.random((particles, dim))
    if seeds is not None and len(seeds):
        z[: len(seeds)] = np.clip(seeds, 0.0, 1.0)
    v = rng.uniform(-V_MAX, V_MAX, (particles, dim))
    values = objective(z)
    evaluations = particles
    own_best, own_value = z.copy(), values.copy()
    leader = int(np.argmin(values))
    best, best_value = z[leader].copy(), float(values[leader])
    stalled = 0
    done = 0
    for done in range(1, iterations + 1):
        w = W_START + (W_END - W_START) * (done - 1) / max(iterations - 1, 1)
        r1 = rng.random((particles, dim))
        r2 = rng.random((particles, dim))
        v = w * v + C_COGNITIVE * r1 * (own_best - z) + C_SOCIAL * r2 * (best - z)
        np.clip(v, -V_MAX, V_MAX, out=v)
        z = z + v
        # A particle that hits a wall stops there instead of bouncing out.
        hit = (z < 0.0) | (z > 1.0)
        v[hit] = 0.0
        np.clip(z, 0.0, 1.0, out=z)
        values = objective(z)
        evaluations += particles
        improved = values < own_value
        own_best[improved] = z[improved]
        own_value[improved] = values[improved]
        leader = int(np.argmin(own_value))
        if own_value[leader] < best_value * (1.0 - tolerance):
            stalled = 0
        else:
            stalled += 1
        if own_value[leader] < best_value:
            best, best_value = own_best[leader].copy(), float(own_value[leader])
        if stalled >= patience:
            break
    return SwarmResult(z=best, value=best_value, iterations=done, evaluations=evaluations)
