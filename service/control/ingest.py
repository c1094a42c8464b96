"""Storing what houses send, the same for REST and Zenoh. The caller owns the transaction."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy.orm import Session

from service.schemas import ForecastPointIn, SampleIn, to_s
from service.store import repo
from service.store.models import ForecastPoint, Sample


def store_samples(db: Session, house_id: str, samples: Sequence[SampleIn]) -> tuple[int, int]:
    """Upsert on (house, time); returns the first and last slot stored."""
    received = repo.now_s()
    rows = [
        {
            "house_id": house_id,
            "time_s": to_s(s.time),
            "t_in_c": s.t_in_c,
            "t_out_c": s.t_out_c,
            "ghi_wm2": s.ghi_wm2,
            "q_heat_w": s.q_heat_w,
            "q_int_w": s.q_int_w,
            "received_s": received,
        }
        for s in samples
    ]
    repo.upsert(
        db,
        Sample,
        rows,
        keys=("house_id", "time_s"),
        keep_if_null=("t_in_c", "q_heat_w", "q_int_w"),
    )
    times = [to_s(s.time) for s in samples]
    return min(times), max(times)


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
