"""The fast path: one house's DAQP workspace over its condensed QP, warm from step to step."""

from __future__ import annotations

from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from service.core.heat_source import cost_weights
from service.core.horizon import HorizonInputs
from service.core.mpc.condensed import CondensedQP, Solution
from service.core.mpc.settings import FAILED, OPTIMAL, TIME_LIMIT, MPCSettings
from service.core.mpc.shape import QPShape
from service.core.prices import hour_offsets, hour_rows

FloatArray = NDArray[np.float64]

_NO_BOUND: Final = 1e30
"""DAQP's infinity: a bound at or beyond it is no bound."""

_DAQP_STATUS: Final = {1: OPTIMAL, 2: OPTIMAL, -7: TIME_LIMIT}
"""DAQP's exit flags: 2 is optimal with soft rows violated; the rest are failures."""


_ACTIVE: Final = 1
_LOWER: Final = 2
"""DAQP's flags of a constraint in ``sense``: in the working set, at its lower bound."""

DAQP_SING_TOL: Final = 3.7e-11
"""DAQP's singularity tolerance (its ``sing_tol`` setting, daqp 0.11): a smaller pivot of its
factorisation is a singular row."""
PIVOT_MARGIN: Final = 4.0
"""How far above :data:`DAQP_SING_TOL` a soft row's pivot is held (:func:`regularisation`)."""


def regularisation(qp: CondensedQP, delta: float) -> float:
    """``δ`` for this model's QP: at least ``delta``, and enough that every soft comfort row
    keeps its pivot ``ρ δ / ‖Γᵢ‖²`` :data:`PIVOT_MARGIN` times above DAQP's tolerance.

    With every heating bound active and every soft row violated (a house far above
    its band), DAQP's pivot of soft row i is ``ρ δ / ‖Γᵢ‖²``; on a fast model whose
    rows grow long (a light house losing little heat) it fell below ``sing_tol``
    from row 57 on, and DAQP cycled (exit −2) at every step of that version. The
    pivot does not change with a row's scaling, only with ``δ``; raised this way,
    ``δ`` came out at 3.5–4.1e-6 on the re-fits of the failing run, against the
    default 1e-6 (the package's docstring: 1e-4 moves a loop's energy by 0.06 %).
    """
    longest = float((qp.gamma**2).sum(axis=1).max())
    return max(delta, PIVOT_MARGIN * DAQP_SING_TOL * longest / qp.soft_rho)


class FastSolver:
    """One house's DAQP workspace over its :class:`CondensedQP`, warm from step to step.

    The first solve (and the first after a failure or a :meth:`reset`) sets
    the problem up from cold, from an empty working set; later ones update
    only the bounds, and DAQP starts from the working set of the solve
    before. The workspace and the working set are this object's alone, so
    that a house's plans depend on its own problems only: of its
    :class:`QPShape` it reads the Hessian, which DAQP never writes. A working
    set borrowed from another house (once the shape's) gave a house the same
    working sets after the same number of iterations but a factorisation
    reached by another path, and so plans that differed from its own in the
    last bits (1e-12 kW on the passive house's first priced step); where the
    optimum is flat (a plan with prices) those bits grew into another run.

    Not ``resident``: the workspace (some 190 kB at N = 96, most of a
    house's memory) is dropped after each solve and only the working set is
    kept, as DAQP's ``sense`` flags (768 bytes); the next solve sets the
    workspace up from it, which DAQP then confirms in an iteration or two
    (about 1.5 ms, against 0.05 ms for a resident update and some 3 ms from
    cold).
    """

    def __init__(self, qp: CondensedQP, settings: MPCSettings, shape: QPShape):
        self.qp = qp
        n = qp.gamma.shape[0]
        self._resident = settings.resident
        delta = float(shape.hessian[0, 0])
        self.regularisation = regularisation(qp, delta)
        """``δ`` of this QP (:func:`regularisation`): the shape's, or more for a fast model."""
        self._hessian = shape.hessian
        if self.regularisation > delta:
            self._hessian = self.regularisation * np.eye(n)
        self._cost = np.full(n, qp.cost_per_kw)
        """The linear cost the workspace holds: ``s dt w`` (the package's docstring)."""
        self._cold = np.r_[np.zeros(n), np.full(n, 8)].astype(np.intc)  # 8: soft
        """DAQP's ``sense`` of an empty working set: the comfort rows soft, none active."""
        self._sense = self._cold.copy()
        self._rho = np.r_[np.zeros(n), np.full(n, qp.soft_rho)]
        self._time_limit_s = settings.time_limit_s
        self._scale, self._dt_h = settings.objective_scale, settings.dt_h
        # The bounds: heating first (simple bounds), then the comfort rows.
        self._upper = np.r_[np.full(n, qp.q_max_kw), np.zeros(n)]
        self._lower = np.zeros(2 * n)
        self._model: Any = None

    def reset(self) -> None:
        """Drop the workspace and the working set: the next solve starts from cold, as the
        first one did."""
        self._model = None
        self._sense = self._cold.copy()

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
        if inputs.q_heat_max_w is None:
            upper[:n] = qp.q_max_kw
        else:  # a heat pump's limit, at each slot's outdoor temperature
            np.minimum(inputs.q_heat_max_w / 1000.0, qp.q_max_kw, out=upper[:n])
        np.subtract(inputs.t_up_effective_c, free, out=upper[n:])
        np.subtract(inputs.t_low_effective_c, free, out=lower[n:])
        cost = qp.cost_per_kw * cost_weights(inputs.price_per_kwh, inputs.cop, n)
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
            # The last step's working set (kept alone, not resident) does not suit this
            # problem: once more from cold.
        if not self._resident:  # keep the working set alone
            assert info is not None
            self._sense = _working_set(self._sense, np.asarray(info["lam"]))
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
        a[n:, :n] = hours if inputs.cop is None else hours / inputs.cop  # electric kW
        a[n:, n] = -1.0
        # P unbounded above (DAQP reads ±1e30 as no bound), as in the reference: the first
        # hour's earlier energy can put its mean power above q_max whatever the plan does.
        q_max_kw = np.full(n, qp.q_max_kw)
        if inputs.q_heat_max_w is not None:
            q_max_kw = np.minimum(inputs.q_heat_max_w / 1000.0, qp.q_max_kw)
        upper = np.r_[q_max_kw, _NO_BOUND, inputs.t_up_effective_c - free, -held]
        lower = np.r_[np.zeros(n + 1), inputs.t_low_effective_c - free, np.full(m, -_NO_BOUND)]
        weights = cost_weights(inputs.price_per_kwh, inputs.cop, n)
        cost = np.r_[qp.cost_per_kw * weights, self._scale * weight]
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
