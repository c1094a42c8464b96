"""The MPC of paper eq. 2–8: least energy, comfort first, 24 h ahead.

Over N slots of ``dt`` hours, from the filtered state ``x0 = x[k|k]``::

    min   Σ_j  dt Qh[j]  +  L (ε_lo[j]² + ε_up[j]²)
    s.t.  x[j+1] = F x[j] + G_h Qh[j] + G_d d[j],   x[0] = x0        (eq. 3)
          T_low[j] − ε_lo[j] ≤ Ti[j+1] ≤ T_up[j] + ε_up[j]           (eq. 4–6)
          0 ≤ Qh[j] ≤ Qmax,  ε ≥ 0                                    (eq. 7–8)

with ``d = [Ta, Qint, Isol]`` the forecast disturbances; the band of slot j
applies at its end. Future innovations are zero, so ``K e`` only enters
through ``x0``.

Units and scaling. Heating in kW, energy in kWh, temperatures in °C: the
paper's ``L = 1e8`` on watts per step becomes ``L = 1e8 / (1000 / dt) =
2.5e4`` kWh/K² here, the same priority (one kelvin of violation for one slot
costs as much as 25 MWh). The objective is then divided by ``Qmax · dt · N``
(the most energy a horizon can use) so that energy terms are of order one,
and the slacks are in units of 0.1 K. The paper's raw form (watts, kelvin,
``L = 1e8``) solved to ``optimal`` in 4 of 32 stress cases here (cold and hot
starts, −30 to 8 °C outside): 18 ``optimal_inaccurate``, 8 solver errors, 2
reported infeasible. The scaled form solves all 32 to ``optimal``. Clarabel's
static regularisation stays on at its default 1e-8: the Hessian is only
semi-definite (zero on heating and states), and the regularisation is what
keeps the KKT system quasi-definite; the scaled problem also solved with it
off, so nothing hangs on its exact value. Tolerances are Clarabel's default
1e-8, so that "least violation" is not blurred by the solver's own slack.

The problem is built once per model version with cvxpy Parameters for
``x0``, the disturbance term and the band (DPP, so cvxpy canonicalises once)
and re-solved each step. Solver outcomes are values: a failed or timed-out
solve returns a plan whose status says so and whose command is the safe
fallback of :func:`fallback_power_w`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Final

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from service.core.horizon import HorizonInputs
from service.core.lsim import lsim2
from service.core.model import Params3R2C

FloatArray = NDArray[np.float64]

PAPER_L_W: Final = 1e8
"""The paper's discomfort penalty, on heating in watts and slack in kelvin."""
SLACK_UNIT_K: Final = 0.1

OPTIMAL = "optimal"
INACCURATE = "inaccurate"
TIME_LIMIT = "time_limit"
FAILED = "solver_failed"
SAFE_COMMAND = "safe_command"
"""Fallback flag: the command is :func:`fallback_power_w`, not an optimum."""


@dataclass(frozen=True, slots=True)
class MPCSettings:
    horizon: int = 96
    dt_h: float = 0.25
    q_max_w: float = 3220.0
    penalty_l_w: float = PAPER_L_W
    time_limit_s: float = 2.0
    tolerance: float = 1e-8

    @property
    def comfort_weight(self) -> float:
        """``L`` in this module's units: kWh per K² per slot."""
        return self.penalty_l_w * self.dt_h / 1000.0


@dataclass(frozen=True, slots=True)
class Plan:
    """One MPC decision over the horizon (see DESIGN.md, "A plan")."""

    start_s: int
    x0: tuple[float, float]
    q_heat_w: FloatArray
    t_in_c: FloatArray
    t_low_c: FloatArray
    t_up_c: FloatArray
    status: str
    solve_time_s: float
    energy_kwh: float
    discomfort_kh: float
    parameter_version: str | None
    fallbacks: tuple[str, ...]

    @property
    def command_w(self) -> float:
        """The power to apply over the first slot."""
        return float(self.q_heat_w[0])

    def as_dict(self) -> dict[str, Any]:
        from service.io.timeseries import format_time

        return {
            "start": format_time(self.start_s),
            "x0": list(self.x0),
            "q_heat_w": [round(float(v), 3) for v in self.q_heat_w],
            "t_in_c": [round(float(v), 4) for v in self.t_in_c],
            "t_low_c": [float(v) for v in self.t_low_c],
            "t_up_c": [float(v) for v in self.t_up_c],
            "status": self.status,
            "solve_time_s": self.solve_time_s,
            "energy_kwh": self.energy_kwh,
            "discomfort_kh": self.discomfort_kh,
            "parameter_version": self.parameter_version,
            "fallbacks": list(self.fallbacks),
        }


def discomfort_kh(t_in_c: FloatArray, low: FloatArray, high: FloatArray, dt_h: float) -> float:
    """Kelvin-hours outside the band, each value standing for ``dt_h`` hours."""
    outside = np.maximum(low - t_in_c, 0.0) + np.maximum(t_in_c - high, 0.0)
    return float(outside.sum() * dt_h)


def fallback_power_w(
    params: Params3R2C, t_in_c: float, inputs: HorizonInputs, q_max_w: float
) -> float:
    """The safe command when no optimum is at hand: hold the lower limit plus 0.5 K.

    Below the band, full power; above its upper limit, none; inside it, or
    when the temperature is unknown, the steady-state power that keeps
    ``T_low + 0.5 K`` against the current outdoor temperature and internal
    gains through the model's total heat loss coefficient (sun ignored, so
    it errs warm).
    """
    low, high = float(inputs.t_low_c[0]), float(inputs.t_up_c[0])
    if t_in_c < low:
        return q_max_w
    if t_in_c > high:
        return 0.0
    ua_total = params.UAinf + params.UAie * params.UAea / (params.UAie + params.UAea)
    need_kw = ua_total * (low + 0.5 - float(inputs.t_out_c[0])) - float(inputs.q_int_w[0]) / 1000
    return float(np.clip(need_kw * 1000.0, 0.0, q_max_w))


class CompiledQP:
    """A DPP problem whose parameters enter only the constraints' right-hand side.

    cvxpy compiles the problem to Clarabel's standard form ``(P, c, A, b)``
    once; since the parameters here move only ``b``, each re-solve needs no
    more than ``b`` itself, which this class computes from the parameter
    values by the affine map it reads off cvxpy's own compilation, and hands
    to the same Clarabel solver object through ``update(b=…)``. That skips
    cvxpy's per-solve rebuilding of the constant ``P`` and ``A`` (most of its
    overhead on a problem this size).

    The map is found by probing ``get_problem_data`` with the parameters at
    zero, at ``i + 1`` and at ``(i + 1)²`` (entry ``i``): each row of ``b``
    must depend on at most one parameter entry, linearly. A fourth, random
    probe checks the map, and a solve of the ``typical`` instance against
    ``problem.solve()`` checks the whole path; if any check fails,
    :attr:`ready` is false and the caller solves through cvxpy.
    """

    def __init__(
        self,
        problem: cp.Problem,
        parameters: list[cp.Parameter],
        variable: cp.Variable,
        settings: dict[str, Any],
        typical: FloatArray,
    ):
        self.problem = problem
        self.parameters = parameters
        self.variable = variable
        self.size = sum(int(p.size) for p in parameters)
        self._settings = settings
        self._solver: Any = None
        self.ready = False
        try:
            self._compile(typical)
        except (cp.error.SolverError, ValueError, KeyError):
            self.ready = False

    def _set(self, values: FloatArray) -> None:
        offset = 0
        for p in self.parameters:
            p.value = values[offset : offset + p.size].reshape(p.shape)
            offset += p.size

    def _data(self, values: FloatArray) -> dict[str, Any]:
        self._set(values)
        data: dict[str, Any] = self.problem.get_problem_data(cp.CLARABEL)[0]
        return data

    def _compile(self, typical: FloatArray) -> None:
        import scipy.sparse as sp
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import dims_to_solver_cones

        index = np.arange(1.0, self.size + 1.0)
        base = self._data(np.zeros(self.size))
        b0 = np.array(base["b"], dtype=float)
        d1 = self._data(index)["b"] - b0
        d2 = self._data(index**2)["b"] - b0
        rows = np.flatnonzero(np.abs(d1) > 0)
        entry = np.rint(d2[rows] / d1[rows]).astype(int) - 1
        if np.any(entry < 0) or np.any(entry >= self.size):
            return
        coef = d1[rows] / (entry + 1)
        probe = np.random.default_rng(0).normal(20.0, 5.0, self.size)
        check = self._data(probe)
        expected = b0.copy()
        expected[rows] += coef * probe[entry]
        if not np.allclose(check["b"], expected, rtol=1e-12, atol=1e-9):
            return
        if (check["A"] != base["A"]).nnz or (check["P"] != base["P"]).nnz:
            return
        columns = np.flatnonzero(base["c"])
        if columns.size != self.variable.size:
            return
        self.b0, self.rows, self.entry, self.coef = b0, rows, entry, coef
        self.columns = columns
        self.P = sp.triu(base["P"]).tocsc()
        self.c = np.array(base["c"], dtype=float)
        self.A = sp.csc_matrix(base["A"])
        self.cones = dims_to_solver_cones(base["dims"])
        # The check must not depend on a time limit the caller chose.
        limited = self._settings
        self._settings = {**limited, "time_limit": float("inf")}
        try:
            ours, status = self.solve(typical)
            self._set(typical)
            self.problem.solve(solver=cp.CLARABEL, **self._settings)
        finally:
            self._settings = limited
            self._solver = None
        reference = self.variable.value
        self.ready = (
            status == OPTIMAL
            and reference is not None
            and bool(np.allclose(ours, np.ravel(reference), rtol=1e-6, atol=1e-6))
        )

    def solve(self, values: FloatArray) -> tuple[FloatArray, str]:
        """The variable's optimal value for the parameter values (flat), and the status."""
        import clarabel

        b = self.b0.copy()
        b[self.rows] += self.coef * values[self.entry]
        if self._solver is None:
            settings = clarabel.DefaultSettings()
            settings.verbose = False
            settings.presolve_enable = False  # presolve forbids data updates
            for key, value in self._settings.items():
                setattr(settings, key, value)
            self._solver = clarabel.DefaultSolver(self.P, self.c, self.A, b, self.cones, settings)
        else:
            self._solver.update(b=b)
        solution = self._solver.solve()
        status = {
            "Solved": OPTIMAL,
            "AlmostSolved": INACCURATE,
            "MaxTime": TIME_LIMIT,
        }.get(str(solution.status), FAILED)
        return np.asarray(solution.x)[self.columns], status


class MPC:
    """The paper's MPC for one parameter version: build once, :meth:`solve` each step."""

    def __init__(
        self,
        params: Params3R2C,
        settings: MPCSettings | None = None,
        version: str | None = None,
    ):
        self.params = params
        self.settings = settings or MPCSettings()
        self.version = version
        s = self.settings
        model = params.discretise(s.dt_h)
        self.F = model.F
        self.G_heat = model.G[:, 1]
        self.G_dist = model.G[:, [0, 2, 3]]
        n = s.horizon
        q_max_kw = s.q_max_w / 1000.0
        scale = 1.0 / (q_max_kw * s.dt_h * n)
        self.x0 = cp.Parameter(2, name="x0")
        self.disturbance = cp.Parameter((n, 2), name="disturbance")
        self.low = cp.Parameter(n, name="t_low_c")
        self.high = cp.Parameter(n, name="t_up_c")
        self.q = cp.Variable(n, name="q_heat_kw")
        self.x = cp.Variable((n + 1, 2), name="x")
        # One slack per slot serves both limits: the band is never inverted,
        # so at most one of the paper's ε1, ε2 is non-zero and Σ ε² is the same.
        self.slack = cp.Variable(n, nonneg=True, name="slack")
        ti = self.x[1:, 0]
        constraints = [
            self.x[0] == self.x0,
            self.x[1:] == self.x[:-1] @ self.F.T + cp.outer(self.q, self.G_heat) + self.disturbance,
            self.q >= 0.0,
            self.q <= q_max_kw,
            ti >= self.low - SLACK_UNIT_K * self.slack,
            ti <= self.high + SLACK_UNIT_K * self.slack,
        ]
        weight = s.comfort_weight * SLACK_UNIT_K**2
        objective = scale * (s.dt_h * cp.sum(self.q) + weight * cp.sum_squares(self.slack))
        self.problem = cp.Problem(cp.Minimize(objective), constraints)
        self._solver_options: dict[str, Any] = {
            "tol_gap_abs": s.tolerance,
            "tol_gap_rel": s.tolerance,
            "tol_feas": s.tolerance,
            "time_limit": s.time_limit_s,
            "static_regularization_constant": 1e-8,
            "max_iter": 100,
        }
        self.compiled = CompiledQP(
            self.problem,
            [self.x0, self.disturbance, self.low, self.high],
            self.q,
            self._solver_options,
            typical=np.concatenate(
                [[20.0, 15.0], np.zeros(2 * n), np.full(n, 20.0), np.full(n, 24.0)]
            ),
        )

    def solve(self, x0: FloatArray, inputs: HorizonInputs, *, via_cvxpy: bool = False) -> Plan:
        """Plan from the filtered state ``x0`` over ``inputs``; never raises on solver trouble.

        The re-solve goes through :class:`CompiledQP` when it is ready;
        ``via_cvxpy`` forces ``problem.solve()`` (the reference path).
        """
        s = self.settings
        if inputs.slots != s.horizon:
            raise ValueError(f"inputs: {inputs.slots} slots, the MPC plans {s.horizon}")
        x0 = np.asarray(x0, dtype=float)
        started = time.perf_counter()
        disturbance = inputs.disturbances() @ self.G_dist.T
        q_kw: FloatArray | None = None
        try:
            if self.compiled.ready and not via_cvxpy:
                values = np.concatenate([x0, disturbance.ravel(), inputs.t_low_c, inputs.t_up_c])
                q_kw, status = self.compiled.solve(values)
            else:
                q_kw, status = self._solve_cvxpy(x0, disturbance, inputs)
        except Exception:  # any solver trouble is a status, never an escape
            status = FAILED
        solve_time = time.perf_counter() - started
        fallbacks = list(inputs.fallbacks)
        if status in (OPTIMAL, INACCURATE) and q_kw is not None and np.isfinite(q_kw).all():
            q_w = np.clip(q_kw * 1000.0, 0.0, s.q_max_w)
        else:
            if status in (OPTIMAL, INACCURATE):
                status = FAILED
            fallbacks.append(SAFE_COMMAND)
            q_w = np.full(s.horizon, fallback_power_w(self.params, float(x0[0]), inputs, s.q_max_w))
        t_in = self.predict(x0, q_w, inputs)
        return Plan(
            start_s=inputs.start_s,
            x0=(float(x0[0]), float(x0[1])),
            q_heat_w=q_w,
            t_in_c=t_in,
            t_low_c=inputs.t_low_c,
            t_up_c=inputs.t_up_c,
            status=status,
            solve_time_s=solve_time,
            energy_kwh=float(q_w.sum() * s.dt_h / 1000.0),
            discomfort_kh=discomfort_kh(t_in, inputs.t_low_c, inputs.t_up_c, s.dt_h),
            parameter_version=self.version,
            fallbacks=tuple(fallbacks),
        )

    def _solve_cvxpy(
        self, x0: FloatArray, disturbance: FloatArray, inputs: HorizonInputs
    ) -> tuple[FloatArray | None, str]:
        self.x0.value = x0
        self.disturbance.value = disturbance
        self.low.value = inputs.t_low_c
        self.high.value = inputs.t_up_c
        self.problem.solve(solver=cp.CLARABEL, **self._solver_options)
        status = {
            cp.OPTIMAL: OPTIMAL,
            cp.OPTIMAL_INACCURATE: INACCURATE,
            cp.USER_LIMIT: TIME_LIMIT,
        }.get(self.problem.status, FAILED)
        value = self.q.value
        return (None if value is None else np.asarray(value, dtype=float)), status

    def predict(self, x0: FloatArray, q_heat_w: FloatArray, inputs: HorizonInputs) -> FloatArray:
        """``Ti`` at the end of each slot from ``x0`` under the heating ``q_heat_w``, open loop."""
        u = np.column_stack([q_heat_w / 1000.0, inputs.disturbances()])
        B = np.column_stack([self.G_heat, self.G_dist])
        return lsim2(self.F, B, np.asarray(x0, dtype=float), u)[1:, 0]
