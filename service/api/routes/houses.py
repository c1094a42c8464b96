"""Houses, their comfort schedule and overrides, their plan and control steps."""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
from fastapi import APIRouter, Query, Request
from sqlalchemy.orm import Session

from service.api.deps import ControlDep, QueryTime, RowId, SettingsDep, StoreDep, Writer
from service.api.errors import ConflictError, InvalidError, NotFoundError
from service.bus.signing import house_key, sign
from service.control import houses
from service.control.data import comfort_schedule, command_of
from service.control.status import house_status
from service.core.comfort import ComfortError
from service.core.comfort import Override as CoreOverride
from service.core.prices import peak_hour_kw
from service.core.series import FOREVER_S, SLOT_S
from service.schemas.bus import CommandMessage
from service.schemas.common import from_s, to_s
from service.schemas.house import (
    NULLABLE_SETTINGS,
    HeatSourceIn,
    HouseCreate,
    HouseOut,
    HouseUpdate,
    settings_of,
)
from service.schemas.rest import ComfortIn, OverrideIn, OverrideOut, PlanOut, StatusOut, StepOut
from service.store import repo
from service.store.models import House, Override

router = APIRouter(prefix="/houses", tags=["houses"])
ERRORS: dict[int | str, dict[str, Any]] = {404: {"description": "no such house"}}


def house_or_404(db: Session, house_id: str) -> House:
    return houses.get_house(db, house_id)


def house_out(house: House) -> HouseOut:
    # The stored row as it is, unvalidated: a house stored under an earlier
    # release's bounds must still be readable (and patchable to today's).
    settings = settings_of(house)
    settings["heat_source"] = HeatSourceIn.model_construct(**(settings["heat_source"] or {}))
    return HouseOut.model_construct(
        id=house.id,
        **settings,
        active_version=house.active_version,
        shadow_until_identified=house.shadow_until_identified,
    )


@router.post(
    "",
    status_code=201,
    operation_id="create_house",
    dependencies=[Writer],
    responses={409: {"description": "the id is taken"}},
)
def create_house(body: HouseCreate, store: StoreDep) -> HouseOut:
    """A new house; what is not given is the paper's house in Oslo.

    Its first parameter set (version 1, trigger ``default``) is the
    project's example passive house of 160 m², until an upload or an
    identification replaces it. Without a ``mode`` it starts in ``shadow``
    and commands nothing until its first own accepted identification.
    """
    settings = body.model_dump(exclude={"id"})
    with store.begin() as db:
        house = houses.create_house(
            db,
            body.id,
            settings,
            ComfortIn().model_dump(),
            mode_set="mode" in body.model_fields_set,
        )
        return house_out(house)


@router.get("", operation_id="list_houses")
def list_houses(store: StoreDep) -> list[HouseOut]:
    with store() as db:
        return [house_out(h) for h in repo.houses(db)]


@router.get("/{house_id}", operation_id="get_house", responses=ERRORS)
def get_house(house_id: str, store: StoreDep) -> HouseOut:
    with store() as db:
        return house_out(house_or_404(db, house_id))


@router.patch("/{house_id}", operation_id="update_house", dependencies=[Writer], responses=ERRORS)
def update_house(house_id: str, body: HouseUpdate, store: StoreDep) -> HouseOut:
    """Change settings; ``mode`` switches between ``mpc``, ``shadow`` and ``manual``."""
    # ``null`` leaves a setting as it is, except where it means off (the back-off, the peak).
    changes = {
        key: value
        for key, value in body.model_dump(exclude_unset=True).items()
        if value is not None or key in NULLABLE_SETTINGS
    }
    with store.begin() as db:
        house = houses.update_house(house_or_404(db, house_id), changes)
        return house_out(house)


@router.put(
    "/{house_id}/comfort", operation_id="put_comfort", dependencies=[Writer], responses=ERRORS
)
def put_comfort(house_id: str, body: ComfortIn, store: StoreDep) -> ComfortIn:
    """The weekly comfort band in the house's local time."""
    doc = body.model_dump()
    try:
        comfort_schedule(doc)
    except ComfortError as err:
        raise InvalidError(f"comfort: {err}") from err
    with store.begin() as db:
        house_or_404(db, house_id).comfort = doc
    return body


@router.get("/{house_id}/comfort", operation_id="get_comfort", responses=ERRORS)
def get_comfort(house_id: str, store: StoreDep) -> ComfortIn:
    with store() as db:
        return ComfortIn.model_validate(house_or_404(db, house_id).comfort)


@router.post(
    "/{house_id}/overrides",
    status_code=201,
    operation_id="create_override",
    dependencies=[Writer],
    responses=ERRORS,
)
def create_override(house_id: str, body: OverrideIn, store: StoreDep) -> OverrideOut:
    """A temporary band from ``start`` until ``end``, over the schedule."""
    try:
        CoreOverride(to_s(body.start), to_s(body.end), body.low_c, body.high_c)
    except ComfortError as err:
        raise InvalidError(str(err)) from err
    with store.begin() as db:
        house_or_404(db, house_id)
        row = Override(
            house_id=house_id,
            start_s=to_s(body.start),
            end_s=to_s(body.end),
            low_c=body.low_c,
            high_c=body.high_c,
        )
        db.add(row)
        db.flush()
        return override_out(row)


def override_out(row: Override) -> OverrideOut:
    return OverrideOut(
        id=row.id,
        start=from_s(row.start_s),
        end=from_s(row.end_s),
        low_c=row.low_c,
        high_c=row.high_c,
    )


@router.get("/{house_id}/overrides", operation_id="list_overrides", responses=ERRORS)
def list_overrides(house_id: str, store: StoreDep) -> list[OverrideOut]:
    with store() as db:
        house_or_404(db, house_id)
        return [override_out(r) for r in repo.overrides_over(db, house_id, 0, FOREVER_S)]


@router.delete(
    "/{house_id}/overrides/{override_id}",
    status_code=204,
    operation_id="delete_override",
    dependencies=[Writer],
    responses={404: {"description": "no such house or override"}},
)
def delete_override(house_id: str, override_id: RowId, store: StoreDep) -> None:
    """End an override now: the schedule's band applies again from the next step."""
    with store.begin() as db:
        house_or_404(db, house_id)
        row = repo.override(db, house_id, override_id)
        if row is None:
            raise NotFoundError(f"house {house_id!r} has no override {override_id}")
        db.delete(row)


@router.get(
    "/{house_id}/plan",
    operation_id="get_plan",
    responses={404: {"description": "no such house, or no plan yet"}},
)
def get_plan(house_id: str, store: StoreDep) -> PlanOut:
    """The latest plan of the house."""
    with store() as db:
        house_or_404(db, house_id)
        step = repo.last_plan_step(db, house_id)
        if step is None or step.plan is None:
            raise NotFoundError(f"house {house_id!r} has no plan yet")
        return plan_out(house_id, step.plan)


def plan_out(house_id: str, doc: dict[str, Any]) -> PlanOut:
    """A stored plan as answered: the limits it held (the band's, without a back-off), its
    peak hour; plans stored before these keys existed get them here.

    A plan's own peak (the peak term's) counts the energy its first clock hour
    used before it, which the heating planned does not show: it is kept.
    """
    plan = PlanOut(house=house_id, **doc)
    peak_kw = plan.peak_kw
    if peak_kw is None:
        start_s = to_s(plan.start)
        times = np.arange(len(plan.q_heat_w), dtype=np.int64) * SLOT_S + start_s
        peak_kw = peak_hour_kw(times, np.asarray(plan.q_heat_w, dtype=float))
    return plan.model_copy(
        update={
            "t_low_effective_c": plan.t_low_effective_c or plan.t_low_c,
            "t_up_effective_c": plan.t_up_effective_c or plan.t_up_c,
            "peak_kw": peak_kw,
        }
    )


@router.post(
    "/{house_id}/plan",
    operation_id="plan_now",
    dependencies=[Writer],
    responses={
        404: {"description": "no such house"},
        409: {"description": "nothing to plan on yet (sim clock: no sample), or manual mode"},
    },
)
async def plan_now(house_id: str, store: StoreDep, control: ControlDep) -> PlanOut:
    """Plan now: the current slot's control step, if it has not run, and its plan.

    A house just registered need not wait for the next slot boundary. The
    current slot is the wall clock's, or under the sim clock that of the
    newest sample; a slot already stepped is not stepped again.
    """

    def mode() -> str:
        with store() as db:
            return house_or_404(db, house_id).mode

    if await asyncio.to_thread(mode) == "manual":
        raise ConflictError(f"house {house_id!r} is in manual mode: it does not plan")
    if await control.plan_now(house_id) is None:
        raise ConflictError(f"house {house_id!r} has no sample yet to plan from (sim clock)")
    return await asyncio.to_thread(get_plan, house_id, store)


@router.get(
    "/{house_id}/command",
    operation_id="get_command",
    responses={
        404: {"description": "no such house, or no command yet"},
        409: {"description": "no command_secret set: no command can be signed"},
    },
)
def get_command(house_id: str, store: StoreDep, settings: SettingsDep) -> CommandMessage:
    """The last step's command, signed with the house's key: as published on the bus.

    What a bridge that reaches the service over HTTP applies, after the checks a gateway
    makes (``heatmpc ha``): its slot and ``valid_until`` say when it is stale.
    """
    with store() as db:
        house = house_or_404(db, house_id)
        if settings.command_secret is None:
            raise ConflictError(
                "no command_secret (HEATMPC_COMMAND_SECRET) set: no command can be signed"
            )
        step = repo.last_step(db, house_id)
        command = None
        if step is not None:
            command = command_of(
                house,
                step.slot_s,
                step.mode,
                step.command_w,
                step.setpoint_c,
                step.status,
                step.version,
            )
        if command is None:
            raise NotFoundError(f"house {house_id!r} has no command yet")
    key = house_key(settings.command_secret.get_secret_value().encode(), house_id)
    return sign(command, key)


@router.get("/{house_id}/status", operation_id="get_status", responses=ERRORS)
def get_status(house_id: str, store: StoreDep, request: Request) -> StatusOut:
    """Mode, last step, open job and alarms: what ``heatmpc/{house}/status`` answers on Zenoh."""
    with store() as db:
        house = house_or_404(db, house_id)
        status = house_status(db, house)
    ingress = getattr(request.app.state, "ingress", None)
    dropped = ingress.dropped_of(house_id) if ingress is not None else {}
    return StatusOut(**status, dropped=dropped)


@router.get("/{house_id}/steps", operation_id="list_steps", responses=ERRORS)
def list_steps(
    house_id: str,
    store: StoreDep,
    start: QueryTime = None,
    end: QueryTime = None,
    limit: int = Query(500, ge=1, le=10000),
) -> list[StepOut]:
    """Control-step history, the newest ``limit`` in ``[start, end)``, oldest first."""
    with store() as db:
        house_or_404(db, house_id)
        steps = repo.steps_between(
            db,
            house_id,
            to_s(start) if start else 0,
            to_s(end) if end else FOREVER_S,
            limit=limit,
        )
        return [
            StepOut(
                slot=from_s(s.slot_s),
                t_in_c=s.t_in_c,
                predicted_c=s.predicted_c,
                error_c=s.error_c,
                error_s=s.error_s,
                command_w=s.command_w,
                setpoint_c=s.setpoint_c,
                mode=s.mode,
                status=s.status,
                version=s.version,
                solve_time_s=s.solve_time_s,
                reading=s.reading,
            )
            for s in steps
        ]
