"""What the dashboard's pages show, read from the store: plain values, no HTML.

A house's "now" is its last control step's slot (under the simulated clock
the service's wall time says nothing about the house), else the wall time.
Its page puts the last ``days`` and the plan ahead on one slot grid, so that
every chart shares one time axis: each series is a list with one value per
slot (``None`` where it has none), as uPlot takes them.

Energy (kWh) is the measured heating power, else the commanded one, summed
over the slots of the house's local day: ``Σ q_heat_w · 0.25 h / 1000``.
"""

from __future__ import annotations

import functools
import importlib.resources
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

import numpy as np
from sqlalchemy.orm import Session

from service.control.data import comfort_schedule
from service.control.status import alarms, energy_kwh, local_midnight_s
from service.core.comfort import Override as CoreOverride
from service.core.series import SLOT_S
from service.store import repo
from service.store.models import ControlStep, House, Job, ParameterSet

DAY_S = 86_400
PLAN_SLOTS = 96


def local_text(time_s: int | None, time_zone: str) -> str:
    """``2026-01-15 06:45 CET``: a UTC instant on the house's wall clock."""
    if time_s is None:
        return "–"
    return datetime.fromtimestamp(time_s, ZoneInfo(time_zone)).strftime("%Y-%m-%d %H:%M %Z")


def _band(
    db: Session, house: House, time_s: np.ndarray[Any, np.dtype[np.int64]]
) -> tuple[list[float], list[float]]:
    """The comfort band (°C) in force at ``time_s``, overrides included."""
    if time_s.size == 0:
        return [], []
    overrides = [
        CoreOverride(o.start_s, o.end_s, o.low_c, o.high_c)
        for o in repo.overrides_over(db, house.id, int(time_s[0]), int(time_s[-1]) + SLOT_S)
    ]
    low, high = comfort_schedule(house.comfort).band(time_s, house.time_zone, overrides)
    return [float(v) for v in low], [float(v) for v in high]


def _now_s(last: ControlStep | None) -> int:
    return last.slot_s if last is not None else repo.now_s() // SLOT_S * SLOT_S


@dataclass(frozen=True, slots=True)
class FleetRow:
    house: str
    mode: str
    last_slot: str
    last_slot_s: int | None
    status: str
    t_in_c: float | None
    low_c: float
    high_c: float
    energy_today_kwh: float
    active_version: int | None
    alarms: list[str]

    @property
    def comfort(self) -> str:
        """``below``, ``within`` or ``above`` the band; ``unknown`` without a reading."""
        if self.t_in_c is None:
            return "unknown"
        return (
            "below"
            if self.t_in_c < self.low_c
            else "above"
            if self.t_in_c > self.high_c
            else "within"
        )


def fleet(db: Session) -> list[FleetRow]:
    """Each house at its last step: mode, status, indoor against the band, today's energy."""
    rows = []
    for house in repo.houses(db):
        last = repo.last_step(db, house.id)
        now_s = _now_s(last)
        midnight_s = local_midnight_s(now_s, house.time_zone)
        samples = repo.samples_between(db, house.id, midnight_s, now_s + SLOT_S)
        steps = repo.steps_between(db, house.id, midnight_s, now_s + SLOT_S)
        measured = [s.t_in_c for s in samples if s.t_in_c is not None]
        low, high = _band(db, house, np.array([now_s], dtype=np.int64))
        rows.append(
            FleetRow(
                house=house.id,
                mode=house.mode,
                last_slot=local_text(last.slot_s if last else None, house.time_zone),
                last_slot_s=last.slot_s if last else None,
                status=last.status if last else "no step yet",
                t_in_c=measured[-1] if measured else None,
                low_c=low[0],
                high_c=high[0],
                energy_today_kwh=energy_kwh(samples, steps),
                active_version=house.active_version,
                alarms=alarms(db, house, last),
            )
        )
    return rows


@dataclass(frozen=True, slots=True)
class VersionRow:
    version: int
    status: str
    active: bool
    made_by: str
    parent_version: int | None
    rmse_one_step_c: float | None
    rmse_24h_c: float | None
    reason: str
    created: str


@dataclass(frozen=True, slots=True)
class JobRow:
    id: int
    trigger: str
    strategy: str
    status: str
    requested: str
    result_version: int | None
    error: str


@dataclass(frozen=True, slots=True)
class HousePage:
    house: str
    time_zone: str
    mode: str
    active_version: int | None
    last_slot: str
    error_threshold_k: float
    days: int
    # The charts: one slot grid (UTC seconds) and a value or None per slot for each series.
    time_s: list[int]
    series: dict[str, list[float | None]]
    now_s: int
    plan_status: str | None
    versions: list[VersionRow]
    jobs: list[JobRow]
    alarms: list[str]
    counts: dict[str, int] = field(default_factory=dict)


def _made_by(version: ParameterSet, jobs: Sequence[Job]) -> str:
    """Who made a version: the default, an upload, or the job (and what asked for it)."""
    if version.trigger in ("default", "upload"):
        return version.trigger
    job = next((j for j in jobs if j.result_version == version.version), None)
    asked = "ErrorS above its threshold" if version.trigger == "error_s" else version.trigger
    return f"job {job.id} ({asked})" if job is not None else f"job ({asked})"


def _fit(version: ParameterSet, key: str) -> float | None:
    value = (version.fit or {}).get(key)
    return float(value) if isinstance(value, int | float) else None


def house_page(db: Session, house: House, days: int) -> HousePage:
    """The house's last ``days`` and its plan ahead, its versions, jobs and alarms."""
    last = repo.last_step(db, house.id)
    now_s = _now_s(last)
    start_s = now_s - days * DAY_S + SLOT_S
    end_s = now_s + PLAN_SLOTS * SLOT_S  # the plan's last predicted instant
    grid = np.arange(start_s, end_s + SLOT_S, SLOT_S, dtype=np.int64)
    index = {int(t): i for i, t in enumerate(grid)}
    n = grid.size

    def empty() -> list[float | None]:
        return [None] * n

    series = {
        name: empty()
        for name in (
            "t_in_measured_c",
            "t_in_predicted_c",
            "t_in_planned_c",
            "t_out_c",
            "q_heat_measured_w",
            "q_heat_commanded_w",
            "q_heat_planned_w",
            "error_s_k",
        )
    }
    samples = repo.samples_between(db, house.id, start_s, now_s + SLOT_S)
    steps = repo.steps_between(db, house.id, start_s, now_s + SLOT_S)
    for sample in samples:
        i = index[sample.time_s]
        series["t_in_measured_c"][i] = sample.t_in_c
        series["t_out_c"][i] = sample.t_out_c
        series["q_heat_measured_w"][i] = sample.q_heat_w
    for step in steps:
        i = index[step.slot_s]
        series["t_in_predicted_c"][i] = step.predicted_c
        series["q_heat_commanded_w"][i] = step.command_w
        series["error_s_k"][i] = step.error_s
    for point in repo.forecast_from(db, house.id, now_s + SLOT_S, end_s):
        if point.time_s in index:
            series["t_out_c"][index[point.time_s]] = point.t_out_c
    plan_step = repo.last_plan_step(db, house.id)
    plan = plan_step.plan if plan_step is not None else None
    if plan_step is not None and plan is not None:
        for k, (q_w, t_c) in enumerate(zip(plan["q_heat_w"], plan["t_in_c"], strict=True)):
            slot = plan_step.slot_s + k * SLOT_S
            if slot in index and slot > now_s:
                series["q_heat_planned_w"][index[slot]] = q_w
            if slot + SLOT_S in index:  # predicted at the end of slot k
                series["t_in_planned_c"][index[slot + SLOT_S]] = t_c
    low, high = _band(db, house, grid)
    series["t_low_c"] = [*low]
    series["t_up_c"] = [*high]
    series["error_threshold_k"] = [house.error_threshold_k] * n

    jobs = repo.jobs_of(db, house.id)
    versions = [
        VersionRow(
            version=v.version,
            status=v.status,
            active=v.version == house.active_version,
            made_by=_made_by(v, jobs),
            parent_version=v.parent_version,
            rmse_one_step_c=_fit(v, "rmse_one_step_c"),
            rmse_24h_c=_fit(v, "rmse_24h_c"),
            reason=v.reason,
            created=local_text(v.created_s, house.time_zone),
        )
        for v in reversed(repo.parameter_sets(db, house.id))
    ]
    shown_jobs = [j for j in reversed(jobs) if j.status in ("queued", "running")] + [
        j for j in reversed(jobs) if j.status not in ("queued", "running")
    ][:5]
    return HousePage(
        house=house.id,
        time_zone=house.time_zone,
        mode=house.mode,
        active_version=house.active_version,
        last_slot=local_text(last.slot_s if last else None, house.time_zone),
        error_threshold_k=house.error_threshold_k,
        days=days,
        time_s=[int(t) for t in grid],
        series=series,
        now_s=now_s,
        plan_status=str(plan["status"]) if plan is not None else None,
        versions=versions,
        jobs=[
            JobRow(
                id=j.id,
                trigger=j.trigger,
                strategy=j.strategy,
                status=j.status,
                requested=local_text(j.requested_s, house.time_zone),
                result_version=j.result_version,
                error=j.error,
            )
            for j in shown_jobs
        ],
        alarms=alarms(db, house, last),
        counts={"samples": len(samples), "steps": len(steps)},
    )


# Countries whose clocks read 12 hours with am/pm in everyday writing (CLDR's "h" hour format);
# the rest of the world writes 24 hours.
TWELVE_HOUR_COUNTRIES = frozenset(
    "US CA AU NZ IN PK BD PH MY EG SA JO SY IQ SD SO OM YE KW QA BH AE LY DZ MA TN MX CO VE".split()  # noqa: SIM905
)


@functools.cache
def _countries() -> dict[str, str]:
    """Each time zone's country (ISO 3166), from the time zone database's ``zone.tab``."""
    try:
        text = importlib.resources.files("tzdata.zoneinfo").joinpath("zone.tab").read_text()
    except (ModuleNotFoundError, FileNotFoundError):
        try:
            text = Path("/usr/share/zoneinfo/zone.tab").read_text()
        except OSError:
            return {}
    countries = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            fields = line.split("\t")
            if len(fields) >= 3:
                countries[fields[2]] = fields[0]
    return countries


def hour_cycle(time_zone: str) -> str:
    """``h23`` (a 24-hour clock) or ``h12``, as the house's country writes the time."""
    return "h12" if _countries().get(time_zone) in TWELVE_HOUR_COUNTRIES else "h23"


def chart_data(page: HousePage) -> dict[str, Any]:
    """The page's charts as JSON for the browser (times in UTC seconds)."""
    return {
        "time_zone": page.time_zone,
        "hour_cycle": hour_cycle(page.time_zone),
        "now_s": page.now_s,
        "time_s": page.time_s,
        "series": page.series,
    }
