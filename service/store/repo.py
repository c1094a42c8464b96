"""All queries of the service. Repositories never commit: the caller owns the transaction."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from service.store.models import (
    ControlStep,
    ForecastPoint,
    House,
    Job,
    Override,
    ParameterSet,
    Sample,
)


def now_s() -> int:
    return int(time.time())


def upsert(
    session: Session,
    model: Any,
    rows: Sequence[dict[str, Any]],
    keys: Sequence[str],
    keep_if_null: Sequence[str] = (),
) -> None:
    """Insert ``rows``, replacing those with the same key: a resent row is not a duplicate.

    A column in ``keep_if_null`` keeps its stored value when the new row
    leaves it out (a gateway reporting the applied power after the fact does
    not erase the reading).
    """
    if not rows:
        return
    dialect = session.get_bind().dialect.name
    stmt: Any
    if dialect == "sqlite":
        stmt = sqlite_insert(model)
    elif dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as pg_insert

        stmt = pg_insert(model)
    else:  # pragma: no cover - other databases: row by row
        for row in rows:
            session.merge(model(**row))
        return
    columns = [c for c in rows[0] if c not in keys]
    table = model.__table__
    stmt = stmt.on_conflict_do_update(
        index_elements=list(keys),
        set_={
            c: (
                func.coalesce(getattr(stmt.excluded, c), table.c[c])
                if c in keep_if_null
                else getattr(stmt.excluded, c)
            )
            for c in columns
        },
    )
    session.execute(stmt, list(rows))


def samples_between(
    session: Session, house_id: str, start_s: int, end_s: int, limit: int | None = None
) -> list[Sample]:
    """Samples with ``start_s <= time_s < end_s``, in time order (the first ``limit``)."""
    query = (
        select(Sample)
        .where(Sample.house_id == house_id, Sample.time_s >= start_s, Sample.time_s < end_s)
        .order_by(Sample.time_s)
    )
    return list(session.scalars(query if limit is None else query.limit(limit)))


def last_plan_step(session: Session, house_id: str) -> ControlStep | None:
    return session.scalars(
        select(ControlStep)
        .where(ControlStep.house_id == house_id, ControlStep.plan.is_not(None))
        .order_by(ControlStep.slot_s.desc())
        .limit(1)
    ).first()


def first_sample_s(session: Session, house_id: str) -> int | None:
    value = session.scalar(select(func.min(Sample.time_s)).where(Sample.house_id == house_id))
    return None if value is None else int(value)


def pending_slots(session: Session, house_id: str, after_s: int) -> list[int]:
    """Slots after ``after_s`` (the last step's) with a sample, an indoor reading or not."""
    return list(
        session.scalars(
            select(Sample.time_s)
            .where(Sample.house_id == house_id, Sample.time_s > after_s)
            .order_by(Sample.time_s)
        )
    )


def last_step(session: Session, house_id: str, before_s: int | None = None) -> ControlStep | None:
    query = select(ControlStep).where(ControlStep.house_id == house_id)
    if before_s is not None:
        query = query.where(ControlStep.slot_s < before_s)
    return session.scalars(query.order_by(ControlStep.slot_s.desc()).limit(1)).first()


def steps_between(
    session: Session, house_id: str, start_s: int, end_s: int, limit: int | None = None
) -> list[ControlStep]:
    query = (
        select(ControlStep)
        .where(ControlStep.house_id == house_id, ControlStep.slot_s >= start_s)
        .where(ControlStep.slot_s < end_s)
        .order_by(ControlStep.slot_s.desc())
    )
    if limit is not None:
        query = query.limit(limit)
    return list(reversed(list(session.scalars(query))))


def forecast_from(session: Session, house_id: str, start_s: int, end_s: int) -> list[ForecastPoint]:
    return list(
        session.scalars(
            select(ForecastPoint)
            .where(
                ForecastPoint.house_id == house_id,
                ForecastPoint.time_s >= start_s,
                ForecastPoint.time_s <= end_s,
            )
            .order_by(ForecastPoint.time_s)
        )
    )


def overrides_over(session: Session, house_id: str, start_s: int, end_s: int) -> list[Override]:
    return list(
        session.scalars(
            select(Override).where(
                Override.house_id == house_id, Override.end_s > start_s, Override.start_s < end_s
            )
        )
    )


def override(session: Session, house_id: str, override_id: int) -> Override | None:
    return session.scalars(
        select(Override).where(Override.house_id == house_id, Override.id == override_id)
    ).first()


def parameter_set(session: Session, house_id: str, version: int) -> ParameterSet | None:
    return session.scalars(
        select(ParameterSet).where(
            ParameterSet.house_id == house_id, ParameterSet.version == version
        )
    ).first()


def parameter_sets(session: Session, house_id: str) -> list[ParameterSet]:
    return list(
        session.scalars(
            select(ParameterSet)
            .where(ParameterSet.house_id == house_id)
            .order_by(ParameterSet.version)
        )
    )


def next_version(session: Session, house_id: str) -> int:
    value = session.scalar(
        select(func.max(ParameterSet.version)).where(ParameterSet.house_id == house_id)
    )
    return 1 if value is None else int(value) + 1


def open_job(session: Session, house_id: str) -> Job | None:
    return session.scalars(
        select(Job).where(Job.house_id == house_id, Job.status.in_(("queued", "running")))
    ).first()


def next_queued_job(session: Session) -> Job | None:
    return session.scalars(
        select(Job).where(Job.status == "queued").order_by(Job.id).limit(1)
    ).first()


def jobs_of(session: Session, house_id: str) -> list[Job]:
    return list(session.scalars(select(Job).where(Job.house_id == house_id).order_by(Job.id)))


def count_jobs(session: Session, status: str) -> int:
    return int(
        session.scalar(select(func.count()).select_from(Job).where(Job.status == status)) or 0
    )


def houses(session: Session) -> list[House]:
    return list(session.scalars(select(House).order_by(House.id)))
