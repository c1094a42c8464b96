"""The dashboard and the API's docs in a real browser: Debian's Chromium, headless.

Playwright drives the system's ``/usr/bin/chromium`` (``executable_path``);
nothing is downloaded. Every request the pages make is recorded: none may
leave the service, none may fail, and the console stays free of errors.
"""

import re
import shutil

import pytest

from tests.support.dashboard import HOUSE, READ_TOKEN, STEPPED
from tests.support.services import Service

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def browser():
    """One Chromium for the module; each test opens its own page."""
    playwright = pytest.importorskip("playwright.sync_api")
    if shutil.which(CHROMIUM) is None:
        pytest.fail("Debian's chromium is not installed (apt-get install -y chromium)")
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True)
        yield browser
        browser.close()


@pytest.fixture
def page(browser, served):
    """A fresh page that records console errors, failed and outside requests."""
    service, _, _ = served
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.problems = []
    page.on(
        "console",
        lambda m: (
            page.problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None
        ),
    )
    page.on("pageerror", lambda err: page.problems.append(f"page error: {err}"))
    page.on(
        "request",
        lambda r: (
            None
            if r.url.startswith((service.url, f"blob:{service.url}"))  # ReDoc's worker is a blob
            else page.problems.append(f"request outside the service: {r.url}")
        ),
    )
    page.on("requestfailed", lambda r: page.problems.append(f"request failed: {r.url}"))
    yield page
    page.close()


def sign_in(page, url):
    page.goto(f"{url}/ui/")
    assert page.locator("form input[name=token]").count() == 1  # the read token is needed
    page.fill("input[name=token]", READ_TOKEN)
    page.click("button[type=submit]")
    page.wait_for_url(f"{url}/ui/")


def test_the_fleet_and_a_house_with_its_charts(page, served, tmp_path):
    service, client, rows = served
    if client.get("/api/v1/houses/a2").status_code == 404:  # a second house, never stepped
        assert client.post("/api/v1/houses", json={"id": "a2"}).status_code == 201
    sign_in(page, service.url)
    row = page.locator(f"#fleet tbody tr:has(a[href='/ui/houses/{HOUSE}'])")
    cells = row.locator("td").all_inner_texts()
    assert cells[0] == HOUSE and cells[1] == "mpc"
    assert cells[3] in ("optimal", "inaccurate")
    page.screenshot(path=str(tmp_path / "fleet.png"), full_page=True)
    houses = (
        "() => [...document.querySelectorAll('#fleet tbody tr')].map(r => r.cells[0].innerText)"
    )
    for order in (["a2", HOUSE], [HOUSE, "a2"]):  # a click sorts, a second reverses
        page.click("#fleet th:has-text('house')")
        assert page.evaluate(houses) == order
    page.click("#fleet th:has-text('last step')")
    assert page.evaluate(houses) == ["a2", HOUSE]  # never stepped first
    assert page.locator("meta[http-equiv=refresh]").get_attribute("content") == "60"

    page.click(f"a[href='/ui/houses/{HOUSE}']")
    page.wait_for_function("window.heatmpcCharts !== undefined")
    counts = page.evaluate(
        """() => {
            const c = window.heatmpcCharts;
            const shown = (u, i) => u.data[i].filter(v => v !== null).length;
            return {
                grid: c.temperature.data[0].length,
                measured: shown(c.temperature, 3),
                predicted: shown(c.temperature, 4),
                planned: shown(c.temperature, 5),
                band: shown(c.temperature, 1),
                commanded: shown(c.heating, 1),
                planned_power: shown(c.heating, 3),
                error_s: shown(c.error, 1),
                threshold: shown(c.error, 2),
                series: [c.temperature, c.heating, c.error].map(u => u.series.length),
            };
        }"""
    )
    steps = client.get(f"/api/v1/houses/{HOUSE}/steps").json()
    days = 3
    history = days * 96  # the last 3 days up to the last step's slot
    assert counts["grid"] == history + 96  # and the 24 h plan ahead, on the same axis
    assert counts["measured"] == sum(r["t_in_c"] is not None for r in rows[-history:])
    assert counts["predicted"] == counts["commanded"] == len(steps) == STEPPED + 1
    assert counts["error_s"] == sum(s["error_s"] is not None for s in steps)
    assert counts["planned"] == counts["planned_power"] + 1 == 96  # from the last step's slot
    assert counts["band"] == counts["threshold"] == counts["grid"]
    assert counts["series"] == [7, 4, 3]
    # The time axis as Oslo writes the time: 24 hours, never "12am" or "8pm".
    ticks = page.evaluate("() => window.heatmpcCharts.temperature.axes[0]._values")
    written = r"(\d\d:\d\d|\d{1,2}\.\d{1,2}\.)(\n.*)?"
    assert ticks and all(re.fullmatch(written, t) for t in ticks), ticks
    versions = page.locator("#versions tbody tr").all_inner_texts()
    assert len(versions) == len(client.get(f"/api/v1/houses/{HOUSE}/parameter-sets").json())
    assert any("job 1" in v for v in versions)  # who made it, and the verdict's reason
    page.screenshot(path=str(tmp_path / "house.png"), full_page=True)
    assert (tmp_path / "house.png").stat().st_size > 10_000
    assert page.problems == []


def test_swagger_and_redoc_work_offline_with_the_authorize_button(page, served, tmp_path):
    service, _, _ = served
    page.goto(f"{service.url}/docs")
    page.wait_for_selector(".swagger-ui .btn.authorize")
    page.wait_for_selector(".opblock-summary-path[data-path='/api/v1/houses']", state="attached")
    page.screenshot(path=str(tmp_path / "docs.png"))
    page.goto(f"{service.url}/redoc")
    page.wait_for_selector("text=heatmpc", state="attached")
    page.wait_for_selector("[data-section-id]", state="attached")
    page.screenshot(path=str(tmp_path / "redoc.png"))
    assert page.problems == []


def test_the_pages_of_a_service_started_on_a_demos_database(browser, router_demo, tmp_path):
    """The first hour: a demo, then ``heatmpc serve`` on its database, looked at in a browser."""
    done, workdir = router_demo  # a day of the demo, run once for the session
    assert done.returncode == 0, done.stderr[-2000:]
    # The demo's database (its workdir's heatmpc.db), no read token.
    service = Service(tmp_path, f"sqlite:///{workdir / 'heatmpc.db'}")
    service.start()
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    problems = []
    page.on("console", lambda m: m.type == "error" and problems.append(m.text))
    page.on("pageerror", lambda err: problems.append(str(err)))
    try:
        page.goto(f"{service.url}/ui/")
        assert page.locator("#fleet tbody tr td").first.inner_text() == "demo"
        page.goto(f"{service.url}/ui/houses/demo?days=1")
        page.wait_for_function("window.heatmpcCharts !== undefined")
        measured, commanded = page.evaluate(
            """() => {
                const c = window.heatmpcCharts;
                return [c.temperature.data[3], c.heating.data[1]]
                    .map(d => d.filter(v => v !== null).length);
            }"""
        )
        assert measured == commanded == 96  # the demo's day, each slot measured and commanded
        page.screenshot(path=str(tmp_path / "demo-house.png"), full_page=True)
        page.goto(f"{service.url}/docs")
        page.wait_for_selector(".swagger-ui .btn.authorize")
        metrics = page.goto(f"{service.url}/metrics")
        assert metrics.status == 200 and "heatmpc_bus_connected" in page.content()
    finally:
        page.close()
        service.stop()
    assert problems == []
