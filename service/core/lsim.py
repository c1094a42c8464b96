"""Fast simulation of two-state linear recursions over long series.

``x[k+1] = A x[k] + B v[k]`` is evaluated without a Python loop over time.
By Cayley–Hamilton, ``A² = tr(A) A − det(A) I``, so each state obeys the
second-order recursion

    x[k] = tr(A) x[k−1] − det(A) x[k−2] + B v[k−1] + (A − tr(A) I) B v[k−2],   k ≥ 2

which is an all-pole filter of the forcing term; :func:`scipy.signal.lfilter`
runs it in compiled code, started from ``x[0]`` and ``x[1]``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def lsim2(A: FloatArray, B: FloatArray, x0: FloatArray, v: FloatArray) -> FloatArray:
    """States ``x[0..N]``, shape (N+1, 2), of ``x[k+1] = A x[k] + B v[k]``.

    ``A`` (2, 2), ``B`` (2, m), ``x0`` (2,), ``v`` (N, m).
    """
    from scipy.signal import lfilter  # here: scipy.signal takes seconds to import

    if A.shape != (2, 2) or B.ndim != 2 or B.shape[0] != 2:
        raise ValueError(f"lsim2 needs A (2, 2) and B (2, m), got {A.shape} and {B.shape}")
    if v.ndim != 2 or v.shape[1] != B.shape[1]:
        raise ValueError(f"v must have shape (N, {B.shape[1]}), got {v.shape}")
    n = v.shape[0]
    X = np.empty((n + 1, 2))
    X[0] = x0
    if n == 0:
        return X
    Bv = v @ B.T
    X[1] = A @ x0 + Bv[0]
    if n == 1:
        return X
    tr = A[0, 0] + A[1, 1]
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    forcing = Bv[1:] + Bv[:-1] @ (A - tr * np.eye(2)).T
    # Direct form II transposed state after x[0], x[1] for the filter 1/(1 − tr z⁻¹ + det z⁻²).
    zi = np.stack([tr * X[1] - det * X[0], -det * X[1]])
    X[2:], _ = lfilter([1.0], [1.0, -tr, det], forcing, axis=0, zi=zi)
    return X
