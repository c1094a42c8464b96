"""From stored rows to the core's values and back: series on the slot grid, a house's
settings as its controller reads them, steps."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from service.core.adaptation import AdaptationSettings
from service.core.backoff import BackoffSettings
from service.core.comfort import ComfortSchedule, Period
from service.core.controller import HouseConfig, phase_of
from service.core.gains import GainsProfile
from service.core.readings import OK, SPIKE, STUCK, SensorRules
from service.core.series import SLOT_S, Series
from service.core.step import Decision, SlotRecord, StepRules
from service.schemas.bus import CommandMessage
from service.schemas.common import from_s
from service.schemas.house import heat_source_of
from service.store import repo
from service.store.models import House


class SampleLike(Protocol):
    """A stored sample: the ORM row, or the batch loader's plain one."""

    @property
    def time_s(self) -> int: ...
    @property
    def t_in_c(self) -> float | None: ...
    @property
    def t_out_c(self) -> float: ...
    @property
    def ghi_wm2(self) -> float: ...
    @property
    def q_heat_w(self) -> float | None: ...
    @property
    def q_int_w(self) -> float | None: ...


class StepLike(Protocol):
    """A stored step, as far as the steps after it read it."""

    @property
    def slot_s(self) -> int: ...
    @property
    def command_w(self) -> float | None: ...
    @property
    def expected_w(self) -> float | None: ...
    @property
    def setpoint_c(self) -> float | None: ...
    @property
    def reading(self) -> str | None: ...
    @property
    def ti_filt_c(self) -> float: ...
    @property
    def te_filt_c(self) -> float: ...


def comfort_schedule(doc: dict[str, Any]) -> ComfortSchedule:
    """The stored comfort document (the REST body of ``PUT …/comfort``) as a schedule."""
    return ComfortSchedule(
        low_c=float(doc["low_c"]),
        high_c=float(doc["high_c"]),
        periods=tuple(
            Period(p["start"], p["end"], float(p["low_c"]), float(p["high_c"]), tuple(p["days"]))
            for p in doc["periods"]
        ),
    )


def gains_profile(house: House) -> GainsProfile:
    return GainsProfile(floor_area_m2=house.floor_area_m2)


def series_from_rows(
    house: House,
    samples: Sequence[SampleLike],
    steps: Sequence[StepLike],
    start_s: int,
    end_s: int,
) -> Series:
    """The house's record on the grid ``[start_s, end_s)``.

    ``q_heat_w`` is what the gateway reported as applied, else the command
    of that slot's control step (for a device of setpoints, the power its
    plan expected), else 0. A reading its step judged a spike
    or stuck is left out (see :mod:`service.core.readings`). Slots without a sample have no
    measurement and hold the last weather seen (the first one seen before
    any); internal gains not reported come from the residential profile.
    """
    n = (end_s - start_s) // SLOT_S
    time_s = start_s + SLOT_S * np.arange(n, dtype=np.int64)
    t_in = np.full(n, np.nan)
    t_out = np.full(n, np.nan)
    ghi = np.full(n, np.nan)
    q_heat = np.zeros(n)
    q_int = gains_profile(house).q_int_w(time_s, house.time_zone)
    for step in steps:
        k = (step.slot_s - start_s) // SLOT_S
        power_w = step.command_w if step.command_w is not None else step.expected_w
        if 0 <= k < n and power_w is not None:
            q_heat[k] = power_w
    for sample in samples:
        k = (sample.time_s - start_s) // SLOT_S
        if not 0 <= k < n:
            continue
        if sample.t_in_c is not None:
            t_in[k] = sample.t_in_c
        t_out[k], ghi[k] = sample.t_out_c, sample.ghi_wm2
        if sample.q_heat_w is not None:
            q_heat[k] = sample.q_heat_w
        if sample.q_int_w is not None:
            q_int[k] = sample.q_int_w
    for step in steps:  # readings judged unbelievable feed neither predictor nor fit
        k = (step.slot_s - start_s) // SLOT_S
        if 0 <= k < n and step.reading in (SPIKE, STUCK):
            t_in[k] = np.nan
    known = np.flatnonzero(np.isfinite(t_out))
    if known.size == 0:
        t_out[:], ghi[:] = 0.0, 0.0
    else:
        # Hold the last value seen; before the first, the first.
        index = np.maximum.accumulate(np.where(np.isfinite(t_out), np.arange(n), -1))
        index[index < 0] = known[0]
        t_out, ghi = t_out[index], ghi[index]
    return Series(
        time_s=time_s, t_in_c=t_in, t_out_c=t_out, ghi_wm2=ghi, q_heat_w=q_heat, q_int_w=q_int
    )


def backoff_settings(house: House) -> BackoffSettings | None:
    """The house's back-off settings; None when it is off (the paper's band)."""
    if house.backoff_quantile is None:
        return None
    return BackoffSettings(quantile=house.backoff_quantile, upper=house.backoff_upper)


def house_config(house: House, sensor: SensorRules) -> HouseConfig:
    """The house's settings as its controller reads them (:mod:`service.core.controller`).

    Prices are known as they are stored (no publication hour): a client puts
    a day's prices when the market publishes them.
    """
    return HouseConfig(
        rules=StepRules(
            mode=house.mode,  # type: ignore[arg-type]  # checked by the schema and the step
            q_max_w=house.q_max_w,
            adaptation=AdaptationSettings(
                strategy=house.strategy,  # type: ignore[arg-type]
                error_mode=house.error_mode,  # type: ignore[arg-type]
                window=house.error_window,
                threshold_k=house.error_threshold_k,
                training_days=house.training_days,
            ),
            sensor=sensor,
            command=house.command,
        ),
        horizon_slots=house.horizon_slots,
        time_zone=house.time_zone,
        schedule=comfort_schedule(house.comfort),
        gains=gains_profile(house),
        backoff=backoff_settings(house),
        peak_weight_per_kw=house.peak_weight_per_kw,
        price_publish_hour=None,
        phase_s=phase_of(house.id),
        heat_source=heat_source_of(house.heat_source),
    )


def recent_slots(
    record: Series, samples: Sequence[SampleLike], steps: Sequence[StepLike], n: int
) -> tuple[SlotRecord, ...]:
    """The last ``n`` slots of ``record`` (which ends at slot k−1) as the step remembers them.

    The reading is the one received (a spike's too, which ``record`` leaves
    out); the inputs are the record's; verdict and state are the step's; the
    setpoint the step's, where the slot's sample reported the power the device
    drew (what the device's response learns from).
    """
    n = min(n, len(record))
    first = int(record.time_s[len(record) - n]) if n else 0
    raw = {s.time_s: s.t_in_c for s in samples if s.time_s >= first}
    metered = {s.time_s for s in samples if s.time_s >= first and s.q_heat_w is not None}
    ran = {s.slot_s: s for s in steps if s.slot_s >= first}
    u = record.u
    out = []
    for k in range(len(record) - n, len(record)):
        slot = int(record.time_s[k])
        y = raw.get(slot)
        step = ran.get(slot)
        out.append(
            SlotRecord(
                slot_s=slot,
                y=float("nan") if y is None else float(y),
                u=(float(u[k, 0]), float(u[k, 1]), float(u[k, 2]), float(u[k, 3])),
                verdict=None if step is None else (step.reading or OK),
                x_filt=None if step is None else (step.ti_filt_c, step.te_filt_c),
                setpoint_c=None
                if step is None or step.setpoint_c is None or slot not in metered
                else float(step.setpoint_c),
            )
        )
    return tuple(out)


def step_row(
    house: House, decision: Decision, plan: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The stored form of a step's decision, as a plain row for one batched ``INSERT``.

    ``plan``: the plan as a document already (it is published too), else made here.
    """
    if plan is None and decision.plan is not None:
        plan = decision.plan.as_dict()
    return {
        "house_id": house.id,
        "slot_s": decision.slot_s,
        "t_in_c": decision.reading_c if np.isfinite(decision.reading_c) else None,
        "predicted_c": decision.x_pred[0],
        "error_c": decision.innovation_c if np.isfinite(decision.innovation_c) else None,
        "error_s": decision.error_s,
        "ti_filt_c": decision.x_filt[0],
        "te_filt_c": decision.x_filt[1],
        "command_w": decision.command_w,
        "setpoint_c": decision.setpoint_c,
        "expected_w": decision.expected_w if decision.setpoint_c is not None else None,
        "mode": house.mode,
        "status": decision.status,
        "plan": plan,
        "version": decision.version,
        "solve_time_s": None if decision.plan is None else decision.plan.solve_time_s,
        "created_s": repo.now_s(),
        "reading": decision.verdict,
        "flags": ",".join(decision.flags) or None,
    }


def command_of(
    house: House,
    slot_s: int,
    mode: str,
    command_w: float | None,
    setpoint_c: float | None,
    status: str,
    version: int,
) -> CommandMessage | None:
    """The command of a step (unsigned): what the radiators do over its slot.

    Only ``mpc`` and ``manual`` steps command; ``manual`` ones the house's setpoint, a setpoint
    house's ``mpc`` ones the plan's target.
    """
    if mode not in ("mpc", "manual"):
        return None
    return CommandMessage(
        house=house.id,
        slot=from_s(slot_s),
        valid_until=from_s(slot_s + SLOT_S),
        mode=mode,
        q_heat_w=command_w,
        setpoint_c=house.manual_setpoint_c if mode == "manual" else setpoint_c,
        status=status,
        parameter_version=version,
    )
