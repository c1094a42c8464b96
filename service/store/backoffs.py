"""The queries of the back-offs learned for each house and version. The caller owns the
transaction."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.store import repo
from service.store.models import BackoffRow


def of_houses(db: Session, house_ids: Sequence[str]) -> dict[str, dict[int, BackoffRow]]:
    """The houses' stored back-offs, by house and version: one query."""
    out: dict[str, dict[int, BackoffRow]] = {}
    if house_ids:
        for row in db.scalars(select(BackoffRow).where(BackoffRow.house_id.in_(house_ids))):
            out.setdefault(row.house_id, {})[row.version] = row
    return out


def of_version(db: Session, house_id: str, version: int) -> BackoffRow | None:
    return db.get(BackoffRow, (house_id, version))


def store(db: Session, rows: Sequence[BackoffRow]) -> None:
    """Store learned back-offs, each replacing the one of its house and version: one upsert,
    whose first statement is the write (SQLite then waits for its writer's lock, never
    fails)."""
    repo.upsert(db, BackoffRow, [_fields(r) for r in rows], keys=("house_id", "version"))


def store_missing(db: Session, rows: Sequence[BackoffRow]) -> None:
    """Store back-offs of house versions that have none yet: a key taken is kept (two
    replicas may both step a new house's first slots)."""
    repo.insert_missing(db, BackoffRow, [_fields(r) for r in rows], keys=("house_id", "version"))


def _fields(row: BackoffRow) -> dict[str, Any]:
    return {c.name: getattr(row, c.name) for c in BackoffRow.__table__.columns}
