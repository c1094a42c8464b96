"""The queries of a house's prices, stored one row per 15-min slot. The caller owns the
transaction.

A slot's price is one row, and a day the market has not published yet is no
row at all. A batch replaces the range it covers, first slot to the end of
the last, so that a refused batch stores nothing and a correction replaces
what it covers.
"""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from service.core.series import SLOT_S
from service.store import repo
from service.store.models import House, Price


def replace(db: Session, house_id: str, slots: Sequence[tuple[int, float]]) -> tuple[int, int]:
    """Replace the house's prices over the range of ``slots`` (``(slot_s, price)``, in
    order): ``(first slot, end)``.

    Takes the house's row lock first (PostgreSQL; SQLite has one writer): two
    overlapping batches under read committed would otherwise both delete the
    range and the second's insert fail on the slots the first inserted.
    """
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
    return first, end


def between(db: Session, house_id: str, start_s: int, end_s: int) -> list[Price]:
    """The house's prices of the slots in ``[start_s, end_s)``, oldest first."""
    return list(
        db.scalars(
            select(Price)
            .where(Price.house_id == house_id, Price.slot_s >= start_s, Price.slot_s < end_s)
            .order_by(Price.slot_s)
        )
    )


def of_houses(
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
