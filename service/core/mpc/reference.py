"""The readable reference: eq. 2–8 as written, in cvxpy and Clarabel (see the package)."""

from __future__ import annotations

import threading
import warnings

import numpy as np

from service.core.heat_source import cost_weights
from service.core.horizon import HorizonInputs
from service.core.model import DiscreteModel
from service.core.mpc.condensed import FloatArray, Solution, heat_limit_kw
from service.core.mpc.settings import (
    FAILED,
    INACCURATE,
    OPTIMAL,
    SLACK_UNIT_K,
    TIME_LIMIT,
    MPCSettings,
)
from service.core.prices import hour_offsets, hour_rows


class ReferenceQP:
    """Eq. 2–8 in cvxpy, the readable reference: one problem for every house of a shape.

    Everything that differs between houses or steps is a Parameter: the
    model (``F``, ``G_h``), ``Qmax`` of each slot (a heat pump's falls with
    the outdoor temperature), the objective's scale, the cost of a kW of heat
    in each slot (``s dt w / COP``, prices and the heat source's COP
    included), the state, the
    disturbance term ``G_d d`` and the band (its lower limit with the
    back-off). Solves go one at a time, under :attr:`lock`, each from cold
    (no warm start: the solver would otherwise start from whichever house
    solved last).
    """

    def __init__(self, horizon: int, dt_h: float, weight: float, peak: bool = False):
        import cvxpy as cp  # here: cvxpy takes seconds to import

        n = horizon
        self.F = cp.Parameter((2, 2), name="F")
        self.G_heat = cp.Parameter(2, name="G_heat")
        self.q_max_kw = cp.Parameter(n, nonneg=True, name="q_max_kw")
        self.scale = cp.Parameter(nonneg=True, name="scale")
        self.cost_per_kw = cp.Parameter(n, name="cost_per_kw")
        self.x0 = cp.Parameter(2, name="x0")
        self.disturbance = cp.Parameter((n, 2), name="disturbance")
        self.low = cp.Parameter(n, name="t_low_c")
        self.high = cp.Parameter(n, name="t_up_c")
        self.q = cp.Variable(n, name="q_heat_kw")
        x = cp.Variable((n + 1, 2), name="x")
        slack = cp.Variable(n, nonneg=True, name="slack")  # in SLACK_UNIT_K
        ti = x[1:, 0]
        constraints = [
            x[0] == self.x0,
            x[1:] == x[:-1] @ self.F.T + cp.outer(self.q, self.G_heat) + self.disturbance,
            self.q >= 0.0,
            self.q <= self.q_max_kw,
            ti >= self.low - SLACK_UNIT_K * slack,
            ti <= self.high + SLACK_UNIT_K * slack,
        ]
        discomfort = weight * SLACK_UNIT_K**2 * cp.sum_squares(slack)
        objective = self.cost_per_kw @ self.q + self.scale * discomfort
        self.peak = peak
        if peak:  # the peak term: P ≥ every hour's mean electric power, at s · w_P per kW
            rows = int(np.ceil(n * dt_h)) + 1
            self.hours = cp.Parameter((rows, n), name="hours")
            self.held = cp.Parameter(rows, name="hours_held_kw")
            self.peak_cost = cp.Parameter(nonneg=True, name="peak_cost")
            peak_kw = cp.Variable(nonneg=True, name="peak_kw")
            constraints.append(self.hours @ self.q + self.held <= peak_kw)
            objective = objective + self.peak_cost * peak_kw
        self.problem = cp.Problem(cp.Minimize(objective), constraints)
        self.lock = threading.Lock()

    def solve(
        self,
        model: DiscreteModel,
        settings: MPCSettings,
        x0: FloatArray,
        disturbances: FloatArray,
        inputs: HorizonInputs,
    ) -> Solution:
        import cvxpy as cp

        options = {
            "tol_gap_abs": settings.tolerance,
            "tol_gap_rel": settings.tolerance,
            "tol_feas": settings.tolerance,
            "time_limit": settings.time_limit_s,
            "static_regularization_constant": 1e-8,
            "max_iter": 100,
        }
        with self.lock:
            self.F.value = model.F
            self.G_heat.value = model.G[:, 1]
            self.q_max_kw.value = heat_limit_kw(inputs, settings)
            self.scale.value = settings.objective_scale
            self.cost_per_kw.value = (
                settings.objective_scale
                * settings.dt_h
                * cost_weights(inputs.price_per_kwh, inputs.cop, settings.horizon)
            )
            self.x0.value = x0
            self.disturbance.value = disturbances @ model.G[:, [0, 2, 3]].T
            self.low.value = inputs.t_low_effective_c
            self.high.value = inputs.t_up_effective_c
            if self.peak:
                hours = hour_rows(inputs.start_s, settings.horizon, settings.dt_h)
                self.hours.value = hours if inputs.cop is None else hours / inputs.cop
                self.held.value = hour_offsets(self.hours.shape[0], inputs.peak_hour_used_kwh)
                weight = inputs.peak_weight_per_kw or 0.0
                self.peak_cost.value = settings.objective_scale * weight
            with warnings.catch_warnings():  # an inaccurate solve is the status below
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=cp.CLARABEL, warm_start=False, **options)
            status = {
                cp.OPTIMAL: OPTIMAL,
                cp.OPTIMAL_INACCURATE: INACCURATE,
                cp.USER_LIMIT: TIME_LIMIT,
            }.get(self.problem.status, FAILED)
            value = self.q.value
        return (None if value is None else np.asarray(value, dtype=float)), status
