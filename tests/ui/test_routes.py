"""The dashboard's routes in process: the read token, the assets, what a page holds."""

import re

import pytest

from service.schemas.common import from_s
from tests.support.databases import copy_sqlite
from tests.support.services import in_process

START = 1768460400  # 2026-01-15T07:00Z, 08:00 in Oslo
WRITE, READ = "writer-t0ken", "reader-t0ken"


@pytest.fixture(scope="module")
def served_in_process(tmp_path_factory, migrated_sqlite):
    """One service for the module: its tests only read, each with its own cookies."""
    db_url = copy_sqlite(migrated_sqlite, tmp_path_factory.mktemp("ui") / "h.db")
    with in_process(db_url, api_token=WRITE, read_token=READ) as client:
        writer = {"Authorization": f"Bearer {WRITE}"}
        r = client.post("/api/v1/houses", json={"id": "h1", "mode": "mpc"}, headers=writer)
        assert r.status_code == 201
        rows = [
            {
                "time": from_s(START + 900 * k).isoformat(),
                "t_in_c": 19.0,
                "t_out_c": -5.0,
                "q_heat_w": 2000.0,
            }
            for k in range(4)
        ]
        r = client.post("/api/v1/houses/h1/samples", json={"samples": rows}, headers=writer)
        assert r.status_code == 200
        yield client


@pytest.fixture
def app_client(served_in_process):
    """The module's service, as a browser that has not signed in."""
    served_in_process.cookies.clear()
    yield served_in_process
    served_in_process.cookies.clear()


def sign_in(client, token=READ, next_path="/ui/"):
    return client.post(
        "/ui/login", data={"token": token, "next": next_path}, follow_redirects=False
    )


def test_a_page_without_the_read_token_sends_the_browser_to_the_form(app_client):
    r = app_client.get("/ui/houses/h1", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/ui/login?next=%2Fui%2Fhouses%2Fh1"
    form = app_client.get(r.headers["location"])
    assert form.status_code == 200 and 'value="/ui/houses/h1"' in form.text
    assert app_client.get("/metrics").status_code == 401  # the read token rules there too


def test_the_root_of_the_service_is_its_dashboard(app_client):
    for path in ("/", "/ui"):
        r = app_client.get(path, follow_redirects=False)
        assert r.status_code == 307 and r.headers["location"] == "/ui/"


def test_a_wrong_token_is_refused_and_sets_no_cookie(app_client):
    r = sign_in(app_client, token="guess")
    assert r.status_code == 403 and "not valid" in r.text
    assert "set-cookie" not in r.headers
    assert app_client.get("/ui/", follow_redirects=False).status_code == 303


@pytest.mark.parametrize("token", [READ, WRITE])
def test_the_read_or_the_write_token_opens_the_pages_by_an_httponly_cookie(app_client, token):
    r = sign_in(app_client, token=token, next_path="/ui/houses/h1")
    assert r.status_code == 303 and r.headers["location"] == "/ui/houses/h1"
    cookie = r.headers["set-cookie"]
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie and "Path=/ui" in cookie
    page = app_client.get("/ui/houses/h1")
    assert (
        page.status_code == 200 and '<script type="application/json" id="chart-data">' in page.text
    )


def test_after_signing_in_the_browser_goes_only_to_a_page_of_the_dashboard(app_client):
    for elsewhere in ("https://example.org/", "//example.org/ui/", "/api/v1/houses"):
        assert sign_in(app_client, next_path=elsewhere).headers["location"] == "/ui/"


def test_the_fleet_shows_the_house_against_its_band_and_todays_energy(app_client):
    sign_in(app_client)
    page = app_client.get("/ui/").text
    row = re.search(r'<tr class="comfort-(\w+)">(.*?)</tr>', page, re.S)
    assert row.group(1) == "below"  # 19.0 °C against 20 °C at 08:45 in Oslo
    cells = re.findall(r'<td data-value="([^"]*)"', row.group(2))
    house, mode, _, status, t_in, low, energy, version, alarms = cells
    assert (house, mode, t_in, low, version) == ("h1", "mpc", "19.0", "20.0", "1")
    assert status in ("optimal", "inaccurate")
    assert float(energy) == pytest.approx(4 * 2.0 * 0.25)  # four slots of 2 kW today
    assert alarms == "1"  # no forecast: the plan is on persistence
    assert "/ui/houses/h1" in page


def test_an_unknown_house_is_a_404_and_bad_days_a_422(app_client):
    sign_in(app_client)
    assert app_client.get("/ui/houses/nowhere").status_code == 404
    r = app_client.get("/ui/houses/h1", params={"days": 0})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "days"]


def test_only_the_vendored_assets_are_served(app_client):
    for name, kind in (
        ("uPlot.iife.min.js", "javascript"),
        ("heatmpc.js", "javascript"),
        ("swagger-ui-bundle.js", "javascript"),
        ("swagger-ui.css", "css"),
    ):
        r = app_client.get(f"/ui/static/{name}")
        assert r.status_code == 200 and kind in r.headers["content-type"], name
    redoc = app_client.get("/ui/static/redoc.standalone.js")
    assert redoc.status_code == 200 and b"cdn.redoc.ly" not in redoc.content
    for name in ("__init__.py", "..%2Fviews.py", "uPlot.LICENSE", "routes.py"):
        assert app_client.get(f"/ui/static/{name}").status_code == 404, name


def test_the_docs_load_their_assets_from_the_service(app_client):
    for path in ("/docs", "/redoc"):
        page = app_client.get(path).text
        sources = re.findall(r'(?:src|href)="([^"]+)"', page)
        assert sources and all(s.startswith("/") for s in sources), sources
        assert "cdn" not in page and "googleapis" not in page


@pytest.mark.parametrize(
    ("time_zone", "cycle"),
    [
        ("Europe/Oslo", "h23"),
        ("Europe/Berlin", "h23"),
        ("Asia/Tokyo", "h23"),
        ("UTC", "h23"),
        ("America/New_York", "h12"),
        ("Australia/Sydney", "h12"),
        ("Asia/Kolkata", "h12"),
    ],
)
def test_the_charts_write_the_time_as_the_houses_country_does(time_zone, cycle):
    from service.api.ui.views import hour_cycle

    assert hour_cycle(time_zone) == cycle
