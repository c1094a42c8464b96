"""The MPC's QP written straight into Clarabel's standard form: the baseline.

The same problem as :class:`service.core.mpc.MPC` (same scaling, same
single slack per slot), built by hand with the states as variables and
solved through Clarabel's own Python API, the data built once and only the
right-hand side updated between solves: the floor for this problem. It
also serves the tests as an independently written formulation.

Clarabel's form: ``min ½ zᵀ P z + cᵀ z`` s.t. ``A z + s = b``, ``s ∈ K``, with
``z = [Qh (N, kW), x (N+1, 2), ε (N)]``.
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from service.core.horizon import HorizonInputs
from service.core.model import Params3R2C
from service.core.mpc import SLACK_UNIT_K, MPCSettings

FloatArray = NDArray[np.float64]


class DirectClarabelMPC:
    def __init__(self, params: Params3R2C, settings: MPCSettings | None = None):
        s = self.settings = settings or MPCSettings()
        n = s.horizon
        model = params.discretise(s.dt_h)
        self.G_dist = model.G[:, [0, 2, 3]]
        q_max_kw = s.q_max_w / 1000.0
        scale = 1.0 / (q_max_kw * s.dt_h * n)
        self.n = n
        nq, nx, ne = n, 2 * (n + 1), n
        self.iq, self.ix, self.ie = 0, nq, nq + nx
        size = nq + nx + ne

        def x_col(j: int, i: int) -> int:
            return self.ix + 2 * j + i

        weight = s.comfort_weight * SLACK_UNIT_K**2
        P = sp.diags(np.r_[np.zeros(nq + nx), np.full(ne, 2.0 * scale * weight)], format="csc")
        self.c = np.r_[np.full(nq, scale * s.dt_h), np.zeros(nx + ne)]
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []

        def put(r: int, c: int, v: float) -> None:
            rows.append(r)
            cols.append(c)
            vals.append(v)

        # Equalities: x0, then the dynamics, 2 rows per step.
        put(0, x_col(0, 0), 1.0)
        put(1, x_col(0, 1), 1.0)
        for j in range(n):
            for i in range(2):
                r = 2 + 2 * j + i
                put(r, x_col(j + 1, i), 1.0)
                put(r, x_col(j, 0), -model.F[i, 0])
                put(r, x_col(j, 1), -model.F[i, 1])
                put(r, self.iq + j, -model.G[i, 1])
        r0 = 2 + 2 * n
        for j in range(n):
            put(r0 + j, self.iq + j, -1.0)  # −Qh ≤ 0
            put(r0 + n + j, self.iq + j, 1.0)  # Qh ≤ Qmax
            put(r0 + 2 * n + j, self.ie + j, -1.0)  # −ε ≤ 0
            put(r0 + 3 * n + j, x_col(j + 1, 0), -1.0)  # low − Ti − 0.1 ε ≤ 0
            put(r0 + 3 * n + j, self.ie + j, -SLACK_UNIT_K)
            put(r0 + 4 * n + j, x_col(j + 1, 0), 1.0)  # Ti − 0.1 ε ≤ high
            put(r0 + 4 * n + j, self.ie + j, -SLACK_UNIT_K)
        m = r0 + 5 * n
        self.A = sp.csc_matrix((vals, (rows, cols)), shape=(m, size))
        self.P = sp.triu(P, format="csc")
        self.cones = [clarabel.ZeroConeT(r0), clarabel.NonnegativeConeT(5 * n)]
        self.b = np.zeros(m)
        self.b[r0 + n : r0 + 2 * n] = q_max_kw
        self.r0 = r0
        settings_ = clarabel.DefaultSettings()
        settings_.verbose = False
        settings_.presolve_enable = False  # keeps the data updatable between solves
        settings_.tol_gap_abs = settings_.tol_gap_rel = settings_.tol_feas = s.tolerance
        settings_.time_limit = s.time_limit_s
        self._settings = settings_
        self._solver: clarabel.DefaultSolver | None = None

    def solve(self, x0: FloatArray, inputs: HorizonInputs) -> tuple[FloatArray, str, float]:
        """``(q_heat_w (N,), status, objective)`` for one instance."""
        n, r0, b = self.n, self.r0, self.b
        b[0:2] = x0
        b[2:r0] = (inputs.disturbances() @ self.G_dist.T).ravel()
        b[r0 + 3 * n : r0 + 4 * n] = -inputs.t_low_c
        b[r0 + 4 * n : r0 + 5 * n] = inputs.t_up_c
        if self._solver is None:
            self._solver = clarabel.DefaultSolver(
                self.P, self.c, self.A, b, self.cones, self._settings
            )
        else:
            self._solver.update(b=b)
        solution = self._solver.solve()
        q_w = np.asarray(solution.x[self.iq : self.iq + n]) * 1000.0
        return q_w, str(solution.status), float(solution.obj_val)
