"""Storing what houses send, the same for REST and Zenoh. The caller owns the transaction."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from service.core.prices import price_slots
from service.schemas.bus import BusMessage, MeasurementMessage, PriceMessage
from service.schemas.common import to_s
from service.schemas.rest import ForecastPointIn, PriceIn, SampleIn
from service.store import prices, repo
from service.store.db import unavailable_cause
from service.store.models import ForecastPoint, Sample

KEEP_IF_NULL = ("t_in_c", "q_heat_w", "q_int_w")
"""A sample's columns that keep their stored value when a later one leaves them out."""


def store_samples(db: Session, house_id: str, samples: Sequence[SampleIn]) -> tuple[int, int]:
    """Upsert on (house, time); returns the first and last slot stored."""
    received = repo.now_s()
    rows = [_sample_row(house_id, s, received) for s in samples]
    repo.upsert(db, Sample, rows, keys=("house_id", "time_s"), keep_if_null=KEEP_IF_NULL)
    times = [row["time_s"] for row in rows]
    return min(times), max(times)


def store_prices(db: Session, house_id: str, rows: Sequence[PriceIn]) -> tuple[int, int]:
    """Replace the house's prices over the range of ``rows``, expanded to 15-min slots
    (:func:`~service.core.prices.price_slots`): the first slot and the end."""
    return prices.replace(db, house_id, price_slots(list(rows)))


def _sample_row(house_id: str, s: SampleIn, received_s: int) -> dict[str, Any]:
    return {
        "house_id": house_id,
        "time_s": to_s(s.time),
        "t_in_c": s.t_in_c,
        "t_out_c": s.t_out_c,
        "ghi_wm2": s.ghi_wm2,
        "q_heat_w": s.q_heat_w,
        "q_int_w": s.q_int_w,
        "received_s": received_s,
    }


def store_forecast(db: Session, house_id: str, points: Sequence[ForecastPointIn]) -> int:
    issued = repo.now_s()
    rows = [
        {
            "house_id": house_id,
            "time_s": to_s(p.time),
            "t_out_c": p.t_out_c,
            "ghi_wm2": p.ghi_wm2,
            "q_int_w": p.q_int_w,
            "issued_s": issued,
        }
        for p in points
    ]
    repo.upsert(db, ForecastPoint, rows, keys=("house_id", "time_s"))
    return len(rows)


@dataclass
class Stored:
    """What :func:`store_messages` did with each message (by its index)."""

    newest: dict[str, int] = field(default_factory=dict)
    """The newest measured slot per house stored."""
    stored: list[int] = field(default_factory=list)
    unknown: list[int] = field(default_factory=list)
    unstorable: list[tuple[int, str]] = field(default_factory=list)
    busy: list[tuple[int, str]] = field(default_factory=list)
    """Not stored because the database did not answer (SQLite's ``database is locked``):
    no fault of the message's, to be stored again (:func:`~service.store.db.unavailable_cause`)."""

    def failed(self, i: int, err: Exception) -> None:
        """Message ``i`` was not stored: busy if the database did not answer, else unstorable."""
        busy = isinstance(err, DBAPIError) and unavailable_cause(err) is not None
        (self.busy if busy else self.unstorable).append((i, str(err)))


def store_messages(db: Session, messages: Sequence[BusMessage]) -> Stored:
    """Store a batch of decoded bus messages in a few statements, whatever their number.

    One query finds the known houses, one upsert stores every measurement's
    samples (rows of one house and time merged first, in arrival order, as
    the upserts one after the other would: a later row's empty reading
    keeps the earlier one's). Should that statement fail, each message is
    stored on its own under a SAVEPOINT, so that one bad message does not
    take the others down. Forecasts and prices are stored one message at a time.
    One that fails because the database did not answer is ``busy``, not
    unstorable: the caller stores it again.
    """
    out = Stored()
    ids = {m.house for m in messages}
    known = repo.existing_house_ids(db, ids)
    received = repo.now_s()
    merged: dict[tuple[str, int], dict[str, Any]] = {}
    measured: list[int] = []
    for i, message in enumerate(messages):
        if message.house not in known:
            out.unknown.append(i)
        elif isinstance(message, MeasurementMessage):
            measured.append(i)
            for s in message.samples:
                row = _sample_row(message.house, s, received)
                key = (message.house, row["time_s"])
                before = merged.get(key)
                if before is not None:
                    for c in KEEP_IF_NULL:
                        if row[c] is None:
                            row[c] = before[c]
                merged[key] = row
    try:
        with db.begin_nested():
            repo.upsert(db, Sample, list(merged.values()), ("house_id", "time_s"), KEEP_IF_NULL)
        for i in measured:
            _stored(out, i, messages[i])
    except Exception:  # one message spoils the statement: each on its own, to find it
        for i in measured:
            try:
                with db.begin_nested():
                    store_samples(db, messages[i].house, messages[i].samples)  # type: ignore[union-attr]
            except Exception as err:
                out.failed(i, err)
            else:
                _stored(out, i, messages[i])
    for i, message in enumerate(messages):
        if isinstance(message, MeasurementMessage) or message.house not in known:
            continue
        try:
            with db.begin_nested():
                if isinstance(message, PriceMessage):
                    store_prices(db, message.house, message.prices)
                else:
                    store_forecast(db, message.house, message.forecast)
        except Exception as err:
            out.failed(i, err)
        else:
            out.stored.append(i)
    return out


def _stored(out: Stored, i: int, message: BusMessage) -> None:
    out.stored.append(i)
    if isinstance(message, MeasurementMessage):
        last = max(to_s(s.time) for s in message.samples)
        out.newest[message.house] = max(last, out.newest.get(message.house, last))
