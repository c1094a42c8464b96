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
(the most energy a horizon can use) so that energy terms are of order one.
The paper's raw form (watts, kelvin, ``L = 1e8``) solved to ``optimal`` in 4
of 32 stress cases with Clarabel (cold and hot starts, −30 to 8 °C outside):
18 ``optimal_inaccurate``, 8 solver errors, 2 reported infeasible; the
scaled form solves all 32.

Two formulations of that one problem.

*The reference* (:class:`ReferenceQP`) is eq. 2–8 as written, in cvxpy, the
states as variables, one slack per slot for both limits (the band is never
inverted, so at most one of ε_lo, ε_up is non-zero), in units of 0.1 K, and
Clarabel at tolerances of 1e-8 with its static regularisation on (the
Hessian is zero on heating and states; the regularisation keeps the KKT
system quasi-definite). It is compiled once for every house (per horizon,
slot and weight) with cvxpy Parameters for all that differs between houses
and steps (DPP), and solved with no warm start, under a lock.

*The fast path* (:class:`CondensedQP`) eliminates the states. With
``h[k] = C Fᵏ G_h`` the heating's impulse response, ``Γ[j, i] = h[j − i]``
(i ≤ j) and the free response ``Ti⁰ = Φ x0 + Ψ vec(d)`` (``Φ[j] = C Fʲ⁺¹``,
``Ψ[j, i] = C Fʲ⁻ⁱ G_d``), ``Ti = Ti⁰ + Γ Qh`` and the problem is, in the
scaled objective (``s = 1 / (Qmax dt N)``)::

    min  s dt 1ᵀQh + ½ δ ‖Qh‖²  +  Σ_j  (ε_lo[j]² + ε_up[j]²) / (2ρ)
    s.t. 0 ≤ Qh ≤ Qmax,   T_low − Ti⁰ − ε_lo ≤ Γ Qh ≤ T_up − Ti⁰ + ε_up

which DAQP (a dual active-set solver) solves with the comfort rows declared
soft: its per-row quadratic soft weight ``1/(2ρ)`` with ``ρ = 1 / (2 s L)``
is the paper's penalty exactly, with no slack variables. DAQP needs a
positive definite Hessian; ``δ = 1e-6`` (per kW², against an energy cost of
``s dt`` ≈ 3e-3 per kW) keeps it so without moving the optimum: over a
two-day closed loop the energy moved by 6e-9 (relative), with ``δ = 1e-4``
by 0.06 %. A house's MPC keeps its DAQP workspace, so a step updates
only the bounds and starts from the last step's working set (7 iterations
a step in the median, against some 300 from cold). ``Γ``, ``Φ``, ``Ψ`` are
built once per model version; the Hessian ``δ I`` is one array for every
house of a horizon. Measured, 400 houses' MPCs in one process: 339 kB of
resident memory a house (Γ 74 kB, DAQP's workspace about 190 kB). With
``MPCSettings.resident`` off a house keeps only its working set (DAQP's
``sense`` flags) and the workspace is set up again at each solve, warm
from that set: 89 kB a house, for about 1.5 ms more a solve on a quiet
core (:class:`FastSolver`).

Every version is checked once, when its MPC is built: one representative
problem (:func:`representative_inputs`: from below the band, 0 ± 3 °C
outside, the setback ending after 7 h) is solved both ways; the fast path must use the same energy
(within 0.1 %) and no more discomfort (reference + 1e-3 Kh). On a
disagreement a warning names the check and that version solves through
the reference.

Measured (``heatmpc bench mpc``: 200 warm re-solves along a two-day closed
loop, every candidate on the same instances, a shared 2-core machine):
DAQP 0.20 ms in the median (p99 0.59 ms of wall clock, 0.34 ms of CPU),
against 1.99 ms for Clarabel on the sparse form, a tenth; DAQP's own solve
is about 0.1 ms of that, the rest the bounds' update through its Python
API. From 10 °C in weather 25 K colder, violations forced: 0.39 ms (CPU
p99 2.5 ms) against 3.7 ms. The energy was within 2e-6 (relative) and the
discomfort within 1e-7 Kh of Clarabel's at tolerances of 1e-10 on every
instance and on the 32 stress cases; Clarabel at its default 1e-8 was off
by up to 4e-4 there. PIQP agreed too, at 3.4 times Clarabel's time; OSQP
stopped at its iteration limit on most instances and proxsuite missed the
energy by up to 9 %. Building a version's MPC, its check included: 9.6 ms.

Beyond the paper, two optional inputs of :class:`HorizonInputs`, the same in
both formulations (each test checks one against the other):

- a back-off ``b[j] ≥ 0`` (K) raises the lower limit to
  ``T_low'[j] = min(T_low[j] + b[j], T_up[j])``, a chance constraint on the
  model's own errors (:mod:`service.core.backoff`); the plan reports that
  limit (``t_low_effective_c``) and judges its discomfort on the real band;
  a back-off of the upper limit (``backoff_up_k``) lowers it likewise, never
  below the lower one (``t_up_effective_c``);
- prices ``p[j]`` (NaN where unknown) weigh each slot's energy by
  ``w[j] = p[j] / p̄`` (``p̄`` the mean magnitude of the known prices,
  ``w = 1`` where unknown: those slots cost the typical known price), so the
  energy term ``s dt 1ᵀQh`` becomes ``s dt wᵀQh``: cost where prices are
  known, energy where not, with the comfort penalty's priority unchanged
  (:func:`service.core.prices.energy_weights`). Without prices ``w = 1``
  and the problem is the paper's, exactly;
- a peak weight ``w_P`` (``peak_weight_per_kw``, kWh of the energy term
  per kW) adds ``w_P · P`` with ``P ≥ M Qh + c``
  (:func:`service.core.prices.hour_rows`: each clock hour's mean power, kW;
  ``c`` the first hour's energy used before the horizon,
  ``peak_hour_used_kwh``), for tariffs that charge the month's highest
  hourly peaks. The reference gets the variable and the rows; the fast path
  the variable as an (n+1)-th unknown, bounded below by 0 alone as the
  reference's (the first hour's earlier energy can put that hour above
  ``Qmax``), with the rows hard, solved from cold
  (no workspace of its own, so the workspace stays the paper's QP: 7.7 ms
  in the median, p90 25 ms, over 60 solves on the shared machine, against
  0.19 ms warm without the term); the plan reports its peak hour
  (``peak_kw``). Without it (None) neither path has the variable: the
  paper's problem. ``w_P`` is in the energy term's units, so with prices it
  is kWh at the horizon's typical price: ``w_P = 2`` trades 2 kWh of energy
  for 1 kW less peak.

Solver outcomes are values: a failed or timed-out solve (either path, each
with ``time_limit_s``) returns a plan whose status says so and whose command
is the safe fallback of :func:`fallback_power_w`.
"""

from __future__ import annotations

import logging
import threading
import time
import warnings
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from service.core.horizon import HorizonInputs
from service.core.localtime import format_time
from service.core.lsim import lsim2
from service.core.model import DiscreteModel, Params3R2C
from service.core.prices import energy_weights, hour_offsets, hour_rows, slot_cost

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

PAPER_L_W: Final = 1e8
"""The paper's discomfort penalty, on heating in watts and slack in kelvin."""
SLACK_UNIT_K: Final = 0.1
"""The reference's slack unit, kelvin."""
HEATING_REGULARISATION: Final = 1e-6
"""``δ`` of the fast path: ½ δ ‖Qh‖² in the scaled objective, Qh in kW."""
ENERGY_AGREEMENT_REL: Final = 1e-3
"""The check: the fast path's energy within 0.1 % of the reference's (or 1 Wh)."""
DISCOMFORT_AGREEMENT_KH: Final = 1e-3
"""The check: the fast path's discomfort at most this above the reference's."""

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
    """Clarabel's gap and feasibility tolerances, on the reference path."""
    regularisation: float = HEATING_REGULARISATION
    """``δ`` of the fast path (module docstring)."""
    resident: bool = True
    """The fast path keeps its DAQP workspace (some 190 kB at N = 96) from step to step;
    without, it keeps only the working set and sets the workspace up at each solve
    (about 1.5 ms more, :class:`FastSolver`)."""

    @property
    def comfort_weight(self) -> float:
        """``L`` in this module's units: kWh per K² per slot."""
        return self.penalty_l_w * self.dt_h / 1000.0

    @property
    def objective_scale(self) -> float:
        """``s = 1 / (Qmax dt N)``: the most energy a horizon can use weighs one."""
        return 1.0 / (self.q_max_w / 1000.0 * self.dt_h * self.horizon)


@dataclass(frozen=True, slots=True)
class Plan:
    """One MPC decision over the horizon (see docs/design.md, "A plan")."""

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
    detail: str = ""
    """Why the solver failed, when it raised; the caller logs it (once, not every slot)."""
    t_low_effective_c: FloatArray | None = None
    """The lower limit the plan held, with the back-off (°C); None without one."""
    t_up_effective_c: FloatArray | None = None
    """The upper limit the plan held, with its back-off (°C); None without one."""
    cost: float | None = None
    """``Σ p[j] dt Qh[j]`` over the slots with a known price; None without prices."""
    peak_kw: float | None = None
    """The plan's highest hourly mean power (kW, ``max M Qh``); None without the peak term."""

    @property
    def command_w(self) -> float:
        """The power to apply over the first slot."""
        return float(self.q_heat_w[0])

    def as_dict(self) -> dict[str, Any]:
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
        } | self._beyond_paper()

    def _beyond_paper(self) -> dict[str, Any]:
        """The keys of the optional inputs, present only when the plan had them."""
        out: dict[str, Any] = {}
        if self.t_low_effective_c is not None:
            out["t_low_effective_c"] = [round(float(v), 4) for v in self.t_low_effective_c]
        if self.t_up_effective_c is not None:
            out["t_up_effective_c"] = [round(float(v), 4) for v in self.t_up_effective_c]
        if self.cost is not None:
            out["cost"] = self.cost
        if self.peak_kw is not None:
            out["peak_kw"] = self.peak_kw
        return out


def _peak_kw(inputs: HorizonInputs, q_heat_w: FloatArray, dt_h: float) -> float:
    """The plan's highest hourly mean power (kW), the first hour's earlier energy included."""
    hours = hour_rows(inputs.start_s, q_heat_w.shape[0], dt_h)
    held = hour_offsets(hours.shape[0], inputs.peak_hour_used_kwh)
    return float((hours @ q_heat_w / 1000.0 + held).max())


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
class CondensedQP:
    """The fast path's QP of one model version (module docstring): ``Ti = Ti⁰ + Γ Qh``.

    ``gamma`` (N, N) is ``Γ``, in K per kW; the free response ``Ti⁰`` (°C)
    is ``Φ x0 + Ψ vec(d)``, with ``d`` the (N, 3) disturbances row by row,
    kept as its generators: ``phi`` (N, 2), the rows ``C Fᵏ`` (k = 1..N), and
    ``impulse_dist`` (N, 3), ``C Fᵏ G_d`` (k = 0..N−1). ``Ψ`` is lower
    block-Toeplitz in them, so ``Ψ vec(d)`` is a causal convolution, and
    the (N, 3N) matrix (220 kB at N = 96, most of a house's memory) is
    never stored. ``cost_per_kw`` is ``s dt``, and ``soft_rho`` the ``ρ``
    of DAQP's soft comfort rows.
    """

    gamma: FloatArray
    phi: FloatArray
    impulse_dist: FloatArray
    cost_per_kw: float
    soft_rho: float
    q_max_kw: float

    @staticmethod
    def of(model: DiscreteModel, settings: MPCSettings) -> CondensedQP:
        """``Γ``, ``Φ`` and ``Ψ`` from the powers ``C Fᵏ`` of the discrete model."""
        n = settings.horizon
        powers = np.empty((n + 1, 2))  # C Fᵏ, k = 0..N
        row = np.array([1.0, 0.0])
        for k in range(n + 1):
            powers[k] = row
            row = row @ model.F
        impulse_heat = powers[:n] @ model.G[:, 1]  # h[k] = C Fᵏ G_h
        impulse_dist = powers[:n] @ model.G[:, [0, 2, 3]]  # C Fᵏ G_d, (N, 3)
        lag = np.arange(n)[:, None] - np.arange(n)[None, :]
        causal = lag >= 0
        gamma = np.where(causal, impulse_heat[np.maximum(lag, 0)], 0.0)
        scale = settings.objective_scale
        return CondensedQP(
            gamma=gamma,
            phi=powers[1:].copy(),
            impulse_dist=impulse_dist,
            cost_per_kw=scale * settings.dt_h,
            soft_rho=1.0 / (2.0 * scale * settings.comfort_weight),
            q_max_kw=settings.q_max_w / 1000.0,
        )

    def free_response(self, x0: FloatArray, disturbances: FloatArray) -> FloatArray:
        """``Ti⁰`` (N,): the indoor temperature at the end of each slot without heating.

        ``Ti⁰[k] = C Fᵏ⁺¹ x0 + Σⱼ Σ_{m≤k} C Fᵏ⁻ᵐ G_d[:, j] d[m, j]``.
        """
        n = self.phi.shape[0]
        response = self.phi @ x0
        for j in range(self.impulse_dist.shape[1]):
            response += np.convolve(self.impulse_dist[:, j], disturbances[:, j])[:n]
        return response


Solution = tuple[FloatArray | None, str]
"""The heating in kW (None without one), and the status."""


_NO_BOUND: Final = 1e30
"""DAQP's infinity: a bound at or beyond it is no bound."""

_DAQP_STATUS: Final = {1: OPTIMAL, 2: OPTIMAL, -7: TIME_LIMIT}
"""DAQP's exit flags: 2 is optimal with soft rows violated; the rest are failures."""


_HESSIANS: dict[tuple[int, float], FloatArray] = {}
_HESSIANS_GUARD = threading.Lock()


def _hessian(n: int, regularisation: float) -> FloatArray:
    """``δ I`` (N, N), one array for every house of a horizon: DAQP holds a reference to
    the Hessian it was set up with (74 kB at N = 96) and only reads it."""
    key = (n, regularisation)
    with _HESSIANS_GUARD:
        hessian = _HESSIANS.get(key)
        if hessian is None:
            hessian = _HESSIANS[key] = regularisation * np.eye(n)
        return hessian


_TYPICAL: dict[tuple[int, float], NDArray[np.intc]] = {}
"""The working set of the last house's first solve (its MPC's check, on the same
representative problem for every house): the next house starts from it, a few
iterations instead of some 300 from cold."""

_ACTIVE: Final = 1
_LOWER: Final = 2
"""DAQP's flags of a constraint in ``sense``: in the working set, at its lower bound."""


class FastSolver:
    """One house's DAQP workspace over its :class:`CondensedQP`, warm from step to step.

    The first solve (and the first after a failure) sets the problem up from
    cold; later ones update only the bounds, and DAQP starts from the working
    set of the solve before. The workspace is this object's alone.

    Not ``resident``: the workspace (some 190 kB at N = 96, most of a
    house's memory) is dropped after each solve and only the working set is
    kept, as DAQP's ``sense`` flags (768 bytes); the next solve sets the
    workspace up from it, which DAQP then confirms in an iteration or two
    (about 1.5 ms, against 0.05 ms for a resident update and some 3 ms from
    cold).
    """

    def __init__(self, qp: CondensedQP, settings: MPCSettings):
        self.qp = qp
        n = qp.gamma.shape[0]
        self._resident = settings.resident
        self._hessian = _hessian(n, settings.regularisation)
        self._cost = np.full(n, qp.cost_per_kw)
        """The linear cost the workspace holds: ``s dt w`` (module docstring)."""
        self._key = (n, settings.regularisation)
        self._sense = np.r_[np.zeros(n), np.full(n, 8)].astype(np.intc)  # 8: soft
        with _HESSIANS_GUARD:  # the first solve starts where the last house's first ended
            typical = _TYPICAL.get(self._key)
        if typical is not None:
            self._sense = typical.copy()
        self._first = True
        self._rho = np.r_[np.zeros(n), np.full(n, qp.soft_rho)]
        self._time_limit_s = settings.time_limit_s
        self._scale, self._dt_h = settings.objective_scale, settings.dt_h
        # The bounds: heating first (simple bounds), then the comfort rows.
        self._upper = np.r_[np.full(n, qp.q_max_kw), np.zeros(n)]
        self._lower = np.zeros(2 * n)
        self._model: Any = None

    def solve(self, x0: FloatArray, disturbances: FloatArray, inputs: HorizonInputs) -> Solution:
        import daqp

        qp = self.qp
        free = qp.free_response(x0, disturbances)
        if not np.isfinite(free).all():
            return None, FAILED  # a state or forecast that is not a number
        n = free.shape[0]
        if inputs.peak_weight_per_kw is not None:
            return self._solve_with_peak(free, inputs, inputs.peak_weight_per_kw)
        upper, lower = self._upper, self._lower
        np.subtract(inputs.t_up_effective_c, free, out=upper[n:])
        np.subtract(inputs.t_low_effective_c, free, out=lower[n:])
        cost = qp.cost_per_kw * energy_weights(inputs.price_per_kwh, n)
        fresh = self._model is None
        while True:
            if self._model is None:
                model = daqp.Model()
                model.settings = {"time_limit": self._time_limit_s}
                # DAQP reads the working set to start from in ``sense`` (and writes to it).
                sense = self._sense.copy()
                if model.setup(self._hessian, cost, qp.gamma, upper, lower, sense)[0] >= 0:
                    model.soft_weights(rho_l=self._rho, rho_u=self._rho)
                    self._model = model
            elif np.array_equal(cost, self._cost):
                self._model.update(bupper=upper, blower=lower)
            else:
                self._model.update(f=cost, bupper=upper, blower=lower)
            status, q_kw, info = FAILED, None, None
            if self._model is not None:
                self._cost = cost
                q_kw, _, flag, info = self._model.solve()
                status = _DAQP_STATUS.get(int(flag), FAILED)
            if status == OPTIMAL:
                break
            self._model = None  # the next step starts afresh, not from this working set
            warm = bool((self._sense & _ACTIVE).any())
            self._sense[:] &= ~(_ACTIVE | _LOWER)
            if not (fresh and warm):
                return None, status
            # A working set borrowed (another house's, or the last step's) that does not
            # suit this problem: once more from cold.
        if self._first or not self._resident:
            assert info is not None
            working = _working_set(self._sense, np.asarray(info["lam"]))
            if self._first:  # the next house's first solve starts from this one's
                with _HESSIANS_GUARD:
                    _TYPICAL[self._key] = working
                self._first = False
            if not self._resident:  # keep the working set alone
                self._sense = working
                self._model = None
        return np.asarray(q_kw, dtype=float), status

    def _solve_with_peak(self, free: FloatArray, inputs: HorizonInputs, weight: float) -> Solution:
        """The QP with the peak ``P`` as an (n+1)-th unknown, ``M Qh − P ≤ −c`` hard, from cold.

        Its own problem, not the workspace's: that stays the paper's QP.
        """
        import daqp

        qp = self.qp
        n = free.shape[0]
        hours = hour_rows(inputs.start_s, n, self._dt_h)
        m = hours.shape[0]
        held = hour_offsets(m, inputs.peak_hour_used_kwh)
        a = np.zeros((n + m, n + 1))
        a[:n, :n] = qp.gamma
        a[n:, :n] = hours
        a[n:, n] = -1.0
        # P unbounded above (DAQP reads ±1e30 as no bound), as in the reference: the first
        # hour's earlier energy can put its mean power above q_max whatever the plan does.
        upper = np.r_[np.full(n, qp.q_max_kw), _NO_BOUND, inputs.t_up_effective_c - free, -held]
        lower = np.r_[np.zeros(n + 1), inputs.t_low_effective_c - free, np.full(m, -_NO_BOUND)]
        cost = np.r_[qp.cost_per_kw * energy_weights(inputs.price_per_kwh, n), self._scale * weight]
        sense = np.r_[np.zeros(n + 1), np.full(n, 8), np.zeros(m)].astype(np.intc)
        rho = np.r_[np.zeros(n + 1), np.full(n, qp.soft_rho), np.zeros(m)]
        model = daqp.Model()
        model.settings = {"time_limit": self._time_limit_s}
        hessian = self._hessian[0, 0] * np.eye(n + 1)
        if model.setup(hessian, cost, a, upper, lower, sense)[0] < 0:
            return None, FAILED
        model.soft_weights(rho_l=rho, rho_u=rho)
        z, _, flag, _ = model.solve()
        status = _DAQP_STATUS.get(int(flag), FAILED)
        if status != OPTIMAL:
            return None, status
        return np.asarray(z, dtype=float)[:n], status


def _working_set(sense: NDArray[np.intc], lam: FloatArray) -> NDArray[np.intc]:
    """``sense`` with DAQP's working set of a solve: ``λ ≠ 0`` active, ``λ < 0`` at its lower."""
    out = sense & ~(_ACTIVE | _LOWER)
    out[lam != 0] |= _ACTIVE
    out[lam < 0] |= _LOWER
    return out.astype(np.intc)


class ReferenceQP:
    """Eq. 2–8 in cvxpy, the readable reference: one problem for every house with these settings.

    Everything that differs between houses or steps is a Parameter: the
    model (``F``, ``G_h``), ``Qmax``, the objective's scale, the cost of a
    kW in each slot (``s dt w``, prices included), the state, the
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
        self.q_max_kw = cp.Parameter(nonneg=True, name="q_max_kw")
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
        if peak:  # the peak term: P ≥ every hour's mean power, at s · w_P per kW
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
            self.q_max_kw.value = settings.q_max_w / 1000.0
            self.scale.value = settings.objective_scale
            self.cost_per_kw.value = (
                settings.objective_scale
                * settings.dt_h
                * energy_weights(inputs.price_per_kwh, settings.horizon)
            )
            self.x0.value = x0
            self.disturbance.value = disturbances @ model.G[:, [0, 2, 3]].T
            self.low.value = inputs.t_low_effective_c
            self.high.value = inputs.t_up_effective_c
            if self.peak:
                self.hours.value = hour_rows(inputs.start_s, settings.horizon, settings.dt_h)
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


_references: dict[tuple[int, float, float, bool], ReferenceQP] = {}
_references_lock = threading.Lock()


def reference_qp(settings: MPCSettings, peak: bool = False) -> ReferenceQP:
    """The shared :class:`ReferenceQP` of these settings, compiled on first use.

    Under a lock: the steps of many houses start at once, and each would
    otherwise compile (and keep) a problem of its own.
    """
    key = (settings.horizon, settings.dt_h, settings.comfort_weight, peak)
    with _references_lock:
        if key not in _references:
            _references[key] = ReferenceQP(*key)
        return _references[key]


def representative_inputs(settings: MPCSettings) -> tuple[FloatArray, HorizonInputs]:
    """The check's problem: from 15 °C (envelope 12 °C), 0 °C ± 3 K outside, no sun, 300 W
    of gains, the band 16–24 °C for the first 7 h and 20–24 °C after: the violation is
    forced at first, then the least energy keeps the band."""
    n = settings.horizon
    hours = settings.dt_h * np.arange(n)
    low = np.where(hours < 7.0, 16.0, 20.0)
    inputs = HorizonInputs(
        start_s=0,
        t_out_c=-3.0 * np.cos(2.0 * np.pi * (hours - 3.0) / 24.0),
        ghi_wm2=np.zeros(n),
        q_int_w=np.full(n, 300.0),
        t_low_c=low,
        t_up_c=np.full(n, 24.0),
    )
    return np.array([15.0, 12.0]), inputs


def disagreement(fast: Plan, reference: Plan) -> str | None:
    """Which check the fast plan fails against the reference's, or None.

    Asked only where the reference solved: the energy within
    :data:`ENERGY_AGREEMENT_REL` (relative, or 1e-3 kWh), the discomfort at most
    :data:`DISCOMFORT_AGREEMENT_KH` above the reference's.
    """
    if fast.status != OPTIMAL:
        return f"the fast path solved {fast.status}"
    gap_kwh = abs(fast.energy_kwh - reference.energy_kwh)
    if gap_kwh > max(ENERGY_AGREEMENT_REL * reference.energy_kwh, 1e-3):
        return (
            f"energy: {fast.energy_kwh:.4f} kWh against the reference's "
            f"{reference.energy_kwh:.4f} kWh, beyond {ENERGY_AGREEMENT_REL:.1%}"
        )
    if fast.cost is not None and reference.cost is not None:
        gap = abs(fast.cost - reference.cost)
        if gap > ENERGY_AGREEMENT_REL * abs(reference.cost) + 1e-6:
            return f"cost: {fast.cost:.4f} against the reference's {reference.cost:.4f}"
    if fast.discomfort_kh > reference.discomfort_kh + DISCOMFORT_AGREEMENT_KH:
        return (
            f"discomfort: {fast.discomfort_kh:.4f} Kh against the reference's "
            f"{reference.discomfort_kh:.4f} Kh"
        )
    return None


class MPC:
    """The paper's MPC for one parameter version: the fast path, checked against the reference."""

    def __init__(
        self,
        params: Params3R2C,
        settings: MPCSettings | None = None,
        version: int | None = None,
    ):
        self.params = params
        self.settings = settings or MPCSettings()
        self.version = version
        self.model = params.discretise(self.settings.dt_h)
        self.F = self.model.F
        self.G_heat = self.model.G[:, 1]
        self.G_dist = self.model.G[:, [0, 2, 3]]
        self.reference = reference_qp(self.settings)
        self.fast = FastSolver(CondensedQP.of(self.model, self.settings), self.settings)
        self.via_reference = False
        self.check_failed: str | None = None
        """The check that failed when this version was built, if one did."""
        x0, inputs = representative_inputs(self.settings)
        reference = self.solve(x0, inputs, via_reference=True)
        if reference.status != OPTIMAL:  # nothing to judge by: the fast path stays
            self.check_failed = f"the reference solved {reference.status}"
        else:
            self.check_failed = disagreement(self.solve(x0, inputs), reference)
            self.via_reference = self.check_failed is not None
        if self.check_failed is not None:
            log.warning(
                "MPC %s: the check against the reference failed (%s)%s",
                version,
                self.check_failed,
                "; this version solves through the reference" if self.via_reference else "",
            )

    def solve(self, x0: FloatArray, inputs: HorizonInputs, *, via_reference: bool = False) -> Plan:
        """Plan from the filtered state ``x0`` over ``inputs``; never raises on solver trouble.

        The fast path, unless the version's check failed or ``via_reference``
        asks for the cvxpy reference.
        """
        s = self.settings
        if inputs.slots != s.horizon:
            raise ValueError(f"inputs: {inputs.slots} slots, the MPC plans {s.horizon}")
        x0 = np.asarray(x0, dtype=float)
        started = time.perf_counter()
        disturbances = inputs.disturbances()
        q_kw: FloatArray | None = None
        detail = ""
        try:
            if via_reference or self.via_reference:
                reference = self.reference
                if inputs.peak_weight_per_kw is not None:  # the reference with the peak term
                    reference = reference_qp(s, peak=True)
                q_kw, status = reference.solve(self.model, s, x0, disturbances, inputs)
            else:
                q_kw, status = self.fast.solve(x0, disturbances, inputs)
        except Exception as err:  # any solver trouble is a status, never an escape
            log.debug("MPC %s: the solver raised", self.version, exc_info=True)
            status, detail = FAILED, f"{type(err).__name__}: {err}"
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
            detail=detail,
            t_low_effective_c=None if inputs.backoff_k is None else inputs.t_low_effective_c,
            t_up_effective_c=None if inputs.backoff_up_k is None else inputs.t_up_effective_c,
            cost=slot_cost(inputs.price_per_kwh, q_w, s.dt_h),
            peak_kw=None if inputs.peak_weight_per_kw is None else _peak_kw(inputs, q_w, s.dt_h),
        )

    def predict(self, x0: FloatArray, q_heat_w: FloatArray, inputs: HorizonInputs) -> FloatArray:
        """``Ti`` at the end of each slot from ``x0`` under the heating ``q_heat_w``, open loop."""
        u = np.column_stack([q_heat_w / 1000.0, inputs.disturbances()])
        B = np.column_stack([self.G_heat, self.G_dist])
        return lsim2(self.F, B, np.asarray(x0, dtype=float), u)[1:, 0]
