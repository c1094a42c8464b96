"""Errors that carry their HTTP status, rendered by one handler."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse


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
    status = 422


def install(app: FastAPI) -> None:
    @app.exception_handler(ServiceError)
    async def _render(_request: Request, err: ServiceError) -> JSONResponse:
        return JSONResponse(status_code=err.status, content={"detail": err.detail})
