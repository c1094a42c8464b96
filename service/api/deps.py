"""Typed dependencies of the routes: the session (one transaction per request) and auth."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Header, HTTPException, Request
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


def require_writer(request: Request, authorization: Annotated[str | None, Header()] = None) -> None:
    """Writes need ``Authorization: Bearer <token>`` when an API token is set."""
    token = request.app.state.settings.api_token
    if token is None:
        return
    if authorization is None or not authorization.startswith("Bearer "):
        raise HTTPException(401, "a bearer token is required", {"WWW-Authenticate": "Bearer"})
    given = authorization.removeprefix("Bearer ").encode()
    if not hmac.compare_digest(given, token.get_secret_value().encode()):
        raise HTTPException(403, "the token is not valid")


StoreDep = Annotated[sessionmaker[Session], Depends(get_store)]
ControlDep = Annotated[ControlService, Depends(get_control)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
Writer = Depends(require_writer)
