"""Typed dependencies of the routes: the session (one transaction per request) and auth."""

from __future__ import annotations

import hmac
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Path, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import SecretStr
from sqlalchemy.orm import Session, sessionmaker

from service.control.service import ControlService
from service.core.series import FOREVER_S
from service.schemas.common import Time
from service.settings import Settings


def get_store(request: Request) -> sessionmaker[Session]:
    """The session factory: a route opens its own transaction with ``store.begin()``,
    so that a write is committed, on disk, before its response leaves."""
    sessions: sessionmaker[Session] = request.app.state.sessions
    return sessions


def get_control(request: Request) -> ControlService:
    control: ControlService = request.app.state.control
    return control


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


# Declares the scheme in the OpenAPI document (Swagger's Authorize button); the checks are ours.
# HTTPBearer matches the scheme in any case (RFC 9110) and gives None without credentials.
BEARER = HTTPBearer(auto_error=False, description="the API token, or the read token for reads")
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]


def optional_for_reads(document: dict[str, Any]) -> dict[str, Any]:
    """The OpenAPI document with the bearer token optional on reads (``GET``): they need it
    only when a read token is set; writes keep it required. ``{}`` beside the scheme is
    OpenAPI's "or none"."""
    for operations in document.get("paths", {}).values():
        for method, operation in operations.items():
            if method == "get" and operation.get("security"):
                operation["security"] = [{}, *operation["security"]]
    return document


def _matches(credentials: HTTPAuthorizationCredentials, tokens: list[SecretStr]) -> bool:
    """Every token is compared, in constant time, whatever matched: the time
    taken says nothing about which one, or how much of it, was right."""
    given = credentials.credentials.strip(" ").encode()
    matches = [hmac.compare_digest(given, t.get_secret_value().encode()) for t in tokens]
    return bool(given) and any(matches)


def _check_bearer(
    credentials: HTTPAuthorizationCredentials | None, tokens: list[SecretStr]
) -> None:
    """401 without a bearer token, 403 unless it is one of ``tokens``."""
    if credentials is None or not credentials.credentials.strip(" "):
        raise HTTPException(401, "a bearer token is required", {"WWW-Authenticate": "Bearer"})
    if not _matches(credentials, tokens):
        raise HTTPException(403, "the token is not valid")


def _read_tokens(settings: Settings) -> list[SecretStr]:
    return [t for t in (settings.read_token, settings.api_token) if t is not None]


def may_read(settings: Settings, credentials: HTTPAuthorizationCredentials | None) -> bool:
    """Whether the caller may read: anyone without a read token, else a token holder."""
    if settings.read_token is None:
        return True
    return credentials is not None and _matches(credentials, _read_tokens(settings))


def require_writer(request: Request, credentials: Credentials) -> None:
    """Writes need ``Authorization: Bearer <token>`` when an API token is set."""
    settings: Settings = request.app.state.settings
    if settings.api_token is not None:
        _check_bearer(credentials, [settings.api_token])


def require_reader(request: Request, credentials: Credentials) -> None:
    """With a read token set, every call of the API needs it (or the write token)."""
    settings: Settings = request.app.state.settings
    if settings.read_token is not None:
        _check_bearer(credentials, _read_tokens(settings))


StoreDep = Annotated[sessionmaker[Session], Depends(get_store)]
ControlDep = Annotated[ControlService, Depends(get_control)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
Writer = Depends(require_writer)
RowId = Annotated[int, Path(ge=1, le=FOREVER_S, description="a row's number")]
Reader = Depends(require_reader)
QueryTime = Annotated[Time | None, Query(description="RFC 3339, with its offset")]
