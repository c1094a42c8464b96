"""Samples and forecasts: a refused batch stores nothing."""

from __future__ import annotations

from fastapi import APIRouter, Query

from service.api.deps import ControlDep, QueryTime, SettingsDep, StoreDep, Writer
from service.api.errors import InvalidError
from service.api.routes.houses import ERRORS, house_or_404
from service.control.ingest import store_forecast, store_samples
from service.core.series import FOREVER_S
from service.observability.metrics import record_samples
from service.schemas.common import from_s, to_s
from service.schemas.rest import (
    ForecastIn,
    ForecastPointIn,
    IngestResult,
    SampleBatch,
    SampleOut,
    batch_too_long,
)
from service.store import repo

router = APIRouter(prefix="/houses/{house_id}", tags=["data"])


@router.post(
    "/samples",
    operation_id="post_samples",
    dependencies=[Writer],
    responses={**ERRORS, 422: {"description": "a sample is invalid: the row and field are named"}},
)
async def post_samples(
    house_id: str, body: SampleBatch, store: StoreDep, control: ControlDep, settings: SettingsDep
) -> IngestResult:
    """Store a batch of samples (idempotent on house and time); on disk when this returns."""
    too_long = batch_too_long(len(body.samples), settings.max_batch)
    if too_long is not None:
        raise InvalidError(too_long, ("body", "samples"))

    def write() -> tuple[int, int]:
        with store.begin() as db:
            house_or_404(db, house_id)
            return store_samples(db, house_id, body.samples)

    import asyncio

    first, last = await asyncio.to_thread(write)
    record_samples("rest", len(body.samples))
    await control.samples_arrived(house_id, last)
    return IngestResult(
        house=house_id, stored=len(body.samples), first=from_s(first), last=from_s(last)
    )


@router.get("/samples", operation_id="list_samples", responses=ERRORS)
def list_samples(
    house_id: str,
    store: StoreDep,
    start: QueryTime = None,
    end: QueryTime = None,
    limit: int = Query(100_000, ge=1, le=100_000),
) -> list[SampleOut]:
    """Samples in ``[start, end)``, oldest first, at most ``limit``."""
    with store() as db:
        house_or_404(db, house_id)
        rows = repo.samples_between(
            db, house_id, to_s(start) if start else 0, to_s(end) if end else FOREVER_S, limit=limit
        )
        return [
            SampleOut(
                time=from_s(r.time_s),
                t_in_c=r.t_in_c,
                t_out_c=r.t_out_c,
                ghi_wm2=r.ghi_wm2,
                q_heat_w=r.q_heat_w,
                q_int_w=r.q_int_w,
            )
            for r in rows
        ]


@router.post("/forecasts", operation_id="post_forecast", dependencies=[Writer], responses=ERRORS)
def post_forecast(house_id: str, body: ForecastIn, store: StoreDep) -> IngestResult:
    """Store a weather forecast; newer values replace older ones for the same time."""
    with store.begin() as db:
        house_or_404(db, house_id)
        store_forecast(db, house_id, body.forecast)
    return IngestResult(
        house=house_id,
        stored=len(body.forecast),
        first=from_s(to_s(body.forecast[0].time)),
        last=from_s(to_s(body.forecast[-1].time)),
    )


@router.get("/forecasts", operation_id="list_forecast", responses=ERRORS)
def list_forecast(
    house_id: str, store: StoreDep, start: QueryTime = None, end: QueryTime = None
) -> list[ForecastPointIn]:
    with store() as db:
        house_or_404(db, house_id)
        rows = repo.forecast_from(
            db, house_id, to_s(start) if start else 0, to_s(end) if end else FOREVER_S
        )
        return [
            ForecastPointIn(
                time=from_s(r.time_s), t_out_c=r.t_out_c, ghi_wm2=r.ghi_wm2, q_int_w=r.q_int_w
            )
            for r in rows
        ]
