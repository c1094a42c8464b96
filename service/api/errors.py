"""Errors that carry their HTTP status, rendered by one handler.

The rules of :mod:`service.control.houses` raise their own small errors;
they are answered here: no such thing 404, not in this state 409, a
refused document 422 naming the field.
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from service.control import houses

METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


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


def install(app: FastAPI) -> None:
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
