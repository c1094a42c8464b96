"""Prices of a kWh for the slots ahead (a PUT replaces its range whole, or stores nothing);
the back-off the plans keep."""

from __future__ import annotations

from fastapi import APIRouter

from service.api.deps import QueryTime, StoreDep, Writer
from service.api.errors import InvalidError
from service.api.routes.houses import ERRORS, house_or_404
from service.control.data import backoff_settings
from service.control.ingest import store_prices
from service.core.backoff import prior_backoff
from service.core.series import FOREVER_S
from service.schemas.common import from_s, to_s
from service.schemas.rest import BackoffOut, PriceIn, PricesIn, PricesOut, prices_refused
from service.store import backoffs, prices

router = APIRouter(prefix="/houses/{house_id}", tags=["data"])


@router.put(
    "/prices",
    operation_id="put_prices",
    dependencies=[Writer],
    responses={
        **ERRORS,
        422: {"description": "a row is invalid (body.prices[row].field): nothing is stored"},
    },
)
def put_prices(house_id: str, body: PricesIn, store: StoreDep) -> PricesOut:
    """Prices from the first row's time to the end of the last row's (each holds until the
    next row's time, the last for the spacing before it): the range is replaced atomically.

    The MPC plans for cost over the slots with a known price, for energy beyond
    (a day-ahead market publishes a day at a time). Answers the slots stored.
    """
    refused = prices_refused(body.prices)
    if refused is not None:
        raise InvalidError(refused[1], ("body", *refused[0]))
    with store.begin() as db:
        house_or_404(db, house_id)
        first, end = store_prices(db, house_id, body.prices)
        rows = prices.between(db, house_id, first, end)
        return PricesOut(house=house_id, prices=[_out(r.slot_s, r.price_per_kwh) for r in rows])


@router.get("/prices", operation_id="list_prices", responses=ERRORS)
def list_prices(
    house_id: str, store: StoreDep, start: QueryTime = None, end: QueryTime = None
) -> PricesOut:
    """The prices of the slots in ``[start, end)``, one row per 15-min slot, oldest first."""
    with store() as db:
        house_or_404(db, house_id)
        rows = prices.between(
            db, house_id, to_s(start) if start else 0, to_s(end) if end else FOREVER_S
        )
        return PricesOut(house=house_id, prices=[_out(r.slot_s, r.price_per_kwh) for r in rows])


def _out(slot_s: int, price: float) -> PriceIn:
    return PriceIn.model_construct(time=from_s(slot_s), price_per_kwh=price)


@router.get("/backoff", operation_id="get_backoff", responses=ERRORS)
def get_backoff(house_id: str, store: StoreDep) -> BackoffOut:
    """The back-off of the lower limit for the active version: learned from the house's own
    record once a day (and at a new version's first step), the prior until then."""
    with store() as db:
        house = house_or_404(db, house_id)
        settings = backoff_settings(house)
        version = house.active_version
        if settings is None:
            return BackoffOut(
                house=house_id, version=version, source="off", quantile=None, by_lead_k=[]
            )
        row = None if version is None else backoffs.of_version(db, house_id, version)
        if row is None or row.quantile != settings.quantile or row.readings == 0:
            prior = prior_backoff(house.horizon_slots, settings)
            return BackoffOut(
                house=house_id,
                version=version,
                source="prior",
                quantile=settings.quantile,
                by_lead_k=[float(v) for v in prior],
            )
        return BackoffOut(
            house=house_id,
            version=version,
            source="learned",
            quantile=row.quantile,
            learned_until=from_s(row.learned_s),
            readings=row.readings,
            by_lead_k=row.by_lead_k,
            by_clock_k=row.by_clock_k,
        )
