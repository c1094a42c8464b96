"""``heatmpc bench mpc``: the MPC's solvers side by side, the one it uses chosen by these figures.

Every candidate solves the same instances: a closed loop of ``40 × --runs``
slots (two days at the default 5; the plant is the model with process
noise, driven by the reference's commands, so that every candidate sees the
same states), each solve warm from the one before as a house's MPC would:
once from inside the band in the synthetic weather, once from 10 °C in
weather 25 K colder, where the comfort violation is forced and the
objective is some 1e4 times larger.
Then the 32 stress cases of the tests (two houses; starts from 5 to 27 °C;
−30 to 8 °C outside), each solved from cold.

Accuracy is judged against Clarabel at tolerances of 1e-10 on the sparse
form (:mod:`service.bench.clarabel_direct`), not against the floor itself:
at its default 1e-8 Clarabel missed the energy of a hot start at −30 °C by
0.04 % here. A candidate has the same optimum where, on every instance, the
energy is within 0.1 % (or 1 Wh, below 1 kWh) and the discomfort at most
1e-3 Kh above the reference's.

Times are the wall clock around the data update and the solve, through
each solver's own Python API (``mpc_solve`` is :meth:`MPC.solve` whole, the
plan built), with the thread's CPU time beside them: on a shared machine
the wall clock's p99 is mostly other processes, the CPU time's the
solver's.

The candidates other than Clarabel and DAQP, and the QP they take (the
condensed form of :class:`~service.core.mpc.CondensedQP` with an explicit
slack per slot, in 0.1 K: none of them has soft rows), live here only:
``pip install 'heatmpc[bench]'`` brings PIQP and proxsuite; OSQP comes with
cvxpy.
"""

from __future__ import annotations

import importlib.util
import statistics
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from service.bench import Record, record
from service.bench.clarabel_direct import DirectClarabelMPC
from service.core.comfort import ComfortSchedule
from service.core.horizon import Forecast, HorizonInputs, build_inputs
from service.core.model import EXAMPLE_HOUSE, Params3R2C
from service.core.mpc import (
    FAILED,
    MPC,
    OPTIMAL,
    SLACK_UNIT_K,
    CondensedQP,
    MPCSettings,
    Solution,
    discomfort_kh,
)
from service.sim.weather import synthetic_weather

FloatArray = NDArray[np.float64]
START = 1761955200  # 2025-11-01T00:00Z
TIGHT = 1e-10
OTHER_HOUSE = replace(EXAMPLE_HOUSE, Ci=3.0, Ce=20.0, UAea=0.08, Ai=1.0)


class Candidate(Protocol):
    def solve(self, x0: FloatArray, disturbances: FloatArray, inputs: HorizonInputs) -> Solution:
        """The heating in kW and the status, warm from the solve before where it can be."""
        ...


class ClarabelSparse:
    """The floor: Clarabel's own API on the hand-built sparse QP, ``b`` updated in place."""

    def __init__(self, params: Params3R2C, settings: MPCSettings):
        self.qp = DirectClarabelMPC(params, settings)

    def solve(self, x0: FloatArray, disturbances: FloatArray, inputs: HorizonInputs) -> Solution:
        q_w, status, _ = self.qp.solve(x0, inputs)
        return q_w / 1000.0, OPTIMAL if status == "Solved" else FAILED


@dataclass
class SlackForm:
    """The condensed QP with a slack ``e`` per slot: ``z = [Qh (kW), e (0.1 K)]``.

    ``min s dt 1ᵀQh + ½ δ ‖Qh‖² + s L (0.1)² ‖e‖²`` s.t. ``Γ Qh + 0.1 e ≥ T_low − Ti⁰``,
    ``Γ Qh − 0.1 e ≤ T_up − Ti⁰``, ``0 ≤ Qh ≤ Qmax``, ``e ≥ 0``.
    """

    qp: CondensedQP
    settings: MPCSettings
    P: FloatArray = field(init=False)
    c: FloatArray = field(init=False)
    G: FloatArray = field(init=False)
    z_low: FloatArray = field(init=False)
    z_up: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        s, n = self.settings, self.qp.gamma.shape[0]
        weight = 2.0 * s.objective_scale * s.comfort_weight * SLACK_UNIT_K**2
        self.P = np.diag(np.r_[np.full(n, s.regularisation), np.full(n, weight)])
        self.c = np.r_[np.full(n, self.qp.cost_per_kw), np.zeros(n)]
        slack = SLACK_UNIT_K * np.eye(n)
        self.G = np.block([[self.qp.gamma, slack], [self.qp.gamma, -slack]])
        self.z_low = np.zeros(2 * n)
        self.z_up = np.r_[np.full(n, self.qp.q_max_kw), np.full(n, np.inf)]

    def rows(self, x0: FloatArray, disturbances: FloatArray, inputs: HorizonInputs) -> Any:
        """Lower and upper bounds of the rows of ``G`` for this step."""
        free = self.qp.free_response(x0, disturbances)
        inf = np.full(free.shape[0], np.inf)
        return np.r_[inputs.t_low_c - free, -inf], np.r_[inf, inputs.t_up_c - free]


class PiqpDense:
    """PIQP's dense interior point on the slack form, cost preconditioning on."""

    def __init__(self, params: Params3R2C, settings: MPCSettings):
        self.form = SlackForm(CondensedQP.of(params.discretise(settings.dt_h), settings), settings)
        self.solver: Any = None

    def solve(self, x0: FloatArray, disturbances: FloatArray, inputs: HorizonInputs) -> Solution:
        import piqp

        low, up = self.form.rows(x0, disturbances, inputs)
        f = self.form
        if self.solver is None:
            self.solver = piqp.DenseSolver()
            self.solver.settings.preconditioner_scale_cost = True
            self.solver.settings.eps_abs = self.solver.settings.eps_rel = 1e-9
            g = np.asfortranarray(f.G)
            self.solver.setup(np.asfortranarray(f.P), f.c, None, None, g, low, up, f.z_low, f.z_up)
        else:
            self.solver.update(h_l=low, h_u=up)
        status = self.solver.solve()
        ok = status == piqp.PIQP_SOLVED
        return np.asarray(self.solver.result.x[: low.shape[0] // 2]), OPTIMAL if ok else FAILED


class OsqpSparse:
    """OSQP on the slack form (rows and bounds in one matrix), warm-started and polished."""

    def __init__(self, params: Params3R2C, settings: MPCSettings):
        self.form = SlackForm(CondensedQP.of(params.discretise(settings.dt_h), settings), settings)
        self.solver: Any = None

    def solve(self, x0: FloatArray, disturbances: FloatArray, inputs: HorizonInputs) -> Solution:
        import osqp
        import scipy.sparse as sp

        f = self.form
        low, up = self.form.rows(x0, disturbances, inputs)
        lower, upper = np.r_[low, f.z_low], np.r_[up, f.z_up]
        if self.solver is None:
            self.solver = osqp.OSQP()
            A = sp.vstack([sp.csc_matrix(f.G), sp.eye(f.P.shape[0])], format="csc")
            self.solver.setup(
                sp.triu(sp.csc_matrix(f.P), format="csc"),
                f.c,
                A,
                lower,
                upper,
                warm_starting=True,
                polishing=True,
                eps_abs=1e-8,
                eps_rel=1e-8,
                max_iter=4000,
                verbose=False,
            )
        else:
            self.solver.update(l=lower, u=upper)
        result = self.solver.solve()
        ok = result.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        return np.asarray(result.x[: f.qp.gamma.shape[0]]), OPTIMAL if ok else FAILED


class ProxsuiteDense:
    """proxsuite's ProxQP (dense, box constraints apart), warm from the previous result."""

    def __init__(self, params: Params3R2C, settings: MPCSettings):
        self.form = SlackForm(CondensedQP.of(params.discretise(settings.dt_h), settings), settings)
        self.solver: Any = None

    def solve(self, x0: FloatArray, disturbances: FloatArray, inputs: HorizonInputs) -> Solution:
        from proxsuite import proxqp

        f = self.form
        low, up = self.form.rows(x0, disturbances, inputs)
        big = 1e20  # ProxQP takes no infinities
        low, up = np.clip(low, -big, big), np.clip(up, -big, big)
        if self.solver is None:
            n = f.P.shape[0]
            self.solver = proxqp.dense.QP(n, 0, n, True)
            self.solver.settings.eps_abs = 1e-9
            self.solver.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            z_up = np.clip(f.z_up, -big, big)
            self.solver.init(f.P, f.c, None, None, f.G, low, up, f.z_low, z_up)
        else:
            self.solver.update(l=low, u=up)
        self.solver.solve()
        results = self.solver.results
        ok = results.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
        return np.asarray(results.x[: f.qp.gamma.shape[0]]), OPTIMAL if ok else FAILED


def _daqp(params: Params3R2C, settings: MPCSettings) -> Candidate:
    """The MPC's own fast path: DAQP with soft comfort rows, its workspace kept."""
    return MPC(params, settings).fast


class WholeStep:
    """:meth:`MPC.solve` as the control step calls it: the fast path and the plan built."""

    def __init__(self, params: Params3R2C, settings: MPCSettings):
        self.mpc = MPC(params, settings)

    def solve(self, x0: FloatArray, disturbances: FloatArray, inputs: HorizonInputs) -> Solution:
        plan = self.mpc.solve(x0, inputs)
        return plan.q_heat_w / 1000.0, plan.status


CANDIDATES: dict[str, tuple[str | None, Callable[[Params3R2C, MPCSettings], Candidate]]] = {
    "clarabel": (None, ClarabelSparse),
    "daqp": (None, _daqp),
    "mpc_solve": (None, WholeStep),
    "piqp": ("piqp", PiqpDense),
    "osqp": ("osqp", OsqpSparse),
    "proxsuite": ("proxsuite", ProxsuiteDense),
}
"""Name: (the module it needs, its constructor). Clarabel is the floor."""


@dataclass
class Tally:
    """One candidate's times and its worst disagreement with the tight reference."""

    wall_s: list[float] = field(default_factory=list)
    cpu_s: list[float] = field(default_factory=list)
    energy_gap_rel: float = 0.0
    discomfort_excess_kh: float = 0.0
    failures: int = 0

    def judge(
        self,
        q_kw: FloatArray | None,
        status: str,
        reference: tuple[float, float],
        mpc: MPC,
        x0: FloatArray,
        inputs: HorizonInputs,
    ) -> None:
        """Count a failure, or the disagreement with the reference's ``(energy, discomfort)``."""
        if status != OPTIMAL or q_kw is None or not np.isfinite(q_kw).all():
            self.failures += 1
            return
        energy, discomfort = _kpis(mpc, x0, np.clip(q_kw, 0.0, None) * 1000.0, inputs)
        ref_energy, ref_discomfort = reference
        # Relative, or in kWh below 1 kWh (the check's own measure).
        self.energy_gap_rel = max(
            self.energy_gap_rel, abs(energy - ref_energy) / max(ref_energy, 1.0)
        )
        self.discomfort_excess_kh = max(self.discomfort_excess_kh, discomfort - ref_discomfort)


def _kpis(mpc: MPC, x0: FloatArray, q_w: FloatArray, inputs: HorizonInputs) -> tuple[float, float]:
    t_in = mpc.predict(x0, q_w, inputs)
    s = mpc.settings
    return float(q_w.sum() * s.dt_h / 1000.0), discomfort_kh(
        t_in, inputs.t_low_c, inputs.t_up_c, s.dt_h
    )


def _timed(candidate: Candidate, x0: FloatArray, inputs: HorizonInputs, tally: Tally) -> Solution:
    disturbances = inputs.disturbances()
    wall, cpu = time.perf_counter(), time.thread_time()
    try:
        solution = candidate.solve(x0, disturbances, inputs)
    except Exception:  # a candidate that raises has failed this instance
        solution = (None, FAILED)
    tally.cpu_s.append(time.thread_time() - cpu)
    tally.wall_s.append(time.perf_counter() - wall)
    return solution


def _closed_loop(names: list[str], cold: bool, steps: int, seed: int = 0) -> dict[str, Tally]:
    """Every candidate along one closed loop, each warm from its own solve before."""
    settings = MPCSettings()
    n = settings.horizon
    rng = np.random.default_rng(seed)
    times = START + 900 * np.arange(steps + n, dtype=np.int64)
    weather = synthetic_weather(times, rng)
    t_out = weather.t_out_c - (25.0 if cold else 0.0)
    x = np.array([10.0, 5.0]) if cold else np.array([20.5, 15.0])
    mpc = MPC(EXAMPLE_HOUSE, settings)
    reference = DirectClarabelMPC(EXAMPLE_HOUSE, replace(settings, tolerance=TIGHT))
    candidates = {name: CANDIDATES[name][1](EXAMPLE_HOUSE, settings) for name in names}
    tallies = {name: Tally() for name in names}
    for k in range(steps + 1):  # the first solve of each is from cold, and not counted
        forecast = Forecast(times[k:], t_out[k:], weather.ghi_wm2[k:])
        inputs = build_inputs(
            int(times[k]), n, time_zone="Europe/Oslo", schedule=ComfortSchedule(), forecast=forecast
        )
        q_ref_w, _, _ = reference.solve(x, inputs)
        kpis = _kpis(mpc, x, q_ref_w, inputs)
        for name, candidate in candidates.items():
            q_kw, status = _timed(candidate, x, inputs, tallies[name])
            tallies[name].judge(q_kw, status, kpis, mpc, x, inputs)
        u = np.array(
            [t_out[k], q_ref_w[0] / 1000.0, inputs.q_int_w[0] / 1000.0, weather.ghi_wm2[k]]
        )
        x = mpc.F @ x + mpc.model.G @ u + rng.normal(0.0, [0.05, 0.02])
    for tally in tallies.values():  # the first solve was from cold: judged, not timed
        del tally.wall_s[0], tally.cpu_s[0]
    return tallies


@dataclass(frozen=True)
class StressCase:
    """A house, its settings, a start and 24 h of weather to plan over."""

    house: Params3R2C
    settings: MPCSettings
    x0: FloatArray
    inputs: HorizonInputs

    @property
    def label(self) -> str:
        return f"{self.settings.q_max_w:.0f}W-{self.x0[0]:g}C-out{self.inputs.t_out_c.mean():.0f}C"


def stress_cases() -> list[StressCase]:
    """The 32 stress cases (of the benchmark and the tests): two houses; indoor 5, 12, 20.5
    and 27 °C (envelope 5 K colder); −30, −10, 0 and 8 °C outside (± 1 K), some sun; from
    01:00 in Oslo, through the night setback."""
    rng = np.random.default_rng(1)
    start = 1763856000  # 2025-11-23T00:00Z
    times = start + 900 * np.arange(120, dtype=np.int64)
    cases = []
    for house, q_max_w in ((EXAMPLE_HOUSE, 3220.0), (OTHER_HOUSE, 5000.0)):
        for t_in in (5.0, 12.0, 20.5, 27.0):
            for t_out in (-30.0, -10.0, 0.0, 8.0):
                forecast = Forecast(
                    times,
                    t_out + rng.normal(0.0, 1.0, 120),
                    np.clip(rng.normal(80.0, 80.0, 120), 0.0, None),
                )
                inputs = build_inputs(
                    start,
                    96,
                    time_zone="Europe/Oslo",
                    schedule=ComfortSchedule(),
                    forecast=forecast,
                )
                x0 = np.array([t_in, t_in - 5.0])
                cases.append(StressCase(house, MPCSettings(q_max_w=q_max_w), x0, inputs))
    return cases


def _stress(names: list[str]) -> dict[str, Tally]:
    """The stress cases, each solved from cold by a new object of each candidate."""
    tallies = {name: Tally() for name in names}
    for case in stress_cases():
        mpc = MPC(case.house, case.settings)
        reference = DirectClarabelMPC(case.house, replace(case.settings, tolerance=TIGHT))
        q_ref_w, _, _ = reference.solve(case.x0, case.inputs)
        kpis = _kpis(mpc, case.x0, q_ref_w, case.inputs)
        for name in names:
            candidate = CANDIDATES[name][1](case.house, case.settings)
            q_kw, status = _timed(candidate, case.x0, case.inputs, tallies[name])
            tallies[name].judge(q_kw, status, kpis, mpc, case.x0, case.inputs)
    return tallies


def _builds(count: int) -> list[float]:
    """Seconds to build the MPC of a new version (its matrices, and its check), one by one."""
    MPC(EXAMPLE_HOUSE)  # the reference's compilation, once for every house
    rng = np.random.default_rng(2)
    out = []
    for i in range(count):
        params = replace(
            EXAMPLE_HOUSE, Ci=float(rng.uniform(1.0, 3.0)), Ai=float(rng.uniform(1, 5))
        )
        started = time.perf_counter()
        MPC(params, version=i)
        out.append(time.perf_counter() - started)
    return out


def _p99(values: list[float]) -> float:
    return float(np.percentile(values, 99))


def bench_mpc(runs: int) -> Iterator[Record]:
    """The MPC's solver candidates beside Clarabel (the floor) on warm closed-loop re-solves."""
    available = [
        n
        for n, (module, _) in CANDIDATES.items()
        if module is None or importlib.util.find_spec(module)
    ]
    for name in CANDIDATES:
        if name not in available:
            yield {
                "bench": "mpc_resolve",
                "solver": name,
                "skipped": "not installed (heatmpc[bench])",
            }
    steps = 40 * runs  # two days at the default --runs 5
    stress = _stress(available)
    for scenario, cold in (("mpc_resolve", False), ("mpc_resolve_cold_start", True)):
        tallies = _closed_loop(available, cold, steps)
        floor = tallies["clarabel"]
        for name, tally in tallies.items():
            hard = stress[name]
            yield record(
                scenario,
                tally.wall_s,
                floor.wall_s,
                solver=name,
                p99_s=_p99(tally.wall_s),
                cpu_median_s=statistics.median(tally.cpu_s),
                cpu_p99_s=_p99(tally.cpu_s),
                failures=tally.failures,
                max_energy_gap_rel=tally.energy_gap_rel,
                max_discomfort_excess_kh=tally.discomfort_excess_kh,
                stress_cases=len(hard.wall_s),
                stress_failures=hard.failures,
                stress_cold_median_s=statistics.median(hard.wall_s),
                stress_max_energy_gap_rel=hard.energy_gap_rel,
                stress_max_discomfort_excess_kh=hard.discomfort_excess_kh,
                same_optimum=_same(tally) and _same(hard),
            )
    builds = _builds(10 * runs)
    yield record(
        "mpc_build", builds, p99_s=_p99(builds), check="one representative problem both ways"
    )


def _same(tally: Tally) -> bool:
    """The module's criterion: no failure, energy within 0.1 %, discomfort within 1e-3 Kh."""
    return (
        tally.failures == 0 and tally.energy_gap_rel <= 1e-3 and tally.discomfort_excess_kh <= 1e-3
    )


BENCHES = {"mpc": bench_mpc}
