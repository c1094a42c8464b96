"""The dashboard's routes; the pages read through the repository, as the REST routes do.

Read access follows the API's read token. A browser cannot send a bearer
header when it navigates, so a page without it sends the browser to
``GET /ui/login``, whose form posts the token once; ``POST /ui/login`` sets
it as an HttpOnly, SameSite=Strict cookie scoped to ``/ui``; each page
checks that cookie with the API's own rule
(:func:`service.api.deps.require_reader`). Without a read token set, the
pages are open, as the API's reads are.
"""

from __future__ import annotations

import asyncio
import functools
import json
from collections.abc import Callable
from importlib import resources
from typing import Annotated, Any, TypeVar
from urllib.parse import urlencode

from fastapi import APIRouter, Form, HTTPException, Query, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse, Response
from fastapi.security import HTTPAuthorizationCredentials
from fastapi.templating import Jinja2Templates
from sqlalchemy.orm import Session

from service.api.deps import StoreDep, require_reader
from service.api.routes.houses import house_or_404
from service.api.ui import views

T = TypeVar("T")

COOKIE = "heatmpc_token"
REFRESH_S = 60
STATIC = resources.files("service.api.ui") / "static"
OFFLINE_DOCS = resources.files("fastapi_offline") / "static"
STATIC_FILES = {
    "uPlot.iife.min.js": STATIC,
    "uPlot.min.css": STATIC,
    "heatmpc.js": STATIC,
    "heatmpc.css": STATIC,
    "swagger-ui-bundle.js": OFFLINE_DOCS,
    "swagger-ui.css": OFFLINE_DOCS,
    "redoc.standalone.js": OFFLINE_DOCS,
    "favicon.png": OFFLINE_DOCS,
}
REDOC_LOGO = b"https://cdn.redoc.ly/redoc/logo-mini.svg"
templates = Jinja2Templates(directory=str(resources.files("service.api.ui") / "templates"))
router = APIRouter(include_in_schema=False)


def _reads_allowed(request: Request, token: str | None) -> bool:
    """Whether ``token`` may read, by the API's own rule (any, without a read token set)."""
    credentials = None
    if token:
        credentials = HTTPAuthorizationCredentials(scheme="Bearer", credentials=token)
    try:
        require_reader(request, credentials)
    except HTTPException:
        return False
    return True


def _safe_next(path: str) -> str:
    """Only a page of the dashboard: never another site (``//host``) after signing in."""
    return path if path.startswith("/ui/") and "//" not in path else "/ui/"


def _to_login(request: Request) -> RedirectResponse:
    return RedirectResponse(f"/ui/login?{urlencode({'next': request.url.path})}", status_code=303)


def _login_page(request: Request, next_path: str, status: int, message: str = "") -> HTMLResponse:
    return templates.TemplateResponse(
        request,
        "login.html",
        {"next": _safe_next(next_path), "message": message, "refresh_s": None},
        status_code=status,
    )


def _page(request: Request, template: str, context: dict[str, Any]) -> HTMLResponse:
    return templates.TemplateResponse(request, template, {"refresh_s": REFRESH_S, **context})


@router.get("/", response_class=RedirectResponse)
@router.get("/ui", response_class=RedirectResponse)
def ui_root() -> RedirectResponse:
    """The service's root is its dashboard."""
    return RedirectResponse("/ui/", status_code=307)


async def _reader_page(
    request: Request,
    store: StoreDep,
    template: str,
    read: Callable[[Session], T],
    context: Callable[[T], dict[str, Any]],
) -> Response:
    """A page for a reader: to the login form without a valid token; else read, then render."""
    if not _reads_allowed(request, request.cookies.get(COOKIE)):
        return _to_login(request)

    def load() -> T:
        with store() as db:
            return read(db)

    return _page(request, template, context(await asyncio.to_thread(load)))


@router.get("/ui/", response_class=HTMLResponse)
async def fleet_page(request: Request, store: StoreDep) -> Response:
    return await _reader_page(
        request, store, "fleet.html", views.fleet, lambda rows: {"rows": rows}
    )


def _house_context(page: views.HousePage) -> dict[str, Any]:
    charts = json.dumps(views.chart_data(page)).replace("</", "<\\/")
    return {"page": page, "charts": charts}


@router.get("/ui/houses/{house_id}", response_class=HTMLResponse)
async def house_page(
    request: Request,
    house_id: str,
    store: StoreDep,
    days: Annotated[int, Query(ge=1, le=61, description="days of history shown")] = 3,
) -> Response:
    return await _reader_page(
        request,
        store,
        "house.html",
        lambda db: views.house_page(db, house_or_404(db, house_id), days),
        _house_context,
    )


@router.get("/ui/login", response_class=HTMLResponse)
def login_form(
    request: Request, next_path: Annotated[str, Query(alias="next", max_length=512)] = "/ui/"
) -> HTMLResponse:
    return _login_page(request, next_path, 200)


@router.post("/ui/login", response_class=HTMLResponse)
def login(
    request: Request,
    token: Annotated[str, Form(max_length=512)],
    next_path: Annotated[str, Form(alias="next", max_length=512)] = "/ui/",
) -> Response:
    """Check the token with the API's rule; if good, keep it in a cookie and go back."""
    if not _reads_allowed(request, token):
        return _login_page(request, next_path, 403, "That token is not valid here.")
    response = RedirectResponse(_safe_next(next_path), status_code=303)
    response.set_cookie(COOKIE, token, httponly=True, samesite="strict", path="/ui")
    return response


@functools.cache
def _redoc_js() -> bytes:
    """ReDoc's build with its one outside reference, the badge's logo, pointed at ours."""
    text = (OFFLINE_DOCS / "redoc.standalone.js").read_bytes()
    return text.replace(REDOC_LOGO, b"/ui/static/favicon.png")


@router.get("/ui/static/{name}")
def static(name: str) -> Response:
    """The vendored assets: a fixed list of files shipped in the packages, nothing else."""
    folder = STATIC_FILES.get(name)
    if folder is None:
        raise HTTPException(404, f"no asset {name!r}")
    cache = {"Cache-Control": "max-age=3600"}
    if name == "redoc.standalone.js":
        return Response(_redoc_js(), media_type="text/javascript", headers=cache)
    return FileResponse(str(folder / name), headers=cache)


@router.get("/favicon.ico")
def favicon() -> Response:
    """What a browser asks for on any page, /metrics' text included."""
    return static("favicon.png")


@router.get("/docs", response_class=HTMLResponse)
def swagger(request: Request) -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url=request.app.openapi_url,
        title="heatmpc: Swagger UI",
        swagger_js_url="/ui/static/swagger-ui-bundle.js",
        swagger_css_url="/ui/static/swagger-ui.css",
        swagger_favicon_url="/ui/static/favicon.png",
    )


@router.get("/redoc", response_class=HTMLResponse)
def redoc(request: Request) -> HTMLResponse:
    return get_redoc_html(
        openapi_url=request.app.openapi_url,
        title="heatmpc: ReDoc",
        redoc_js_url="/ui/static/redoc.standalone.js",
        redoc_favicon_url="/ui/static/favicon.png",
        with_google_fonts=False,
    )
