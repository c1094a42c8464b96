"""Typed dependencies of the routes: the session (one transaction per request) and auth."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Header, HTTPException, Path, Request
from pydantic import SecretStr
from sqlalchemy.orm import Session, sessionmaker

from service.control.service import ControlService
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


def _bearer(authorization: str | None) -> str | None:
    """The credentials of a bearer ``Authorization`` header (the scheme in any case, RFC 9110)."""
    scheme, _, credentials = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not credentials.strip(" "):
        return None
    return credentials.strip(" ")


def _matches(given: str, tokens: list[SecretStr]) -> bool:
    """Every token is compared, in constant time, whatever matched: the time
    taken says nothing about which one, or how much of it, was right."""
    matches = [hmac.compare_digest(given.encode(), t.get_secret_value().encode()) for t in tokens]
    return any(matches)


def _check_bearer(authorization: str | None, tokens: list[SecretStr]) -> None:
    """401 without a bearer token, 403 unless it is one of ``tokens``."""
    given = _bearer(authorization)
    if given is None:
        raise HTTPException(401, "a bearer token is required", {"WWW-Authenticate": "Bearer"})
    if not _matches(given, tokens):
        raise HTTPException(403, "the token is not valid")


def _read_tokens(settings: Settings) -> list[SecretStr]:
    return [t for t in (settings.read_token, settings.api_token) if t is not None]


def may_read(settings: Settings, authorization: str | None) -> bool:
    """Whether the caller may read: anyone without a read token, else a token holder."""
    if settings.read_token is None:
        return True
    given = _bearer(authorization)
    return given is not None and _matches(given, _read_tokens(settings))


def require_writer(request: Request, authorization: Annotated[str | None, Header()] = None) -> None:
    """Writes need ``Authorization: Bearer <token>`` when an API token is set."""
    settings: Settings = request.app.state.settings
    if settings.api_token is not None:
        _check_bearer(authorization, [settings.api_token])


def require_reader(request: Request, authorization: Annotated[str | None, Header()] = None) -> None:
    """With a read token set, every call of the API needs it (or the write token)."""
    settings: Settings = request.app.state.settings
    if settings.read_token is not None:
        _check_bearer(authorization, _read_tokens(settings))


StoreDep = Annotated[sessionmaker[Session], Depends(get_store)]
ControlDep = Annotated[ControlService, Depends(get_control)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
Writer = Depends(require_writer)
RowId = Annotated[int, Path(ge=1, le=2**62, description="a row's number")]
Reader = Depends(require_reader)
