"""Pseudo-random binary sequences for system identification experiments."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

# Feedback taps of maximum-length linear-feedback shift registers (period 2^n − 1).
_TAPS = {5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5), 10: (10, 7)}


def prbs(length: int, *, order: int = 8, clock: int = 4, state: int = 1) -> NDArray[np.bool_]:
    """A maximum-length sequence of ``length`` samples, each bit held ``clock`` samples.

    The register of ``order`` bits (5 to 10) starts at ``state`` (non-zero);
    the sequence repeats after ``(2^order − 1) · clock`` samples, and its
    spectrum is flat up to about ``1 / (clock · dt)``.
    """
    if order not in _TAPS:
        raise ValueError(f"order: choose among {sorted(_TAPS)}, got {order}")
    if not 0 < state < 2**order:
        raise ValueError(f"state: must be in 1..{2**order - 1}, got {state}")
    bits = np.empty(-(-length // clock), dtype=bool)
    register = state
    for k in range(bits.shape[0]):
        bits[k] = bool(register & 1)
        feedback = 0
        for tap in _TAPS[order]:
            feedback ^= (register >> (order - tap)) & 1
        register = (register >> 1) | (feedback << (order - 1))
    return np.repeat(bits, clock)[:length]
