"""Errors that carry their HTTP status, rendered by one handler.

The rules of :mod:`service.control.houses` raise their own small errors;
they are answered here: no such thing 404, not in this state 409, a
refused document 422 naming the field. A database that does not answer
(down, refusing, its connection gone) is 503 with ``Retry-After``, never
500: counted in ``/metrics``, logged once when it starts and once when
``/health`` finds the database answering again.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from sqlalchemy.exc import DBAPIError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from service.control import houses
from service.observability.metrics import record_database_unavailable
from service.store.db import unavailable_cause

log = logging.getLogger(__name__)

METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")
# A client asked to come back this much later while the database does not answer: a restart
# of PostgreSQL or a failover takes seconds.
RETRY_AFTER_S = 5


class ServiceError(Exception):
    status = 400

    def __init__(self, detail: str, status: int | None = None):
        super().__init__(detail)
        self.detail = detail
        if status is not None:
            self.status = status


class NotFoundError(ServiceError):
    status = 404


class ConflictError(ServiceError):
    status = 409


class InvalidError(ServiceError):
    """422, in the shape of FastAPI's own validation errors: one entry naming where and why."""

    status = 422

    def __init__(self, detail: str, loc: tuple[str | int, ...] = ("body",)):
        super().__init__(detail)
        self.loc = loc

    def content(self) -> list[dict[str, object]]:
        return [{"loc": list(self.loc), "msg": self.detail, "type": "value_error"}]


def from_rule(err: houses.HouseRuleError) -> ServiceError:
    """The answer to a refusal of the domain rules."""
    if isinstance(err, houses.NotFoundError):
        return NotFoundError(str(err))
    if isinstance(err, houses.InvalidError):
        return InvalidError(str(err), ("body", *err.field.split(".")))
    return ConflictError(str(err))


def _renderable(value: Any) -> Any:
    """``value`` as JSON can carry it: a non-finite number becomes its name."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {str(k): _renderable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_renderable(v) for v in value]
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return str(value)


def validation_errors(errors: Any) -> list[dict[str, Any]]:
    """FastAPI's entries without the input echoed back (it may be NaN, or huge): where and why."""
    return [
        {
            "loc": _renderable(list(e.get("loc", ()))),
            "msg": str(e.get("msg", "")),
            "type": str(e.get("type", "")),
            **({"ctx": _renderable(e["ctx"])} if "ctx" in e else {}),
        }
        for e in errors
    ]


class DatabaseOutage:
    """The database as the API last found it: an outage is logged when it starts and when it
    ends, not at every request it fails. Safe from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.cause: str | None = None
        self.refused = 0

    def down(self, cause: str, *, refused: bool) -> None:
        """The database did not answer, for ``cause``; ``refused``: a request got 503."""
        with self._lock:
            new = self.cause is None
            self.cause = cause
            self.refused += int(refused)
        if new:
            log.error("the database is unavailable: %s; requests are answered 503", cause)

    def up(self) -> None:
        """The database answered."""
        with self._lock:
            cause, refused = self.cause, self.refused
            self.cause, self.refused = None, 0
        if cause is not None:
            log.warning("the database answers again (%d request(s) answered 503)", refused)


def install(app: FastAPI) -> None:
    app.state.database_outage = outage = DatabaseOutage()

    @app.exception_handler(DBAPIError)
    async def _unavailable(_request: Request, err: DBAPIError) -> JSONResponse:
        cause = unavailable_cause(err)
        if cause is None:
            raise err  # an error of the statement: a bug, answered 500 with its traceback
        outage.down(cause, refused=True)
        record_database_unavailable()
        return JSONResponse(
            status_code=503,
            content={"detail": "the database is unavailable; try again later"},
            headers={"Retry-After": str(RETRY_AFTER_S)},
        )

    @app.exception_handler(ServiceError)
    async def _render(_request: Request, err: ServiceError) -> JSONResponse:
        detail = err.content() if isinstance(err, InvalidError) else err.detail
        return JSONResponse(status_code=err.status, content={"detail": detail})

    @app.exception_handler(houses.HouseRuleError)
    async def _rule(request: Request, err: houses.HouseRuleError) -> JSONResponse:
        return await _render(request, from_rule(err))

    @app.exception_handler(RequestValidationError)
    async def _invalid(_request: Request, err: RequestValidationError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": validation_errors(err.errors())})

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, err: StarletteHTTPException) -> Response:
        if err.status_code != 405:
            return await http_exception_handler(request, err)
        # Starlette's 405 names the methods of the first route on the path only.
        allowed = [
            method
            for method in METHODS
            if any(
                route.matches({**request.scope, "method": method})[0] == Match.FULL
                for route in app.router.routes
            )
        ]
        return JSONResponse(
            status_code=405,
            content={
                "detail": f"method {request.method} not allowed; allowed: {', '.join(allowed)}"
            },
            headers={"Allow": ", ".join(allowed)},
        )
