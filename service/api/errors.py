"""Errors that carry their HTTP status, rendered by one handler."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Route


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


def install(app: FastAPI) -> None:
    @app.exception_handler(ServiceError)
    async def _render(_request: Request, err: ServiceError) -> JSONResponse:
        detail = err.content() if isinstance(err, InvalidError) else err.detail
        return JSONResponse(status_code=err.status, content={"detail": detail})

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, err: StarletteHTTPException) -> Response:
        if err.status_code != 405:
            return await http_exception_handler(request, err)
        # Starlette's 405 names the methods of the first route on the path only.
        allowed = sorted(
            {
                method
                for route in app.router.routes
                if isinstance(route, Route) and route.methods
                for method in route.methods
                if route.matches(request.scope)[0] != Match.NONE
            }
        )
        return JSONResponse(
            status_code=405,
            content={
                "detail": f"method {request.method} not allowed; allowed: {', '.join(allowed)}"
            },
            headers={"Allow": ", ".join(allowed)},
        )
