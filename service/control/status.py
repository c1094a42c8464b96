"""A house's status and alarms, from its stored steps: one document for Zenoh, REST and /health.

An alarm is something a person should look at. They come from the last
control step, so they clear by themselves when the cause does:

- the indoor reading is missing, or judged a spike or stuck, and since when;
- the safe command is out instead of the plan's (sensor limit, solver trouble);
- the forecast is missing (the plan is on persistence) or too short.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from typing import Any
from zoneinfo import ZoneInfo

from sqlalchemy.orm import Session

from service.control.houses import mode_reason
from service.core.horizon import HELD_LAST_VALUE, PERSISTENCE
from service.core.readings import MISSING, OK, SENSOR_LIMIT
from service.core.series import SLOT_S
from service.schemas.common import from_s
from service.store import repo
from service.store.models import ControlStep, House, Sample

SLOT_H = SLOT_S / 3600

LOOK_BACK_SLOTS = 96  # how far back "since" is looked for


def alarms(db: Session, house: House, last: ControlStep | None) -> list[str]:
    if last is None:
        return []
    found: list[str] = []
    flags = set((last.flags or "").split(",")) - {""}
    reading = last.reading or OK
    if reading != OK:
        steps = repo.steps_between(
            db, house.id, last.slot_s - LOOK_BACK_SLOTS * SLOT_S, last.slot_s + SLOT_S
        )
        since = last.slot_s
        for step in reversed(steps):
            if (step.reading or OK) == OK:
                break
            since = step.slot_s
        what = "silent" if reading == MISSING else f"{reading} (its readings are ignored)"
        found.append(f"indoor sensor {what} since {from_s(since).isoformat()}")
    if SENSOR_LIMIT in flags:
        found.append("safe command: no believed indoor reading for too long to plan on")
    if last.status not in ("optimal", "inaccurate", "manual"):
        found.append(f"MPC {last.status}: safe command")
    if PERSISTENCE in flags:
        found.append("no weather forecast: the plan assumes the last days' weather again")
    elif HELD_LAST_VALUE in flags:
        found.append("weather forecast shorter than the horizon: its last value is held")
    return found


def house_status(db: Session, house: House) -> dict[str, Any]:
    last = repo.last_step(db, house.id)
    job = repo.open_job(db, house.id)
    return {
        "schema_version": 1,
        "house": house.id,
        "mode": house.mode,
        "mode_reason": mode_reason(house),
        "active_version": house.active_version,
        "last_slot": from_s(last.slot_s).isoformat() if last else None,
        "last_status": last.status if last else None,
        "reading": last.reading if last else None,
        "error_s": last.error_s if last else None,
        "job": job.status if job else None,
        "alarms": alarms(db, house, last),
    }


def local_midnight_s(time_s: int, time_zone: str) -> int:
    """The start of the local day of ``time_s`` in ``time_zone`` (UTC seconds)."""
    local = datetime.fromtimestamp(time_s, ZoneInfo(time_zone))
    return int(local.replace(hour=0, minute=0, second=0, microsecond=0).timestamp())


def energy_kwh(samples: Sequence[Sample], steps: Sequence[ControlStep]) -> float:
    """Heating energy over the slots of ``samples`` and ``steps`` (measured power first):
    ``Σ q_heat_w · 0.25 h / 1000``."""
    power_w = {s.slot_s: s.command_w for s in steps if s.command_w is not None}
    power_w.update({s.time_s: s.q_heat_w for s in samples if s.q_heat_w is not None})
    return sum(power_w.values()) * SLOT_H / 1000


def energy_today_kwh(db: Session, house: House, now_s: int) -> float:
    """The house's heating energy (kWh) over its local day up to the slot of ``now_s``."""
    midnight_s = local_midnight_s(now_s, house.time_zone)
    samples = repo.samples_between(db, house.id, midnight_s, now_s + SLOT_S)
    steps = repo.steps_between(db, house.id, midnight_s, now_s + SLOT_S)
    return energy_kwh(samples, steps)
