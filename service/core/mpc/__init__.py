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
by 0.06 %. A fast model (a light house losing little heat) gets more: its
soft rows' pivots ``ρ δ / ‖Γᵢ‖²`` are held four times above DAQP's
singularity tolerance (:func:`~service.core.mpc.fast.regularisation`), or DAQP
cycles on a house far above its band. Each version's fast path is checked
against the reference on two problems (:func:`~service.core.mpc.check.check_cases`:
the representative one, and a house far above its band), and a fast solve
that still fails is solved by the reference in the same slot, flagged
``fast_path_failed``. A house's MPC keeps its DAQP workspace, so a step updates
only the bounds and starts from the last step's working set (7 iterations
a step in the median, against some 300 from cold). Its first step starts
from cold (the check's solves leave nothing behind), and nothing of one
house's solves is another's to start from: a house's plans are a function
of its own problems, bit for bit, however many houses a process steps. ``Γ``, ``Φ``, ``Ψ`` are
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

Beyond the paper, optional inputs of :class:`HorizonInputs`, the same in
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
- a heat pump's ``COP[j]`` and thermal limit ``Qmax[j]`` (``cop``,
  ``q_heat_max_w``, from the forecast's outdoor temperature,
  :mod:`service.core.heat_source`): the energy term becomes electricity,
  ``s dt (w / COP)ᵀ Qh``, each slot's heat bounded by ``min(Qmax[j], q_max)``,
  and the peak term's rows are on electric power (``M diag(1/COP)``). Both
  are per-slot numbers of the same QP: the reference's ``cost_per_kw`` and
  ``q_max_kw`` Parameters (DPP), the fast path's linear cost and heating
  bounds in its workspace, the Hessian unchanged. The plan reports
  ``p_elec_w`` and ``electricity_kwh`` beside the heat. Without them (None),
  resistance: the paper's problem.

Solver outcomes are values: a failed or timed-out solve (either path, each
with ``time_limit_s``) returns a plan whose status says so and whose command
is the safe fallback of :func:`fallback_power_w`.

The parts, one module each: :mod:`.settings` (settings, constants,
statuses), :mod:`.plan` (the plan and its key figures), :mod:`.fallback`
(the safe command), :mod:`.condensed` (the condensed QP), :mod:`.fast` (DAQP,
warm), :mod:`.reference` (cvxpy and Clarabel), :mod:`.check` (the agreement
check), :mod:`.shape` (what the houses of one shape share) and
:mod:`.controller` (:class:`MPC`, which puts them together). A house's
solver state is its MPC's; what every house of a shape may share (the
Hessian, the compiled reference, nothing warm) is its :class:`QPShape`'s.
"""

from service.core.mpc.check import (
    DISCOMFORT_AGREEMENT_KH,
    ENERGY_AGREEMENT_REL,
    CheckVerdict,
    check_key,
    disagreement,
    representative_inputs,
)
from service.core.mpc.condensed import CondensedQP, Solution
from service.core.mpc.controller import MPC
from service.core.mpc.fallback import fallback_power_w
from service.core.mpc.fast import FastSolver
from service.core.mpc.plan import Plan, discomfort_kh, peak_kw
from service.core.mpc.settings import (
    FAILED,
    FAST_PATH_FAILED,
    HEATING_REGULARISATION,
    INACCURATE,
    OPTIMAL,
    PAPER_L_W,
    SAFE_COMMAND,
    SLACK_UNIT_K,
    TIME_LIMIT,
    MPCSettings,
)
from service.core.mpc.shape import SHAPES, QPShape, ShapeKey, Shapes

__all__ = [
    "DISCOMFORT_AGREEMENT_KH",
    "ENERGY_AGREEMENT_REL",
    "FAILED",
    "FAST_PATH_FAILED",
    "HEATING_REGULARISATION",
    "INACCURATE",
    "MPC",
    "OPTIMAL",
    "PAPER_L_W",
    "SAFE_COMMAND",
    "SHAPES",
    "SLACK_UNIT_K",
    "TIME_LIMIT",
    "CheckVerdict",
    "CondensedQP",
    "FastSolver",
    "MPCSettings",
    "Plan",
    "QPShape",
    "ShapeKey",
    "Shapes",
    "Solution",
    "check_key",
    "disagreement",
    "discomfort_kh",
    "fallback_power_w",
    "peak_kw",
    "representative_inputs",
]
