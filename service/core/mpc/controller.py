"""The MPC of one parameter version: the fast path, checked against the reference."""

from __future__ import annotations

import logging
import time

import numpy as np
from numpy.typing import NDArray

from service.core.horizon import HorizonInputs
from service.core.lsim import lsim2
from service.core.model import Params3R2C
from service.core.mpc.check import CheckVerdict, check_cases, disagreement
from service.core.mpc.condensed import CondensedQP, heat_limit_kw
from service.core.mpc.fallback import fallback_power_w
from service.core.mpc.fast import FastSolver
from service.core.mpc.plan import Plan, discomfort_kh, peak_kw
from service.core.mpc.settings import (
    FAILED,
    FAST_PATH_FAILED,
    INACCURATE,
    OPTIMAL,
    SAFE_COMMAND,
    MPCSettings,
)
from service.core.mpc.shape import SHAPES, QPShape, ShapeKey
from service.core.prices import slot_cost

log = logging.getLogger("service.core.mpc")

FloatArray = NDArray[np.float64]


class MPC:
    """The paper's MPC for one parameter version: the fast path, checked against the reference.

    The check solves the reference: a ``verdict`` found before for the same
    settings (:func:`~service.core.mpc.check.check_key`) builds the version
    without it, as a takeover or a restart does from the version's stored one.

    The house's solver state is this object's: its condensed QP and its DAQP
    workspace (:class:`FastSolver`). Of its ``shape`` (by default the
    process's, :data:`~service.core.mpc.shape.SHAPES`) it uses the Hessian
    and the compiled reference, nothing warm. The check's solves leave
    nothing in the workspace either: the first step starts from cold whether
    this build checked or read a verdict, so that a house's plans are the
    same whichever houses, checks or restarts came before (in the service,
    where many houses share a process, as in the in-process loop).
    """

    def __init__(
        self,
        params: Params3R2C,
        settings: MPCSettings | None = None,
        version: int | None = None,
        *,
        shape: QPShape | None = None,
        verdict: CheckVerdict | None = None,
    ):
        self.params = params
        self.settings = settings or MPCSettings()
        self.version = version
        self.shape = SHAPES.of(self.settings) if shape is None else shape
        """What this MPC shares with the others of its shape (:mod:`service.core.mpc.shape`)."""
        if self.shape.key != ShapeKey.of(self.settings):
            raise ValueError(f"a shape of {self.shape.key} for settings of another shape")
        self.model = params.discretise(self.settings.dt_h)
        self.F = self.model.F
        self.G_heat = self.model.G[:, 1]
        self.G_dist = self.model.G[:, [0, 2, 3]]
        self.reference = self.shape.reference()
        self.fast = FastSolver(CondensedQP.of(self.model, self.settings), self.settings, self.shape)
        self.via_reference = False
        self.check_failed: str | None = None
        """The check that failed when this version was built, if one did."""
        self.checked_now = verdict is None
        """Whether this build ran the check (no ``verdict`` stored for its settings)."""
        self.judged = True
        """Whether the check came to a verdict: the reference solved every case, or one
        disagreed (a reference that failed judges nothing: the next build checks again)."""
        if verdict is not None:  # checked before, under the same settings and revision
            self.check_failed, self.via_reference = verdict.check_failed, verdict.via_reference
            return
        self._check()
        self.fast.reset()  # the first step from cold, as after a stored verdict

    def _check(self) -> None:
        """Solve the check's cases both ways (:func:`~service.core.mpc.check.check_cases`)."""
        for case, (x0, inputs) in check_cases(self.settings).items():
            reference = self.solve(x0, inputs, via_reference=True)
            if reference.status not in (OPTIMAL, INACCURATE):  # nothing to judge by
                self.check_failed = self.check_failed or f"{case}: the reference solved " + (
                    reference.status
                )
                self.judged = False
                continue
            failed = disagreement(self.solve(x0, inputs, fallback=False), reference)
            if failed is not None:
                self.check_failed = f"{case}: {failed}"
                self.via_reference = self.judged = True
                break
        if self.check_failed is not None:
            log.warning(
                "MPC %s: the check against the reference failed (%s)%s",
                self.version,
                self.check_failed,
                "; this version solves through the reference" if self.via_reference else "",
            )

    @property
    def verdict(self) -> CheckVerdict:
        """What this version's check found (:func:`~service.core.mpc.check.check_key` says for
        which settings), to be stored with the version and given to its next build."""
        return CheckVerdict(self.check_failed, self.via_reference)

    def solve(
        self,
        x0: FloatArray,
        inputs: HorizonInputs,
        *,
        via_reference: bool = False,
        fallback: bool = True,
    ) -> Plan:
        """Plan from the filtered state ``x0`` over ``inputs``; never raises on solver trouble.

        The fast path, unless the version's check failed or ``via_reference``
        asks for the cvxpy reference. A fast solve that fails is solved again
        through the reference within the same call (unless ``fallback`` is off),
        the plan flagged :data:`FAST_PATH_FAILED` with the fast path's status in
        its ``detail``.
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
                    reference = self.shape.reference(peak=True)
                q_kw, status = reference.solve(self.model, s, x0, disturbances, inputs)
            else:
                q_kw, status = self.fast.solve(x0, disturbances, inputs)
        except Exception as err:  # any solver trouble is a status, never an escape
            log.debug("MPC %s: the solver raised", self.version, exc_info=True)
            status, detail = FAILED, f"{type(err).__name__}: {err}"
        fallbacks = list(inputs.fallbacks)
        fast_failed = not (via_reference or self.via_reference) and status not in (
            OPTIMAL,
            INACCURATE,
        )
        if fast_failed and fallback:
            detail = f"fast path: {status}{f' ({detail})' if detail else ''}"
            fallbacks.append(FAST_PATH_FAILED)
            try:
                reference = self.reference
                if inputs.peak_weight_per_kw is not None:
                    reference = self.shape.reference(peak=True)
                q_kw, status = reference.solve(self.model, s, x0, disturbances, inputs)
            except Exception as err:
                log.debug("MPC %s: the reference raised", self.version, exc_info=True)
                status = FAILED
                detail += f"; reference: {type(err).__name__}: {err}"
        solve_time = time.perf_counter() - started
        limit_w = heat_limit_kw(inputs, s) * 1000.0
        if status in (OPTIMAL, INACCURATE) and q_kw is not None and np.isfinite(q_kw).all():
            q_w = np.clip(q_kw * 1000.0, 0.0, limit_w)
        else:
            if status in (OPTIMAL, INACCURATE):
                status = FAILED
            fallbacks.append(SAFE_COMMAND)
            safe_w = fallback_power_w(self.params, float(x0[0]), inputs, float(limit_w[0]))
            q_w = np.minimum(np.full(s.horizon, safe_w), limit_w)
        t_in = self.predict(x0, q_w, inputs)
        p_elec_w = None if inputs.cop is None else q_w / inputs.cop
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
            cost=slot_cost(inputs.price_per_kwh, q_w if p_elec_w is None else p_elec_w, s.dt_h),
            peak_kw=None
            if inputs.peak_weight_per_kw is None
            else peak_kw(inputs, q_w if p_elec_w is None else p_elec_w, s.dt_h),
            p_elec_w=p_elec_w,
            electricity_kwh=None if p_elec_w is None else float(p_elec_w.sum() * s.dt_h / 1000.0),
        )

    def predict(self, x0: FloatArray, q_heat_w: FloatArray, inputs: HorizonInputs) -> FloatArray:
        """``Ti`` at the end of each slot from ``x0`` under the heating ``q_heat_w``, open loop."""
        u = np.column_stack([q_heat_w / 1000.0, inputs.disturbances()])
        B = np.column_stack([self.G_heat, self.G_dist])
        return lsim2(self.F, B, np.asarray(x0, dtype=float), u)[1:, 0]
