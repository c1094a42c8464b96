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

The problem is compiled by cvxpy once for every house (once per horizon,
slot length and comfort weight), with
cvxpy Parameters for all that differs between houses and steps: the model,
``Qmax``, the state, the disturbance term and the band (DPP, see
:class:`QPTemplate`). A model version only fills numbers into that form,
and a step re-solves it. Solver outcomes are values: a failed or timed-out
solve returns a plan whose status says so and whose command is the safe
fallback of :func:`fallback_power_w`.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, Final

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from service.core.horizon import HorizonInputs
from service.core.lsim import lsim2
from service.core.model import Params3R2C

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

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
    parameter_version: int | None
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


@dataclass(frozen=True, slots=True)
class _Affine:
    """``y = y0``, plus ``coef · v[entry]`` on ``rows``: each entry of y follows one of v."""

    y0: FloatArray
    rows: IntArray
    entry: IntArray
    coef: FloatArray

    def __call__(self, v: FloatArray) -> FloatArray:
        y = self.y0.copy()
        y[self.rows] += self.coef * v[self.entry]
        return y

    def fixing(self, head: FloatArray) -> _Affine:
        """The map of the entries after ``head``, with the first ``len(head)`` fixed to it."""
        k = len(head)
        fixed = self.entry < k
        y0 = self.y0.copy()
        y0[self.rows[fixed]] += self.coef[fixed] * head[self.entry[fixed]]
        keep = ~fixed
        return _Affine(y0, self.rows[keep], self.entry[keep] - k, self.coef[keep])

    @staticmethod
    def probed(y1: FloatArray, y2: FloatArray, y3: FloatArray, size: int) -> _Affine | None:
        """The map from ``y`` at ``v = e, e², e³`` (``e = 2, 3, …``); None if ``y`` is not such.

        With ``y = y0 + coef·v[i]``: ``y(e²) − y(e) = coef (e² − e)`` and
        ``y(e³) − y(e²) = e · (y(e²) − y(e))``, which names ``i``.
        """
        d1, d2 = y2 - y1, y3 - y2
        rows = np.flatnonzero(d1 != 0.0)
        e = np.rint(d2[rows] / d1[rows])
        entry = e.astype(np.int64) - 2
        if np.any(entry < 0) or np.any(entry >= size):
            return None
        coef = d1[rows] / (e * e - e)
        y0 = y1.copy()
        y0[rows] -= coef * e
        return _Affine(y0, rows, entry, coef)


class QPTemplate:
    """The MPC's problem for one horizon, slot and weight, compiled once, shared by every house.

    Everything that differs between houses or steps is a cvxpy Parameter:
    the model (``F``, ``G_h``), ``Qmax``, the objective's scale, the state,
    the disturbances and the band. In Clarabel's standard form ``min ½ zᵀPz +
    cᵀz  s.t.  Az + s = b, s ∈ K`` the sparsity is then fixed and each stored
    entry of ``P``, ``c``, ``A`` and ``b`` is affine in at most one parameter
    entry. That map is read off cvxpy's own compilation (``get_problem_data``
    at three probes), checked against a fourth, random one, and the whole path
    against ``problem.solve()`` on a typical house; if a check fails,
    :attr:`ready` is false and every solve goes through cvxpy.

    A house's QP (:meth:`instance`) is then a few vector operations instead
    of a cvxpy compilation of its own (a hundredth of its time: a thousand houses'
    first slot could not afford it), and a step hands Clarabel only ``b``.
    """

    def __init__(self, horizon: int, dt_h: float, weight: float):
        n = horizon
        self.F = cp.Parameter((2, 2), name="F")
        self.G_heat = cp.Parameter(2, name="G_heat")
        self.q_max_kw = cp.Parameter(nonneg=True, name="q_max_kw")
        self.scale = cp.Parameter(nonneg=True, name="scale")
        self.x0 = cp.Parameter(2, name="x0")
        self.disturbance = cp.Parameter((n, 2), name="disturbance")
        self.low = cp.Parameter(n, name="t_low_c")
        self.high = cp.Parameter(n, name="t_up_c")
        self.q = cp.Variable(n, name="q_heat_kw")
        x = cp.Variable((n + 1, 2), name="x")
        # One slack per slot serves both limits: the band is never inverted,
        # so at most one of the paper's ε1, ε2 is non-zero and Σ ε² is the same.
        slack = cp.Variable(n, nonneg=True, name="slack")
        ti = x[1:, 0]
        constraints = [
            x[0] == self.x0,
            x[1:] == x[:-1] @ self.F.T + cp.outer(self.q, self.G_heat) + self.disturbance,
            self.q >= 0.0,
            self.q <= self.q_max_kw,
            ti >= self.low - SLACK_UNIT_K * slack,
            ti <= self.high + SLACK_UNIT_K * slack,
        ]
        energy = dt_h * cp.sum(self.q) + weight * SLACK_UNIT_K**2 * cp.sum_squares(slack)
        self.problem = cp.Problem(cp.Minimize(self.scale * energy), constraints)
        self.house_parameters = [self.F, self.G_heat, self.q_max_kw, self.scale]
        self.step_parameters = [self.x0, self.disturbance, self.low, self.high]
        self.house_size = sum(int(p.size) for p in self.house_parameters)
        self.size = self.house_size + sum(int(p.size) for p in self.step_parameters)
        self.lock = threading.Lock()  # the cvxpy problem is one object for every house
        try:
            failed = self._compile()
        except Exception as err:  # the fast path is an optimisation: never fatal
            failed = f"{type(err).__name__}: {err}"
        self.ready = failed is None
        if failed is not None:
            log.warning("MPC of %d slots: every solve goes through cvxpy (%s)", horizon, failed)

    def set(self, values: FloatArray) -> None:
        """Every parameter from one flat vector: the house's, then the step's."""
        offset = 0
        for p in (*self.house_parameters, *self.step_parameters):
            p.value = values[offset : offset + p.size].reshape(p.shape)
            offset += p.size

    def _data(self, values: FloatArray) -> dict[str, Any]:
        self.set(values)
        data: dict[str, Any] = self.problem.get_problem_data(cp.CLARABEL)[0]
        return data

    def _compile(self) -> str | None:
        """Read the map off cvxpy; None, or the check that failed."""
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import dims_to_solver_cones

        e = np.arange(2.0, self.size + 2.0)
        probes = [self._data(e**k) for k in (1, 2, 3)]
        check_values = np.random.default_rng(0).uniform(1.0, 30.0, self.size)
        check = self._data(check_values)
        self.patterns: dict[str, Any] = {}
        self.maps: dict[str, _Affine] = {}
        for name in ("P", "c", "A", "b"):
            stored = [_stored(d, name) for d in (*probes, check)]
            pattern = stored[0][0]
            if pattern is not None and not all(_same_sparsity(m, pattern) for m, _ in stored):
                return f"the sparsity of {name} moves with the parameters"
            values = [v for _, v in stored]
            found = _Affine.probed(values[0], values[1], values[2], self.size)
            if found is None:
                return f"{name} is not affine in one parameter entry at a time"
            if not np.allclose(found(check_values), values[3], rtol=1e-12, atol=1e-9):
                return f"{name} at a random probe is not what the map gives"
            if name != "b" and np.any(found.entry >= self.house_size):
                return f"{name} depends on a step's parameters"
            self.patterns[name], self.maps[name] = pattern, found
        self.cones = dims_to_solver_cones(probes[0]["dims"])
        self.columns = np.flatnonzero(probes[0]["c"])  # the heating's place in z
        if self.columns.size != self.q.size:
            return "the objective's c is not on the heating's columns alone"
        # The whole path, against cvxpy's own solve of a typical house.
        typical_house = np.array([0.95, 0.03, 0.01, 0.98, 0.05, 0.002, 3.0, 0.01])
        n = self.q.size
        typical_step = np.concatenate(
            [[20.0, 15.0], np.full(2 * n, -0.02), np.full(n, 20.0), np.full(n, 24.0)]
        )
        settings = {"static_regularization_constant": 1e-8, "max_iter": 100}
        ours, status = self.instance(typical_house, settings).solve(typical_step)
        self.set(np.concatenate([typical_house, typical_step]))
        self.problem.solve(solver=cp.CLARABEL, warm_start=False, **settings)
        reference = self.q.value
        if status != OPTIMAL or reference is None:
            return f"the typical house solved {status}, cvxpy {self.problem.status}"
        if not np.allclose(ours, np.ravel(reference), rtol=1e-6, atol=1e-6):
            return "the typical house's plan is not cvxpy's"
        return None

    def instance(self, house: FloatArray, settings: dict[str, Any]) -> CompiledQP:
        """The QP of one house: ``house`` is ``F`` (row by row), ``G_h``, ``Qmax``, the scale."""
        fixed = {name: m.fixing(house) for name, m in self.maps.items()}
        step = np.zeros(self.size - self.house_size)
        P = self.patterns["P"].copy()
        P.data = fixed["P"](step)
        A = self.patterns["A"].copy()
        A.data = fixed["A"](step)
        return CompiledQP(P, fixed["c"](step), A, fixed["b"], self.cones, self.columns, settings)


def _stored(data: dict[str, Any], name: str) -> tuple[Any, FloatArray]:
    """The sparse ``P`` (upper triangle, as Clarabel takes it) or ``A`` and its stored values;
    for the vectors ``c`` and ``b``, None and the vector."""
    import scipy.sparse as sp

    if name in ("c", "b"):
        return None, np.asarray(data[name], dtype=float)
    matrix = sp.triu(data[name]).tocsc() if name == "P" else sp.csc_matrix(data[name])
    return matrix, np.asarray(matrix.data, dtype=float)


def _same_sparsity(a: Any, b: Any) -> bool:
    return bool(np.array_equal(a.indices, b.indices) and np.array_equal(a.indptr, b.indptr))


_templates: dict[tuple[int, float, float], QPTemplate] = {}
_templates_lock = threading.Lock()


def qp_template(horizon: int, dt_h: float, weight: float) -> QPTemplate:
    """The shared :class:`QPTemplate` of these settings, compiled on first use (~0.1 s).

    Under a lock: the steps of many houses start at once, and each would
    otherwise compile (and keep) a template of its own.
    """
    key = (horizon, dt_h, weight)
    with _templates_lock:
        if key not in _templates:
            _templates[key] = QPTemplate(horizon, dt_h, weight)
        return _templates[key]


class CompiledQP:
    """One house's QP in Clarabel's form; a step only moves ``b`` (the state, forecast, band)."""

    def __init__(
        self,
        P: Any,
        c: FloatArray,
        A: Any,
        b: _Affine,
        cones: list[Any],
        columns: IntArray,
        settings: dict[str, Any],
    ):
        self.P, self.c, self.A, self.b = P, c, A, b
        self.cones, self.columns = cones, columns
        self._settings = settings
        self._solver: Any = None

    def solve(self, values: FloatArray) -> tuple[FloatArray, str]:
        """The heating (kW) for the step's parameter values (flat), and the status."""
        import clarabel

        b = self.b(values)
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
    """The paper's MPC for one parameter version: the shared form filled in, solved each step."""

    def __init__(
        self,
        params: Params3R2C,
        settings: MPCSettings | None = None,
        version: int | None = None,
    ):
        self.params = params
        self.settings = settings or MPCSettings()
        self.version = version
        s = self.settings
        model = params.discretise(s.dt_h)
        self.F = model.F
        self.G_heat = model.G[:, 1]
        self.G_dist = model.G[:, [0, 2, 3]]
        q_max_kw = s.q_max_w / 1000.0
        scale = 1.0 / (q_max_kw * s.dt_h * s.horizon)
        self.house = np.concatenate([self.F.ravel(), self.G_heat, [q_max_kw, scale]])
        self.template = qp_template(s.horizon, s.dt_h, s.comfort_weight)
        self._solver_options: dict[str, Any] = {
            "tol_gap_abs": s.tolerance,
            "tol_gap_rel": s.tolerance,
            "tol_feas": s.tolerance,
            "time_limit": s.time_limit_s,
            "static_regularization_constant": 1e-8,
            "max_iter": 100,
        }
        self.compiled = (
            self.template.instance(self.house, self._solver_options)
            if self.template.ready
            else None
        )

    @property
    def problem(self) -> cp.Problem:
        """The cvxpy problem (shared by every house with these settings)."""
        return self.template.problem

    def solve(self, x0: FloatArray, inputs: HorizonInputs, *, via_cvxpy: bool = False) -> Plan:
        """Plan from the filtered state ``x0`` over ``inputs``; never raises on solver trouble.

        The re-solve goes through :class:`CompiledQP` when the template is ready;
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
            if self.compiled is not None and not via_cvxpy:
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
        template = self.template
        step = [x0, disturbance.ravel(), inputs.t_low_c, inputs.t_up_c]
        with template.lock:
            template.set(np.concatenate([self.house, *step]))
            # Not warm-started: cvxpy would keep the solver (and its scaling)
            # of whichever house solved last.
            template.problem.solve(solver=cp.CLARABEL, warm_start=False, **self._solver_options)
            status = {
                cp.OPTIMAL: OPTIMAL,
                cp.OPTIMAL_INACCURATE: INACCURATE,
                cp.USER_LIMIT: TIME_LIMIT,
            }.get(template.problem.status, FAILED)
            value = template.q.value
        return (None if value is None else np.asarray(value, dtype=float)), status

    def predict(self, x0: FloatArray, q_heat_w: FloatArray, inputs: HorizonInputs) -> FloatArray:
        """``Ti`` at the end of each slot from ``x0`` under the heating ``q_heat_w``, open loop."""
        u = np.column_stack([q_heat_w / 1000.0, inputs.disturbances()])
        B = np.column_stack([self.G_heat, self.G_dist])
        return lsim2(self.F, B, np.asarray(x0, dtype=float), u)[1:, 0]
