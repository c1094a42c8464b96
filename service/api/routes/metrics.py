"""``GET /metrics``: the registry of :mod:`service.observability.metrics` as Prometheus text."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.api.deps import Reader
from service.observability.metrics import REGISTRY, record_bus

router = APIRouter(tags=["health"], dependencies=[Reader])


@router.get(
    "/metrics",
    operation_id="metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "Prometheus text"}},
)
def metrics(request: Request) -> Response:
    """The service's metrics in Prometheus' text format (with a read token set, it is needed)."""
    bus = getattr(request.app.state, "bus", None)
    record_bus(bus is not None and bool(bus.is_open))
    return Response(generate_latest(REGISTRY), media_type=CONTENT_TYPE_LATEST)
