"""The steady-state Kalman predictor of the 3R2C model (paper eq. 3–4).

Innovation form, with ``x[k|k−1]`` the state predicted for step k::

    e[k]      = y[k] − C x[k|k−1]
    x[k|k]    = x[k|k−1] + F⁻¹ K e[k]                 (measurement taken in)
    x[k+1|k]  = F x[k|k] + G u[k] = F x[k|k−1] + G u[k] + K e[k]

A missing measurement (NaN) gives no innovation: the predictor runs open
loop through the gap, ``x[k+1|k] = F x[k|k−1] + G u[k]``.

Two forms of the same recursion: :func:`correct` and :func:`predict` take
one step at a time (the service's control step, state in and state out), and
:func:`filter_series` runs a whole series at once for identification.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.core.lsim import lsim2
from service.core.model import C_OUT, DiscreteModel

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class FilterResult:
    """Predictor output over N steps.

    ``x_pred`` (N+1, 2): ``x[k|k−1]`` for k = 0..N (the last row predicts the
    step after the series). ``innovations`` (N,): ``y[k] − Ti[k|k−1]``, NaN
    where the measurement is missing.
    """

    x_pred: FloatArray
    innovations: FloatArray


def correct(x_pred: FloatArray, y: float, model: DiscreteModel) -> tuple[FloatArray, float]:
    """Take the measurement ``y`` of step k into ``x[k|k−1]``: ``(x[k|k], e[k])``.

    A NaN ``y`` leaves the state as it is and returns a NaN innovation.
    """
    e = float(y) - float(x_pred[0])
    if not np.isfinite(e):
        return np.array(x_pred, dtype=float), float("nan")
    return x_pred + model.filter_gain * e, e


def predict(x_filt: FloatArray, u: FloatArray, model: DiscreteModel) -> FloatArray:
    """``x[k+1|k] = F x[k|k] + G u[k]``."""
    return np.asarray(model.F @ x_filt + model.G @ np.asarray(u, dtype=float))


def kalman_step(
    x_pred: FloatArray, y: float, u: FloatArray, model: DiscreteModel
) -> tuple[FloatArray, float]:
    """One predictor step: ``x[k|k−1]``, ``y[k]``, ``u[k]`` → ``(x[k+1|k], e[k])``."""
    x_filt, e = correct(x_pred, y, model)
    return predict(x_filt, u, model), e


def filter_series(
    model: DiscreteModel, x0: FloatArray, y: FloatArray, u: FloatArray
) -> FilterResult:
    """Run the predictor over a series: ``y`` (N,) with NaN gaps, ``u`` (N, 4)."""
    return SeriesFilter(y, u).run(model, x0)


class SeriesFilter:
    """The predictor over one series, prepared once and run for many models.

    Stretches with measurements run the closed-loop recursion
    ``x⁺ = (F − K C) x + [G K] [u; y]``, gaps the open loop ``x⁺ = F x + G u``;
    each stretch is one vectorised :func:`~service.core.lsim.lsim2` call.
    """

    def __init__(self, y: FloatArray, u: FloatArray):
        self.y = np.asarray(y, dtype=float)
        self.u = np.asarray(u, dtype=float)
        if self.y.ndim != 1 or self.u.ndim != 2 or self.u.shape[0] != self.y.shape[0]:
            raise ValueError(f"y must be (N,) and u (N, m), got {self.y.shape} and {self.u.shape}")
        observed = np.isfinite(self.y)
        n = self.y.shape[0]
        edges = np.flatnonzero(np.diff(observed)) + 1
        self._stretches = [
            (int(start), int(stop), bool(observed[start]))
            for start, stop in zip(np.r_[0, edges], np.r_[edges, n], strict=True)
            if stop > start
        ]
        self._uy = np.column_stack([self.u, np.where(observed, self.y, 0.0)])

    def run(self, model: DiscreteModel, x0: FloatArray) -> FilterResult:
        if model.K is None:
            raise ValueError("the model has no Kalman gain")
        if model.G.shape[1] != self.u.shape[1]:
            raise ValueError(f"the model has {model.G.shape[1]} inputs, the data {self.u.shape[1]}")
        A_closed = model.F - np.outer(model.K, C_OUT)
        B_closed = np.hstack([model.G, model.K[:, None]])
        x = np.asarray(x0, dtype=float)
        if len(self._stretches) == 1 and self._stretches[0][2]:
            x_pred = lsim2(A_closed, B_closed, x, self._uy)
        else:
            x_pred = np.empty((self.y.shape[0] + 1, 2))
            x_pred[0] = x
            for start, stop, observed in self._stretches:
                if observed:
                    seg = lsim2(A_closed, B_closed, x, self._uy[start:stop])
                else:
                    seg = lsim2(model.F, model.G, x, self.u[start:stop])
                x_pred[start + 1 : stop + 1] = seg[1:]
                x = seg[-1]
        return FilterResult(x_pred=x_pred, innovations=self.y - x_pred[:-1, 0])


def filtered_states(model: DiscreteModel, result: FilterResult) -> FloatArray:
    """``x[k|k]`` for k = 0..N−1, shape (N, 2): the predictions with each innovation taken in."""
    e = np.nan_to_num(result.innovations, nan=0.0)
    return result.x_pred[:-1] + np.outer(e, model.filter_gain)
