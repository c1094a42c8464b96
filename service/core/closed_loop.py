"""The whole controller against a plant, in process: predictor, MPC, ErrorS, re-fits.

Each 15-min slot k, the house's controller (:mod:`service.core.controller`,
the one the service runs), then the plant::

    measure y[k] → horizon_inputs → step → apply Qh[k] → x[k+1|k] with what was applied

with a local PI thermostat instead of the MPC for the first ``warmup_h``
hours (the paper's initialisation): the controller steps all the same, as
the service does while a house's own thermostat heats, and its command is
not applied (a device that takes setpoints follows them, unheard, as the
gateway's thermostat does). When
the step asks, a re-identification runs at once on the last
``training_days`` of the loop's own records (the service queues a job
instead); an accepted set becomes the active version from the next slot,
its state re-estimated by running its predictor over the training window
from its own fitted ``Te0``.

Beyond the paper, two options. With ``backoff`` the lower limit is raised
(and with its ``upper`` the upper limit lowered) by the back-off learned
from the loop's own records (:func:`service.core.backoff.learned`, the
active version's open-loop errors over the last ``history_days``, by lead
time and by time of day), learned again daily at the house's phase
(``house_id``) and whenever a new version comes in, the replaced
version's margins a floor while that history still overlaps the new one's
fit data (:func:`service.core.backoff.with_predecessor`); the prior holds
until there is history. When, and from what, is the controller's rule
(:func:`service.core.controller.relearn_due`). With ``prices`` the MPC sees each slot's price as
the day-ahead market would have published it by then
(:func:`service.core.prices.known_until_s`; ``price_publish_hour=None``
knows the whole series). With ``peak_weight_per_kw`` the MPC weighs the
horizon's peak hour too (:mod:`service.core.mpc`). With a ``heat_source``
that is a heat pump the MPC plans on its COP and limit per slot, the plant
gets at most the pump's limit at the slot's measured outdoor temperature
(the warm-up's thermostat's command too), and the electricity of each slot
is its heat over the COP there; prices and the peak are the electricity's.

With ``command = "setpoint"`` the house's device takes setpoints: each MPC
step's decision is the setpoint whose power on the learned device response is
the plan's first slot (:func:`service.core.step.device_setpoint`), and the
device's own thermostat (``setpoint_follower``, a PI on the reading at the
slot's start, as the gateway's) turns it into the power of the slot; the
step learns the response from what the device then drew (not from the
warm-up's slots, whose power was the local thermostat's).

Key performance indicators, over the whole run and from the measured
indoor temperature, as a household would see them: energy (kWh, the heat),
electricity (kWh, the heat for resistance), discomfort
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

from service.core.adaptation import AdaptationSettings, MPCCheck, reidentify
from service.core.backoff import BackoffSettings
from service.core.comfort import ComfortSchedule
from service.core.controller import (
    ControllerState,
    HouseConfig,
    adopt,
    horizon_inputs,
    hour_used_kwh,
    phase_of,
    prior,
    refit_seed,
    relearn,
    relearn_due,
    step,
)
from service.core.heat_source import RESISTANCE, HeatSource
from service.core.horizon import slot_starts
from service.core.local_control import PIController, setpoint_follower
from service.core.model import Params3R2C
from service.core.mpc import MPC, MPCSettings, discomfort_kh
from service.core.plant import Plant
from service.core.prices import PUBLISH_HOUR, PriceSeries, peak_hour_kw, run_cost
from service.core.series import SLOT_S, Series
from service.core.step import (
    ModelVersion,
    StepRules,
    applied,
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
    house_id: str = ""
    """The house's name: its phase of the day for the daily learning (as in the service)."""
    heat_source: HeatSource = RESISTANCE
    """What heats the house: a heat pump's COP and limit at each slot's outdoor temperature
    (:mod:`service.core.heat_source`); the plant gets at most the limit, whoever commands."""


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
    """Each step's setpoint (°C), in setpoint mode; the warm-up's were not applied."""
    device_w: FloatArray | None = None
    """The power each setpoint was expected to draw (W), on the response learned by then."""
    device_gains: FloatArray | None = None
    """Each step's device response ``[Kp W/K, Ki W/(K·h), pairs fitted]`` (pairs 0: the prior)."""
    p_elec_w: FloatArray | None = None
    """The electric power of each slot (W, the heat over the slot's COP at the measured
    outdoor temperature); None for resistance, whose electricity is its heat."""

    @property
    def electric_w(self) -> FloatArray:
        """The electric power of each slot (W): :attr:`p_elec_w`, or the heat."""
        return self.q_heat_w if self.p_elec_w is None else self.p_elec_w

    @property
    def versions(self) -> list[Params3R2C]:
        return [u.params for u in self.updates if u.accepted and u.params is not None]

    def kpis(self) -> dict[str, Any]:
        solved = self.solve_time_s[np.isfinite(self.solve_time_s)]
        return {
            "energy_kwh": float(self.q_heat_w.sum() * SLOT_S / 3600 / 1000),
            "electricity_kwh": float(self.electric_w.sum() * SLOT_S / 3600 / 1000),
            "discomfort_kh": discomfort_kh(self.t_in_c, self.t_low_c, self.t_up_c, SLOT_S / 3600),
            "parameter_updates": sum(u.accepted for u in self.updates),
            "reidentifications": len(self.updates),
            "mpc_solve_ms_median": float(np.median(solved) * 1000) if solved.size else None,
            "mpc_steps": int(solved.size),
            "not_optimal_steps": sum(s not in ("optimal", "warmup") for s in self.plan_status),
            "peak_kw": peak_hour_kw(self.time_s, self.electric_w),
            "cost": None
            if self.prices is None
            else run_cost(self.prices, self.time_s, self.electric_w),
            "wall_time_s": self.wall_time_s,
            **self._device_kpis(),
        }

    def _device_kpis(self) -> dict[str, Any]:
        """In setpoint mode: the device response learned by the end, and how far the power
        drawn was from what each setpoint was expected to draw (W, the MPC's steps)."""
        if self.device_w is None or self.device_gains is None:
            return {}
        kp, ki, pairs = self.device_gains[-1]
        mpc = np.isfinite(self.solve_time_s) & np.isfinite(self.device_w)
        miss = np.abs(self.q_heat_w[mpc] - self.device_w[mpc])
        return {
            "device_kp_w_per_k": float(kp),
            "device_ki_w_per_kh": float(ki),
            "device_pairs": int(pairs) if np.isfinite(pairs) else 0,
            "device_power_miss_w_mean": float(miss.mean()) if miss.size else None,
        }


def house_config(settings: LoopSettings) -> HouseConfig:
    """The loop's house as its controller reads it (:mod:`service.core.controller`)."""
    return HouseConfig(
        rules=StepRules(
            mode="mpc",
            q_max_w=settings.mpc.q_max_w,
            adaptation=settings.adaptation,
            command=settings.command,
        ),
        horizon_slots=settings.mpc.horizon,
        time_zone=settings.time_zone,
        schedule=settings.schedule,
        backoff=settings.backoff,
        peak_weight_per_kw=settings.peak_weight_per_kw,
        price_publish_hour=settings.price_publish_hour,
        phase_s=phase_of(settings.house_id),
        heat_source=settings.heat_source,
    )


def run_closed_loop(plant: Plant, params: Params3R2C, settings: LoopSettings) -> LoopResult:
    """Run the controller against ``plant`` from its current slot for ``settings.days``.

    The in-memory adapter of :mod:`service.core.controller`: it feeds the
    house's controller the plant's readings and forecasts and the loop's own
    records, applies its commands, and runs a re-identification at once when
    a step asks (the service queues a job instead); no rule of its own.
    """
    started = time.perf_counter()
    n = round(settings.days * 86400 / SLOT_S)
    warmup = round(settings.warmup_h * 3600 / SLOT_S)
    adapt = settings.adaptation
    config = house_config(settings)
    follower = settings.setpoint_follower or setpoint_follower(settings.mpc.q_max_w)
    setpoint_at = np.full(n, np.nan)
    device_at = np.full(n, np.nan)
    gains_at = np.full((n, 3), np.nan)

    rec = {
        name: np.full(n, np.nan)
        for name in (
            "t_in_c",
            "t_out_c",
            "ghi_wm2",
            "q_int_w",
            "q_heat_w",
            "p_elec_w",
            "error_s",
            "innov",
        )
    }
    rec_low, rec_high = np.full(n, np.nan), np.full(n, np.nan)
    solve_time = np.full(n, np.nan)
    version_at = np.zeros(n, dtype=np.int64)
    backoff_at = np.full(n, np.nan)
    times = np.zeros(n, dtype=np.int64)
    statuses: list[str] = []
    updates: list[Update] = []

    version = ModelVersion.of(0, params, MPC(params, settings.mpc, version=0))
    state = ControllerState()
    integral_kh = 0.0  # the warm-up thermostat's
    # The device's thermostat's, as the gateway's: a run of setpoints starts from none.
    following_kh = 0.0
    history_days = settings.backoff.history_days if settings.backoff else 0.0

    for k in range(n):
        m = plant.measure()
        now_s = int(m.time_s)
        times[k] = now_s
        rec["t_in_c"][k], rec["t_out_c"][k] = m.t_in_c, m.t_out_c
        rec["ghi_wm2"][k], rec["q_int_w"][k] = m.ghi_wm2, m.q_int_w
        if state.margins is None:
            state = replace(state, margins=prior(config, version.version, now_s))
        if relearn_due(config, state, version.version, now_s):
            record = _records_as_series(times, rec, k, history_days)
            state = relearn(config, state, version, record, now_s)
        prices = None
        if settings.prices is not None:
            prices = settings.prices.at(slot_starts(now_s, config.horizon_slots))
        inputs = horizon_inputs(
            config,
            state,
            now_s,
            forecast=plant.forecast(now_s, config.horizon_slots),
            price_per_kwh=prices,
            hour_used_kwh=hour_used_kwh(now_s, times[:k], rec["p_elec_w"][:k]),
        )
        if inputs.backoff_k is not None:
            backoff_at[k] = inputs.backoff_k[0]
        low_now, high_now = settings.schedule.band(np.array([now_s]), settings.time_zone)
        rec_low[k], rec_high[k] = low_now[0], high_now[0]
        state, decision = step(config, state, m.t_in_c, inputs, version)
        rec["innov"][k] = decision.innovation_c
        following = None
        if decision.setpoint_c is not None:  # the device's thermostat follows it
            setpoint_at[k] = decision.setpoint_c
            device_at[k] = np.nan if decision.device_w is None else decision.device_w
            if decision.device is not None:
                r = decision.device
                gains_at[k] = (r.kp_w_per_k, r.ki_w_per_kh, r.pairs)
            following, following_kh = follower.step(
                following_kh, m.t_in_c, decision.setpoint_c - follower.offset_k, SLOT_S / 3600
            )
        if k < warmup:  # the warm-up: the local thermostat heats, the controller's is not applied
            command, integral_kh = settings.warmup.step(
                integral_kh, m.t_in_c, float(rec_low[k]), SLOT_S / 3600
            )
            statuses.append("warmup")
        else:
            applied_w = following if following is not None else decision.command_w
            assert applied_w is not None
            assert decision.plan is not None
            command = applied_w
            solve_time[k] = decision.plan.solve_time_s
            statuses.append(decision.status)
        source = settings.heat_source
        if source.is_heat_pump:  # the pump gives no more than its limit, whoever commands
            command = min(command, float(source.limit_w(m.t_out_c, settings.mpc.q_max_w)))
        q_heat = plant.apply(command)
        rec["q_heat_w"][k] = q_heat
        rec["p_elec_w"][k] = float(source.electric_w(q_heat, m.t_out_c))
        u = np.array([m.t_out_c, q_heat / 1000.0, m.q_int_w / 1000.0, m.ghi_wm2])
        state = replace(state, step=applied(state.step, u, version.model, followed=k >= warmup))
        rec["error_s"][k] = np.nan if decision.error_s is None else decision.error_s
        version_at[k] = version.version
        if decision.reidentify:
            training = _records_as_series(times, rec, k + 1, adapt.training_days)
            seed = refit_seed(len(updates), settings.seed)
            check = MPCCheck(settings.mpc, settings.time_zone, settings.schedule)
            job = reidentify(adapt, version.params, training, seed=seed, check=check)
            state = replace(state, step=restart_window(state.step, now_s))
            accepted = job.verdict.accepted and job.candidate is not None
            if accepted and job.candidate is not None:
                fitted = job.candidate.params
                number = version.version + 1
                version = ModelVersion.of(number, fitted, MPC(fitted, settings.mpc, version=number))
                x_pred = initial_state(fitted, training, job.candidate.fit.te0_c)
                state = adopt(state, x_pred, now_s + SLOT_S)
            updates.append(
                Update(
                    time_s=now_s,
                    accepted=job.verdict.accepted,
                    reason=job.verdict.reason,
                    params=job.candidate.params if job.candidate else None,
                    version=version.version if job.verdict.accepted else None,
                )
            )
        following = now_s + SLOT_S  # the margins of the next slot, from the record up to this one
        if k + 1 < n and relearn_due(config, state, version.version, following):
            record = _records_as_series(times, rec, k + 1, history_days)
            state = relearn(config, state, version, record, following)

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
        device_w=device_at if settings.command == "setpoint" else None,
        device_gains=gains_at if settings.command == "setpoint" else None,
        p_elec_w=rec["p_elec_w"] if settings.heat_source.is_heat_pump else None,
    )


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
