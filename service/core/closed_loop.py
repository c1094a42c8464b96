"""The whole controller against a plant, in process: predictor, MPC, ErrorS, re-fits.

Each 15-min slot k, the service's own control step
(:func:`service.core.step.control_step`), then the plant::

    measure y[k] → control_step → apply Qh[k] → x[k+1|k] with what was applied

with a local PI thermostat instead of the MPC for the first ``warmup_h``
hours (the paper's initialisation: the step runs in ``manual`` mode). When
the step asks, a re-identification runs at once on the last
``training_days`` of the loop's own records (the service queues a job
instead); an accepted set becomes the active version from the next slot,
its state re-estimated by running its predictor over the training window
from its own fitted ``Te0``.

Beyond the paper, two options. With ``backoff`` the lower limit is raised
(and with its ``upper`` the upper limit lowered) by the back-off learned
from the loop's own records (:func:`service.core.backoff.learned`, the
active version's open-loop errors over the last ``history_days``, by lead
time and by time of day), learned again every
``update_every_h`` and whenever a new version comes in, the replaced
version's margins a floor while that history still overlaps the new one's
fit data (:func:`service.core.backoff.with_predecessor`); the prior holds
until there is history. With ``prices`` the MPC sees each slot's price as
the day-ahead market would have published it by then
(:func:`service.core.prices.known_until_s`; ``price_publish_hour=None``
knows the whole series). With ``peak_weight_per_kw`` the MPC weighs the
horizon's peak hour too (:mod:`service.core.mpc`).

With ``command = "setpoint"`` the house's device takes setpoints: each MPC
step's decision is an indoor target (:func:`service.core.step.plan_setpoint_c`),
and the device's own thermostat (``setpoint_follower``, a PI on the reading
at the slot's start, as the gateway's) turns it into the power of the slot.

Key performance indicators, over the whole run and from the measured
indoor temperature, as a household would see them: energy (kWh), discomfort
(Kh outside the band at each slot start, each slot standing for 15 min),
parameter updates (accepted versions), re-identifications asked for, and the
median MPC solve time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.core.adaptation import AdaptationSettings, reidentify
from service.core.backoff import (
    Backoff,
    BackoffSettings,
    learned,
    prior_backoff,
    relearn_due,
    with_predecessor,
)
from service.core.comfort import ComfortSchedule
from service.core.horizon import build_inputs, slot_starts
from service.core.local_control import PIController, setpoint_follower
from service.core.model import Params3R2C
from service.core.mpc import MPC, MPCSettings, discomfort_kh
from service.core.plant import Plant
from service.core.prices import (
    PUBLISH_HOUR,
    PriceSeries,
    horizon_prices,
    known_until_s,
    peak_hour_kw,
    run_cost,
)
from service.core.series import SLOT_S, Series
from service.core.step import (
    HouseState,
    ModelVersion,
    StepRules,
    applied,
    control_step,
    initial_state,
    restart_window,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class LoopSettings:
    days: float = 61.0
    warmup_h: float = 12.0
    time_zone: str = "Europe/Oslo"
    mpc: MPCSettings = field(default_factory=MPCSettings)
    adaptation: AdaptationSettings = field(default_factory=AdaptationSettings)
    schedule: ComfortSchedule = field(default_factory=ComfortSchedule)
    warmup: PIController = field(default_factory=PIController)
    seed: int = 0
    backoff: BackoffSettings | None = None
    """Learn a back-off of the band's limits from the loop's records; None: the paper's band."""
    prices: PriceSeries | None = None
    """Prices the MPC plans with; None: least energy, as the paper."""
    price_publish_hour: int | None = PUBLISH_HOUR
    """Local hour the next day's prices become known; None: all are known at once."""
    peak_weight_per_kw: float | None = None
    """The MPC's peak term (kWh per kW of the horizon's peak hour); None: none."""
    command: str = "power"
    """What the device takes: ``power`` (W) or ``setpoint`` (°C, its thermostat heats)."""
    setpoint_follower: PIController | None = None
    """The device's thermostat in setpoint mode; None: :func:`setpoint_follower` of Qmax."""


@dataclass(frozen=True, slots=True)
class Update:
    """A finished re-identification: when, what came out, and the verdict."""

    time_s: int
    accepted: bool
    reason: str
    params: Params3R2C | None
    version: int | None


@dataclass(frozen=True, slots=True)
class LoopResult:
    time_s: NDArray[np.int64]
    t_in_c: FloatArray
    t_out_c: FloatArray
    q_heat_w: FloatArray
    t_low_c: FloatArray
    t_up_c: FloatArray
    error_s: FloatArray
    innovation_c: FloatArray
    version: NDArray[np.int64]
    solve_time_s: FloatArray
    plan_status: tuple[str, ...]
    updates: tuple[Update, ...]
    wall_time_s: float
    backoff_k: FloatArray | None = None
    """The back-off of each step's first slot (K), when the loop learned one."""
    prices: PriceSeries | None = None
    setpoint_c: FloatArray | None = None
    """Each MPC step's setpoint (°C, NaN in the warm-up), in setpoint mode."""

    @property
    def versions(self) -> list[Params3R2C]:
        return [u.params for u in self.updates if u.accepted and u.params is not None]

    def kpis(self) -> dict[str, Any]:
        solved = self.solve_time_s[np.isfinite(self.solve_time_s)]
        return {
            "energy_kwh": float(self.q_heat_w.sum() * SLOT_S / 3600 / 1000),
            "discomfort_kh": discomfort_kh(self.t_in_c, self.t_low_c, self.t_up_c, SLOT_S / 3600),
            "parameter_updates": sum(u.accepted for u in self.updates),
            "reidentifications": len(self.updates),
            "mpc_solve_ms_median": float(np.median(solved) * 1000) if solved.size else None,
            "mpc_steps": int(solved.size),
            "not_optimal_steps": sum(s not in ("optimal", "warmup") for s in self.plan_status),
            "peak_kw": peak_hour_kw(self.time_s, self.q_heat_w),
            "cost": None
            if self.prices is None
            else run_cost(self.prices, self.time_s, self.q_heat_w),
            "wall_time_s": self.wall_time_s,
        }


def run_closed_loop(plant: Plant, params: Params3R2C, settings: LoopSettings) -> LoopResult:
    """Run the controller against ``plant`` from its current slot for ``settings.days``."""
    started = time.perf_counter()
    n = round(settings.days * 86400 / SLOT_S)
    warmup = round(settings.warmup_h * 3600 / SLOT_S)
    adapt = settings.adaptation
    horizon = settings.mpc.horizon
    rules = StepRules(
        mode="mpc", q_max_w=settings.mpc.q_max_w, adaptation=adapt, command=settings.command
    )
    follower = settings.setpoint_follower or setpoint_follower(settings.mpc.q_max_w)
    setpoint_at = np.full(n, np.nan)
    warming = replace(rules, mode="manual")

    rec = {
        name: np.full(n, np.nan)
        for name in ("t_in_c", "t_out_c", "ghi_wm2", "q_int_w", "q_heat_w", "error_s", "innov")
    }
    rec_low, rec_high = np.full(n, np.nan), np.full(n, np.nan)
    solve_time = np.full(n, np.nan)
    version_at = np.zeros(n, dtype=np.int64)
    backoff_at = np.full(n, np.nan)
    backoff = Backoff(prior_backoff(horizon, settings.backoff)) if settings.backoff else None
    backoff_up = backoff if settings.backoff and settings.backoff.upper else None
    learned_for: int | None = None
    learned_at: int | None = None
    # The margins in force when the version was adopted, and the end of its fit data.
    predecessor: tuple[Backoff | None, Backoff | None] = (None, None)
    fitted_until_s: int | None = None
    times = np.zeros(n, dtype=np.int64)
    statuses: list[str] = []
    updates: list[Update] = []

    version = ModelVersion.of(0, params, MPC(params, settings.mpc, version=0))
    state = HouseState()
    integral_kh = 0.0

    for k in range(n):
        m = plant.measure()
        times[k] = m.time_s
        rec["t_in_c"][k], rec["t_out_c"][k] = m.t_in_c, m.t_out_c
        rec["ghi_wm2"][k], rec["q_int_w"][k] = m.ghi_wm2, m.q_int_w
        inputs = build_inputs(
            m.time_s,
            horizon,
            time_zone=settings.time_zone,
            schedule=settings.schedule,
            forecast=plant.forecast(m.time_s, horizon),
        )
        if settings.backoff is not None:
            due = k >= warmup and relearn_due(
                int(m.time_s),
                settings.backoff,
                version=version.version,
                learned_version=learned_for,
                learned_s=learned_at,
                phase_s=int(times[0]) + warmup * SLOT_S,
            )
            if due:
                s, now_s = settings.backoff, int(m.time_s)
                recent = _records_as_series(times, rec, k, s.history_days)
                backoff = with_predecessor(
                    learned(version.params, recent, horizon, s),
                    predecessor[0],
                    now_s=now_s,
                    fitted_until_s=fitted_until_s,
                    settings=s,
                )
                if s.upper:
                    backoff_up = with_predecessor(
                        learned(version.params, recent, horizon, s, warm=True),
                        predecessor[1],
                        now_s=now_s,
                        fitted_until_s=fitted_until_s,
                        settings=s,
                    )
                learned_for, learned_at = version.version, int(m.time_s)
            assert backoff is not None
            backoff_k = backoff.for_horizon(m.time_s)
            inputs = replace(
                inputs,
                backoff_k=backoff_k,
                backoff_up_k=None if backoff_up is None else backoff_up.for_horizon(m.time_s),
            )
            backoff_at[k] = backoff_k[0]
        if settings.prices is not None:
            until = (
                None
                if settings.price_publish_hour is None
                else known_until_s(m.time_s, settings.time_zone, settings.price_publish_hour)
            )
            starts = slot_starts(m.time_s, horizon)
            inputs = replace(inputs, price_per_kwh=horizon_prices(settings.prices, starts, until))
        if settings.peak_weight_per_kw is not None:
            this_hour = (times[:k] // 3600) == m.time_s // 3600
            used_kwh = float(rec["q_heat_w"][:k][this_hour].sum() * SLOT_S / 3600 / 1000)
            inputs = replace(
                inputs, peak_weight_per_kw=settings.peak_weight_per_kw, peak_hour_used_kwh=used_kwh
            )
        low_now, high_now = settings.schedule.band(np.array([m.time_s]), settings.time_zone)
        rec_low[k], rec_high[k] = low_now[0], high_now[0]
        state, decision = control_step(
            state, m.t_in_c, inputs, version, warming if k < warmup else rules
        )
        rec["innov"][k] = decision.innovation_c
        if decision.plan is None:  # the warm-up: the local thermostat heats
            command, integral_kh = settings.warmup.step(
                integral_kh, m.t_in_c, float(rec_low[k]), SLOT_S / 3600
            )
            statuses.append("warmup")
        else:
            if decision.setpoint_c is not None:  # the device's thermostat follows it
                setpoint_at[k] = decision.setpoint_c
                command, integral_kh = follower.step(
                    integral_kh, m.t_in_c, decision.setpoint_c - follower.offset_k, SLOT_S / 3600
                )
            else:
                assert decision.command_w is not None
                command = decision.command_w
            assert decision.plan is not None
            solve_time[k] = decision.plan.solve_time_s
            statuses.append(decision.status)
        q_heat = plant.apply(command)
        rec["q_heat_w"][k] = q_heat
        u = np.array([m.t_out_c, q_heat / 1000.0, m.q_int_w / 1000.0, m.ghi_wm2])
        state = applied(state, u, version.model)
        rec["error_s"][k] = np.nan if decision.error_s is None else decision.error_s
        version_at[k] = version.version
        if decision.reidentify:
            training = _records_as_series(times, rec, k + 1, adapt.training_days)
            seed = settings.seed + len(updates)
            job = reidentify(adapt, version.params, training, seed=seed)
            state = restart_window(state, int(m.time_s))
            accepted = job.verdict.accepted and job.candidate is not None
            if accepted and job.candidate is not None:
                predecessor, fitted_until_s = (backoff, backoff_up), int(m.time_s) + SLOT_S
                fitted = job.candidate.params
                number = version.version + 1
                version = ModelVersion.of(number, fitted, MPC(fitted, settings.mpc, version=number))
                x_pred = initial_state(fitted, training, job.candidate.fit.te0_c)
                state = replace(state, x_pred=None if x_pred is None else _pair(x_pred))
            updates.append(
                Update(
                    time_s=int(m.time_s),
                    accepted=job.verdict.accepted,
                    reason=job.verdict.reason,
                    params=job.candidate.params if job.candidate else None,
                    version=version.version if job.verdict.accepted else None,
                )
            )

    return LoopResult(
        time_s=times,
        t_in_c=rec["t_in_c"],
        t_out_c=rec["t_out_c"],
        q_heat_w=rec["q_heat_w"],
        t_low_c=rec_low,
        t_up_c=rec_high,
        error_s=rec["error_s"],
        innovation_c=rec["innov"],
        version=version_at,
        solve_time_s=solve_time,
        plan_status=tuple(statuses),
        updates=tuple(updates),
        wall_time_s=time.perf_counter() - started,
        backoff_k=backoff_at if settings.backoff is not None else None,
        prices=settings.prices,
        setpoint_c=setpoint_at if settings.command == "setpoint" else None,
    )


def _pair(x: FloatArray) -> tuple[float, float]:
    return (float(x[0]), float(x[1]))


def _records_as_series(
    times: NDArray[np.int64], rec: dict[str, FloatArray], stop: int, days: float
) -> Series:
    start = max(0, stop - round(days * 86400 / SLOT_S))
    return Series(
        time_s=times[start:stop],
        t_in_c=rec["t_in_c"][start:stop],
        t_out_c=rec["t_out_c"][start:stop],
        ghi_wm2=rec["ghi_wm2"][start:stop],
        q_heat_w=rec["q_heat_w"][start:stop],
        q_int_w=rec["q_int_w"][start:stop],
    )
