"""All queries of the service. Repositories never commit: the caller owns the transaction.

Claims shared by replicas on one database (see docs/replicas.md): a job is
taken with ``SELECT … FOR UPDATE SKIP LOCKED`` and held by a lease; a
house's step of a slot is claimed in ``step_claims`` with a lease. Leases
are in the callers' clock (``now_s``): replicas on several machines keep
their clocks in sync (NTP), well within a lease.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any, Literal, NamedTuple

from sqlalchemy import and_, delete, func, insert, or_, select, update
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from service.store.models import (
    ControlStep,
    ForecastPoint,
    House,
    Job,
    Override,
    ParameterSet,
    Price,
    Replica,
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


def insert_missing(
    session: Session, model: Any, rows: Sequence[dict[str, Any]], keys: Sequence[str]
) -> None:
    """Insert those of ``rows`` whose key is not stored yet (``ON CONFLICT DO NOTHING``)."""
    if rows:
        session.execute(_insert(session, model).on_conflict_do_nothing(index_elements=keys), rows)


def _insert(session: Session, model: Any) -> Any:
    """The dialect's ``INSERT`` with ``ON CONFLICT`` (SQLite's or PostgreSQL's)."""
    if session.get_bind().dialect.name == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as pg_insert

        return pg_insert(model)
    return sqlite_insert(model)


def jobs_before(session: Session, house_id: str, job_id: int, *, trigger: str) -> int:
    """How many jobs of ``trigger`` the house had before job ``job_id``."""
    return int(
        session.scalar(
            select(func.count())
            .select_from(Job)
            .where(Job.house_id == house_id, Job.id < job_id, Job.trigger == trigger)
        )
        or 0
    )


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


def renew_steps(
    session: Session, slot_s: int, house_ids: Sequence[str], owner: str, until_s: int
) -> None:
    """Extend ``owner``'s claims of ``slot_s`` on ``house_ids`` (while their steps run).

    Only claims that still exist and are ``owner``'s: a claim released with
    its step, or taken over by another replica, stays as it is.
    """
    session.execute(
        update(StepClaim)
        .where(StepClaim.slot_s == slot_s, StepClaim.house_id.in_(house_ids))
        .where(StepClaim.owner == owner)
        .values(lease_expires_s=until_s)
    )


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


def prune_ended_step_claims(session: Session, before_s: int) -> int:
    """Forget the claims whose lease ended before ``before_s`` (a dead or failed step's, long
    since: the sim clock's slots are not the wall's, so the age is the lease's, not the slot's)."""
    result: Any = session.execute(delete(StepClaim).where(StepClaim.lease_expires_s < before_s))
    return int(result.rowcount)


def jobs_of(session: Session, house_id: str) -> list[Job]:
    return list(session.scalars(select(Job).where(Job.house_id == house_id).order_by(Job.id)))


def count_jobs(session: Session, status: str) -> int:
    return int(
        session.scalar(select(func.count()).select_from(Job).where(Job.status == status)) or 0
    )


def houses(session: Session) -> list[House]:
    return list(session.scalars(select(House).order_by(House.id)))


def house_ids(session: Session) -> list[str]:
    return list(session.scalars(select(House.id)))


def existing_house_ids(session: Session, house_ids: Iterable[str]) -> set[str]:
    """Those of ``house_ids`` that name a house."""
    ids = set(house_ids)
    return set(session.scalars(select(House.id).where(House.id.in_(ids)))) if ids else set()


def insert_steps(session: Session, rows: Sequence[dict[str, Any]]) -> None:
    """A batch's control steps in one ``INSERT`` of plain rows (not ORM objects)."""
    if rows:
        session.execute(insert(ControlStep), rows)


def stored_since(
    session: Session, house_id: str, kind: Literal["forecast", "prices"], since_s: int
) -> bool:
    """Whether a forecast point (or a price) of the house was stored at ``since_s`` or later."""
    if kind == "forecast":
        column, model_house = ForecastPoint.issued_s, ForecastPoint.house_id
    else:
        column, model_house = Price.received_s, Price.house_id
    newer = select(column).where(model_house == house_id, column >= since_s).limit(1)
    return session.scalar(newer) is not None


# --- a slot's reads for a batch of houses (the control step's loader) -------------------


def houses_by_id(session: Session, house_ids: Sequence[str], *, lock: bool) -> dict[str, House]:
    """The houses of ``house_ids``; with ``lock`` their rows locked, in id order (PostgreSQL).

    The lock keeps a job result recorded by another replica from landing in
    the middle of a step; taking the rows in id order keeps two batches that
    share houses from deadlocking.
    """
    query = select(House).where(House.id.in_(house_ids)).order_by(House.id)
    if lock:
        query = query.with_for_update()
    return {h.id: h for h in session.scalars(query)}


def stepped_at(session: Session, slot_s: int, house_ids: Sequence[str]) -> set[str]:
    """Those of ``house_ids`` whose step of ``slot_s`` is stored."""
    return set(
        session.scalars(
            select(ControlStep.house_id).where(
                ControlStep.slot_s == slot_s, ControlStep.house_id.in_(house_ids)
            )
        )
    )


def last_steps(
    session: Session, house_ids: Sequence[str] | None = None, before_s: int | None = None
) -> dict[str, ControlStep]:
    """Each house's last step (before ``before_s``), in one query; of every house unless
    ``house_ids`` says which. Houses without one are left out."""
    last = select(ControlStep.house_id, func.max(ControlStep.slot_s).label("slot_s"))
    if house_ids is not None:
        last = last.where(ControlStep.house_id.in_(house_ids))
    if before_s is not None:
        last = last.where(ControlStep.slot_s < before_s)
    newest = last.group_by(ControlStep.house_id).subquery()
    query = select(ControlStep).join(
        newest,
        and_(ControlStep.house_id == newest.c.house_id, ControlStep.slot_s == newest.c.slot_s),
    )
    return {s.house_id: s for s in session.scalars(query)}


class SampleRow(NamedTuple):
    """A sample as the batch loader reads it: a plain row, not an ORM object (a twentieth
    of the cost to build, and a slot reads some hundred of them per house)."""

    house_id: str
    time_s: int
    t_in_c: float | None
    t_out_c: float
    ghi_wm2: float
    q_heat_w: float | None
    q_int_w: float | None


class StepRow(NamedTuple):
    """A stored step as the batch loader reads it (what the next steps need of it)."""

    house_id: str
    slot_s: int
    command_w: float | None
    expected_w: float | None
    setpoint_c: float | None
    reading: str | None
    ti_filt_c: float
    te_filt_c: float


class ForecastRow(NamedTuple):
    house_id: str
    time_s: int
    t_out_c: float
    ghi_wm2: float
    q_int_w: float | None


def _rows(session: Session, row: Any, query: Any) -> dict[str, list[Any]]:
    """``query``'s rows as ``row`` tuples, grouped by house, in the query's order."""
    grouped: dict[str, list[Any]] = {}
    for values in session.execute(query):
        grouped.setdefault(values[0], []).append(row._make(values))
    return grouped


def samples_of(
    session: Session, house_ids: Sequence[str], start_s: int, end_s: int
) -> dict[str, list[SampleRow]]:
    """Each house's samples with ``start_s <= time_s < end_s``, in time order."""
    columns = [getattr(Sample, name) for name in SampleRow._fields]
    return _rows(
        session,
        SampleRow,
        select(*columns)
        .where(Sample.house_id.in_(house_ids))
        .where(Sample.time_s >= start_s, Sample.time_s < end_s)
        .order_by(Sample.house_id, Sample.time_s),
    )


def steps_of(
    session: Session, house_ids: Sequence[str], start_s: int, end_s: int
) -> dict[str, list[StepRow]]:
    """Each house's steps with ``start_s <= slot_s < end_s``, in time order."""
    columns = [getattr(ControlStep, name) for name in StepRow._fields]
    return _rows(
        session,
        StepRow,
        select(*columns)
        .where(ControlStep.house_id.in_(house_ids))
        .where(ControlStep.slot_s >= start_s, ControlStep.slot_s < end_s)
        .order_by(ControlStep.house_id, ControlStep.slot_s),
    )


def first_samples_s(session: Session, house_ids: Sequence[str]) -> dict[str, int]:
    """Each house's first sample time (houses without samples are left out)."""
    rows = session.execute(
        select(Sample.house_id, func.min(Sample.time_s))
        .where(Sample.house_id.in_(house_ids))
        .group_by(Sample.house_id)
    )
    return {house_id: int(first) for house_id, first in rows}


def newest_samples_s(session: Session, house_ids: Sequence[str]) -> dict[str, int]:
    """Each house's newest sample time (houses without samples are left out)."""
    rows = session.execute(
        select(Sample.house_id, func.max(Sample.time_s))
        .where(Sample.house_id.in_(house_ids))
        .group_by(Sample.house_id)
    )
    return {house_id: int(newest) for house_id, newest in rows}


def last_steps_s(session: Session, house_ids: Sequence[str]) -> dict[str, int]:
    """Each house's last stepped slot (houses never stepped are left out)."""
    rows = session.execute(
        select(ControlStep.house_id, func.max(ControlStep.slot_s))
        .where(ControlStep.house_id.in_(house_ids))
        .group_by(ControlStep.house_id)
    )
    return {house_id: int(last) for house_id, last in rows}


def forecasts_of(
    session: Session, house_ids: Sequence[str], start_s: int, end_s: int
) -> dict[str, list[ForecastRow]]:
    """Each house's forecast points with ``start_s <= time_s <= end_s``, in time order."""
    columns = [getattr(ForecastPoint, name) for name in ForecastRow._fields]
    return _rows(
        session,
        ForecastRow,
        select(*columns)
        .where(ForecastPoint.house_id.in_(house_ids))
        .where(ForecastPoint.time_s >= start_s, ForecastPoint.time_s <= end_s)
        .order_by(ForecastPoint.house_id, ForecastPoint.time_s),
    )


def overrides_of(
    session: Session, house_ids: Sequence[str], start_s: int, end_s: int
) -> dict[str, list[Override]]:
    """Each house's overrides that overlap ``[start_s, end_s)``."""
    grouped: dict[str, list[Override]] = {}
    for override in session.scalars(
        select(Override).where(
            Override.house_id.in_(house_ids), Override.end_s > start_s, Override.start_s < end_s
        )
    ):
        grouped.setdefault(override.house_id, []).append(override)
    return grouped


def houses_with_open_job(session: Session, house_ids: Sequence[str]) -> set[str]:
    """Those of ``house_ids`` with a re-identification queued or running."""
    return set(
        session.scalars(
            select(Job.house_id).where(
                Job.house_id.in_(house_ids), Job.status.in_(("queued", "running"))
            )
        )
    )


def houses_with_reading(session: Session, slot_s: int) -> list[str]:
    """Houses with a model whose sample of ``slot_s`` has an indoor reading, by id."""
    return list(
        session.scalars(
            select(Sample.house_id)
            .join(House, House.id == Sample.house_id)
            .where(Sample.time_s == slot_s, Sample.t_in_c.is_not(None))
            .where(House.active_version.is_not(None))
            .order_by(Sample.house_id)
        )
    )


def abandoned_claims(session: Session, now_s: int) -> list[str]:
    """Houses with a claim whose lease ended at or before ``now_s`` and no step at or after it.

    A replica releases its claims with the steps it stores (in the same
    transaction), so what is left here was claimed by one that died or
    froze: its houses' newest slots are for another replica to step.
    """
    stepped = select(ControlStep.house_id).where(
        ControlStep.house_id == StepClaim.house_id, ControlStep.slot_s >= StepClaim.slot_s
    )
    return list(
        session.scalars(
            select(StepClaim.house_id)
            .where(StepClaim.lease_expires_s <= now_s, ~stepped.exists())
            .distinct()
            .order_by(StepClaim.house_id)
        )
    )


# --- the replicas sharing the houses (docs/replicas.md) ---------------------------------


def renew_replica(session: Session, name: str, now_s: int, lease_s: int) -> list[str]:
    """Write ``name``'s lease (``now_s + lease_s``) and return the live replicas, by name.

    Live: a lease that ends after ``now_s``; ``name`` is always one of them.
    One upsert and one read, whatever the number of houses.
    """
    stmt = _insert(session, Replica)
    stmt = stmt.on_conflict_do_update(
        index_elements=["name"], set_={"lease_expires_s": stmt.excluded.lease_expires_s}
    )
    session.execute(stmt, [{"name": name, "started_s": now_s, "lease_expires_s": now_s + lease_s}])
    return live_replicas(session, now_s)


def live_replicas(session: Session, now_s: int) -> list[str]:
    """The replicas whose lease ends after ``now_s``, by name."""
    return list(
        session.scalars(
            select(Replica.name).where(Replica.lease_expires_s > now_s).order_by(Replica.name)
        )
    )


def remove_replica(session: Session, name: str) -> None:
    """``name`` stops (or its lease ended long ago): the others take its houses at once."""
    session.execute(delete(Replica).where(Replica.name == name))


def prune_replicas(session: Session, before_s: int) -> int:
    """Forget the replicas whose lease ended before ``before_s`` (dead ones, long since)."""
    result: Any = session.execute(delete(Replica).where(Replica.lease_expires_s < before_s))
    return int(result.rowcount)
