"""All queries of the service. Repositories never commit: the caller owns the transaction.

Claims shared by replicas on one database (see docs/replicas.md): a job is
taken with ``SELECT … FOR UPDATE SKIP LOCKED`` and held by a lease; a
house's step of a slot is claimed in ``step_claims`` with a lease. Leases
are in the callers' clock (``now_s``): replicas on several machines keep
their clocks in sync (NTP), well within a lease.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from sqlalchemy import delete, func, or_, select, update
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
    StepClaim,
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
    if session.get_bind().dialect.name not in ("sqlite", "postgresql"):
        for row in rows:  # pragma: no cover - other databases: row by row
            session.merge(model(**row))
        return
    stmt = _insert(session, model)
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
    session: Session,
    house_id: str,
    start_s: int,
    end_s: int,
    limit: int | None = None,
    *,
    newest: int | None = None,
) -> list[Sample]:
    """Samples with ``start_s <= time_s < end_s``, in time order (the first ``limit``, or the
    last ``newest``)."""
    query = select(Sample).where(
        Sample.house_id == house_id, Sample.time_s >= start_s, Sample.time_s < end_s
    )
    if newest is not None:
        rows = session.scalars(query.order_by(Sample.time_s.desc()).limit(newest))
        return list(reversed(list(rows)))
    query = query.order_by(Sample.time_s)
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


def last_steps(session: Session) -> dict[str, ControlStep]:
    """Every house's newest step, in one query."""
    newest = (
        select(ControlStep.house_id, func.max(ControlStep.slot_s).label("slot_s"))
        .group_by(ControlStep.house_id)
        .subquery()
    )
    rows = session.scalars(
        select(ControlStep).join(
            newest,
            (ControlStep.house_id == newest.c.house_id) & (ControlStep.slot_s == newest.c.slot_s),
        )
    )
    return {step.house_id: step for step in rows}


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


def _insert(session: Session, model: Any) -> Any:
    """The dialect's ``INSERT`` with ``ON CONFLICT`` (SQLite's or PostgreSQL's)."""
    if session.get_bind().dialect.name == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as pg_insert

        return pg_insert(model)
    return sqlite_insert(model)


def next_queued_job(session: Session) -> Job | None:
    """The oldest queued job, its row locked until the transaction ends.

    On PostgreSQL ``FOR UPDATE SKIP LOCKED``: replicas claiming at the same
    moment each get a different job, none waits for another. SQLite has one
    writer at a time and no row locks (SQLAlchemy renders no ``FOR UPDATE``
    there): the transaction that claims is alone anyway.
    """
    return session.scalars(
        select(Job)
        .where(Job.status == "queued")
        .order_by(Job.id)
        .limit(1)
        .with_for_update(skip_locked=True)
    ).first()


def claim_job(session: Session, job: Job, owner: str, now_s: int, lease_s: int) -> None:
    """``job`` (locked by :func:`next_queued_job`) runs on ``owner`` until ``now_s + lease_s``."""
    job.status = "running"
    job.started_s = now_s
    job.attempts += 1
    job.claimed_by = owner
    job.lease_expires_s = now_s + lease_s


def renew_job_lease(session: Session, job_id: int, owner: str, attempt: int, until_s: int) -> bool:
    """Extend a running job's lease; False when the job is no longer ``owner``'s ``attempt``.

    The attempt tells one claim from the next: a job queued again after its
    lease ran out and claimed anew, even by the same replica, is another claim.
    """
    result: Any = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status == "running")
        .where(Job.claimed_by == owner, Job.attempts == attempt)
        .values(lease_expires_s=until_s)
    )
    return bool(result.rowcount == 1)


def owned_job(session: Session, job_id: int, owner: str, attempt: int) -> Job | None:
    """The job, row-locked, if it still runs as ``owner``'s ``attempt`` (its result counts)."""
    job = session.get(Job, job_id, with_for_update=True, populate_existing=True)
    if job is None or job.status != "running":
        return None
    return job if (job.claimed_by, job.attempts) == (owner, attempt) else None


def requeue_jobs(session: Session, expired_before_s: int | None) -> int:
    """Running jobs whose lease ended before ``expired_before_s`` go back to the queue.

    ``None``: every running job (one replica starting on its own SQLite file,
    where a running job can only be one that a stopped process left). A job
    of the first release, without a lease, counts as expired.
    """
    query = update(Job).where(Job.status == "running")
    if expired_before_s is not None:
        query = query.where(
            or_(Job.lease_expires_s.is_(None), Job.lease_expires_s < expired_before_s)
        )
    values = {"status": "queued", "started_s": None, "claimed_by": None, "lease_expires_s": None}
    result: Any = session.execute(query.values(**values))
    return int(result.rowcount)


def claim_steps(
    session: Session,
    slot_s: int,
    house_ids: Sequence[str],
    owner: str,
    now_s: int,
    lease_s: int,
) -> list[str]:
    """Claim the steps of ``slot_s`` for ``house_ids``; the houses ``owner`` now holds.

    A house is ``owner``'s when no replica held its slot, when ``owner``
    already did (the lease is renewed to ``now_s + lease_s``), or when its
    holder's lease ended at or before ``now_s``. One statement:
    ``INSERT … ON CONFLICT (house_id, slot_s) DO UPDATE … WHERE`` the row is
    free, ``RETURNING`` the rows written. On PostgreSQL a replica claiming a
    house that another's open transaction just claimed waits for that
    commit, then sees the claim taken; commit a claim at once, before the
    steps run. Whether the step is done is ``control_steps``' to say: a
    claim keeps two replicas from computing it at the same time.
    """
    if not house_ids:
        return []
    stmt = _insert(session, StepClaim)
    until_s = now_s + lease_s
    stmt = stmt.on_conflict_do_update(
        index_elements=["house_id", "slot_s"],
        set_={"owner": stmt.excluded.owner, "lease_expires_s": stmt.excluded.lease_expires_s},
        where=or_(StepClaim.owner == stmt.excluded.owner, StepClaim.lease_expires_s <= now_s),
    ).returning(StepClaim.house_id)
    rows = [
        {"house_id": h, "slot_s": slot_s, "owner": owner, "lease_expires_s": until_s}
        for h in house_ids
    ]
    return list(session.scalars(stmt, rows))


def houses_to_step(session: Session, slot_s: int, now_s: int, limit: int) -> list[str]:
    """Up to ``limit`` houses (by id) with a model, no step at ``slot_s`` and no live claim on it.

    The candidates a replica offers to :func:`claim_steps`: a house that
    another replica holds is left out until that claim's lease ends.
    """
    stepped = select(ControlStep.house_id).where(ControlStep.slot_s == slot_s)
    held = select(StepClaim.house_id).where(
        StepClaim.slot_s == slot_s, StepClaim.lease_expires_s > now_s
    )
    return list(
        session.scalars(
            select(House.id)
            .where(House.active_version.is_not(None))
            .where(House.id.not_in(stepped), House.id.not_in(held))
            .order_by(House.id)
            .limit(limit)
        )
    )


def release_steps(session: Session, slot_s: int, house_ids: Sequence[str], owner: str) -> None:
    """Give up ``owner``'s claims (a replica stopping): the others may take them at once."""
    session.execute(
        delete(StepClaim).where(
            StepClaim.slot_s == slot_s,
            StepClaim.house_id.in_(house_ids),
            StepClaim.owner == owner,
        )
    )


def prune_step_claims(session: Session, before_slot_s: int) -> int:
    """Forget the claims of slots before ``before_slot_s`` (their steps are stored or lost)."""
    result: Any = session.execute(delete(StepClaim).where(StepClaim.slot_s < before_slot_s))
    return int(result.rowcount)


def jobs_of(session: Session, house_id: str) -> list[Job]:
    return list(session.scalars(select(Job).where(Job.house_id == house_id).order_by(Job.id)))


def count_jobs(session: Session, status: str) -> int:
    return int(
        session.scalar(select(func.count()).select_from(Job).where(Job.status == status)) or 0
    )


def houses(session: Session) -> list[House]:
    return list(session.scalars(select(House).order_by(House.id)))
