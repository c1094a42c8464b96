"""A house's prices and learned back-off: stored, loaded with a slot's data, learned daily.

Prices are stored per 15-min slot (:func:`service.schemas.price_slots` expands
the rows a client sends), so that a slot's price is one row and a day the
market has not published yet is no row at all: the horizon has NaN there
(:mod:`service.core.prices`: energy where the price is unknown, cost where it
is known). A batch replaces the range it covers, first row to the end of the
last, in the caller's transaction: a refused batch stores nothing.

The back-off (:mod:`service.core.backoff`) is learned per house and
parameter-set version from the house's own stored record (samples and
steps) over the last ``history_days`` before a step, by the core's rule of
when to learn it again (:func:`~service.core.backoff.relearn_due`, shared
with the closed loop): at the first step of a version (whose record is then
the data it was fitted and validated on), and once a day after, at a phase
of the day of the house's own so that a fleet learns spread over the 96
slots, not all in one. A version fitted to the house's record keeps the
margins of the version it replaced (its parent's stored row) as a floor
while the history still overlaps its training days (the core's
:func:`~service.core.backoff.with_predecessor`, shared with the closed
loop). The control service learns it after the slot's step
is stored and published (never between the reading and the command), under
the house's lock; the steps read it with the slot's data. Until a version
has one, or while its record holds too few errors, the documented prior
(:func:`~service.core.backoff.prior_backoff`) holds.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from sqlalchemy import delete, select
from sqlalchemy.orm import Session, sessionmaker

from service.control.data import series_from_rows
from service.core.backoff import (
    Backoff,
    BackoffSettings,
    learned,
    prior_backoff,
    relearn_due,
    with_predecessor,
)
from service.core.horizon import HorizonInputs, slot_starts
from service.core.model import Params3R2C
from service.core.prices import price_slots
from service.core.series import SLOT_S
from service.schemas.rest import PriceIn
from service.store import repo
from service.store.models import BackoffRow, House, Price

DAY_S = 86400


def store_prices(db: Session, house_id: str, rows: Sequence[PriceIn]) -> tuple[int, int, int]:
    """Replace the house's prices over the range of ``rows``: ``(first slot, end, slots)``.

    Takes the house's row lock first (PostgreSQL; SQLite has one writer): two
    overlapping batches under read committed would otherwise both delete the
    range and the second's insert fail on the slots the first inserted.
    """
    slots = price_slots(list(rows))
    first, end = slots[0][0], slots[-1][0] + SLOT_S
    db.execute(select(House.id).where(House.id == house_id).with_for_update())
    db.execute(
        delete(Price).where(Price.house_id == house_id, Price.slot_s >= first, Price.slot_s < end)
    )
    received = repo.now_s()
    db.add_all(
        Price(house_id=house_id, slot_s=slot, price_per_kwh=price, received_s=received)
        for slot, price in slots
    )
    db.flush()
    return first, end, len(slots)


def prices_between(db: Session, house_id: str, start_s: int, end_s: int) -> list[Price]:
    return list(
        db.scalars(
            select(Price)
            .where(Price.house_id == house_id, Price.slot_s >= start_s, Price.slot_s < end_s)
            .order_by(Price.slot_s)
        )
    )


def prices_of(
    db: Session, house_ids: Sequence[str], start_s: int, end_s: int
) -> dict[str, dict[int, float]]:
    """The houses' prices of the slots in ``[start_s, end_s)``, by house and slot: one query."""
    out: dict[str, dict[int, float]] = {}
    if not house_ids:
        return out
    rows = db.execute(
        select(Price.house_id, Price.slot_s, Price.price_per_kwh).where(
            Price.house_id.in_(house_ids), Price.slot_s >= start_s, Price.slot_s < end_s
        )
    )
    for house_id, slot_s, price in rows:
        out.setdefault(house_id, {})[slot_s] = price
    return out


def backoffs_of(db: Session, house_ids: Sequence[str]) -> dict[str, dict[int, BackoffRow]]:
    """The houses' stored back-offs, by house and version: one query."""
    out: dict[str, dict[int, BackoffRow]] = {}
    if house_ids:
        for row in db.scalars(select(BackoffRow).where(BackoffRow.house_id.in_(house_ids))):
            out.setdefault(row.house_id, {})[row.version] = row
    return out


def settings_of(house: House) -> BackoffSettings | None:
    """The house's back-off settings; None when it is off (the paper's band)."""
    if house.backoff_quantile is None:
        return None
    return BackoffSettings(quantile=house.backoff_quantile)


def phase_s(house_id: str) -> int:
    """The house's own slot of the day for the daily learning: a fleet spreads over the day."""
    return (zlib.crc32(house_id.encode()) % (DAY_S // SLOT_S)) * SLOT_S


def backoff_due(house: House, rows: dict[int, BackoffRow], slot_s: int) -> bool:
    """Whether the house's back-off is to be learned (again) after its step of ``slot_s``.

    Daily at the house's phase (:func:`~service.core.backoff.relearn_due`); at
    once for a new version or a new quantile. A house with no back-off stored
    at all (just created, or stored before back-offs were) is not due: its step
    stores the prior (:func:`prior_row`), and it learns at its phase, so that a
    fleet upgraded at once does not learn every house in one slot.
    """
    settings = settings_of(house)
    if settings is None or house.active_version is None or not rows:
        return False
    row = rows.get(house.active_version)
    if (
        row is None
        or row.quantile != settings.quantile
        or len(row.by_lead_k) != house.horizon_slots
    ):
        return True  # a new version, quantile or horizon
    return relearn_due(
        slot_s,
        settings,
        version=house.active_version,
        learned_version=row.version,
        learned_s=row.learned_s,
        phase_s=phase_s(house.id),
    )


def prior_row(house: House, slot_s: int) -> BackoffRow | None:
    """The prior as the stored back-off of a house that has none at all, from ``slot_s``; None
    when the house has its back-off off."""
    settings = settings_of(house)
    if settings is None or house.active_version is None:
        return None
    prior = prior_backoff(house.horizon_slots, settings)
    return BackoffRow(
        house_id=house.id,
        version=house.active_version,
        learned_s=slot_s,
        quantile=settings.quantile,
        by_lead_k=[round(float(v), 5) for v in prior],
        by_clock_k=None,
        readings=0,
        created_s=repo.now_s(),
    )


def with_extras(
    inputs: HorizonInputs, house: House, prices: dict[int, float], row: BackoffRow | None
) -> HorizonInputs:
    """The horizon with the house's known prices (NaN beyond; None if none is known), its
    back-off (the stored one of its version, else the prior; None when off) and peak term."""
    starts = slot_starts(inputs.start_s, inputs.slots)
    price = None
    if prices:
        price = np.array([prices.get(int(s), np.nan) for s in starts])
        if not np.isfinite(price).any():
            price = None
    backoff_k = None
    settings = settings_of(house)
    if settings is not None:
        backoff = Backoff(prior_backoff(inputs.slots, settings))
        if (
            row is not None
            and row.quantile == settings.quantile
            and len(row.by_lead_k) == inputs.slots
        ):
            clock = None if row.by_clock_k is None else np.asarray(row.by_clock_k, dtype=float)
            backoff = Backoff(np.asarray(row.by_lead_k, dtype=float), clock)
        backoff_k = backoff.for_horizon(inputs.start_s)
    return replace(
        inputs,
        price_per_kwh=price,
        backoff_k=backoff_k,
        peak_weight_per_kw=house.peak_weight_per_kw,
    )


def learn_backoff(db: Session, house: House, params: Params3R2C, slot_s: int) -> BackoffRow:
    """The back-off of the house's active version learned from its record up to slot
    ``slot_s`` (its reading included), as a row not yet added to any session.

    Only reads: the caller stores it (:func:`store_backoff`) in a short
    transaction of its own, so that the arithmetic holds no write lock.
    """
    settings = settings_of(house)
    assert settings is not None
    assert house.active_version is not None
    end = slot_s + SLOT_S
    start = end - round(settings.history_days * DAY_S)
    first = repo.first_samples_s(db, [house.id]).get(house.id)
    if first is not None:
        start = max(start, first // SLOT_S * SLOT_S)
    samples = repo.samples_between(db, house.id, start, end)
    steps = repo.steps_between(db, house.id, start, end)
    record = series_from_rows(house, samples, steps, start, end) if samples else None
    predecessor, fitted_until_s = _predecessor(db, house, settings)
    backoff = with_predecessor(
        learned(params, record, house.horizon_slots, settings),
        predecessor,
        now_s=end,
        fitted_until_s=fitted_until_s,
        settings=settings,
    )
    return BackoffRow(
        house_id=house.id,
        version=house.active_version,
        learned_s=slot_s,
        quantile=settings.quantile,
        by_lead_k=[round(float(v), 5) for v in backoff.by_lead_k],
        by_clock_k=None
        if backoff.by_clock_k is None
        else [round(float(v), 5) for v in backoff.by_clock_k],
        readings=0 if record is None else int(np.isfinite(record.t_in_c).sum()),
        created_s=repo.now_s(),
    )


def _predecessor(
    db: Session, house: House, settings: BackoffSettings
) -> tuple[Backoff | None, int | None]:
    """The stored margins of the version the active one replaced (None if none fits this
    quantile and horizon), and the end of the active version's training days."""
    assert house.active_version is not None
    version = repo.parameter_set(db, house.id, house.active_version)
    if version is None or version.parent_version is None:
        return None, None
    row = db.get(BackoffRow, (house.id, version.parent_version))
    if (
        row is None
        or row.quantile != settings.quantile
        or len(row.by_lead_k) != house.horizon_slots
    ):
        return None, version.training_end_s
    clock = None if row.by_clock_k is None else np.asarray(row.by_clock_k, dtype=float)
    return Backoff(np.asarray(row.by_lead_k, dtype=float), clock), version.training_end_s


def store_backoff(db: Session, row: BackoffRow) -> None:
    """Store a learned back-off, replacing the one of its house and version: one upsert, whose
    first statement is the write (SQLite then waits for its writer's lock, never fails)."""
    repo.upsert(db, BackoffRow, [_fields(row)], keys=("house_id", "version"))


def store_prior(db: Session, row: BackoffRow) -> None:
    """Store the prior of a house with no back-off yet, unless another step stored one
    meanwhile (two replicas may both step a new house's first slots): a key taken is kept."""
    repo.insert_missing(db, BackoffRow, [_fields(row)], keys=("house_id", "version"))


def _fields(row: BackoffRow) -> dict[str, Any]:
    return {c.name: getattr(row, c.name) for c in BackoffRow.__table__.columns}


def learn_backoffs(
    sessions: sessionmaker[Session],
    params_of: Callable[[Session, House], Params3R2C],
    slot_s: int,
    house_ids: Sequence[str],
) -> dict[str, Exception]:
    """Learn the due back-offs of ``house_ids`` after their steps of ``slot_s``; what failed,
    by house (a house's failure is its own).

    All are read and computed first, then stored in one short transaction:
    no write lock is held while they are computed (SQLite has one writer).
    """
    rows: list[BackoffRow] = []
    failed: dict[str, Exception] = {}
    with sessions() as db:
        for house_id in house_ids:
            house = db.get(House, house_id)
            if house is None or settings_of(house) is None or house.active_version is None:
                continue
            try:
                rows.append(learn_backoff(db, house, params_of(db, house), slot_s))
            except Exception as err:
                failed[house_id] = err
    with sessions.begin() as db:
        for row in rows:
            store_backoff(db, row)
    return failed
