"""Prices over Zenoh (a real session on loopback): the validators of REST, counted drops."""

import json

import pytest

from service.schemas.common import from_s
from tests.support.waiting import wait_for

START = 1763856000  # 2025-11-23T00:00Z


def message(prices, house="h1", first_h=0):
    rows = [
        {"time": from_s(START + 3600 * (first_h + h)).isoformat(), "price_per_kwh": p}
        for h, p in enumerate(prices)
    ]
    return json.dumps({"schema_version": 1, "house": house, "prices": rows})


def stored(client):
    return [r["price_per_kwh"] for r in client.get("/api/v1/houses/h1/prices").json()["prices"]]


def test_prices_on_zenoh_are_stored_as_rest_stores_them_and_bad_ones_dropped(service):
    client, session, app = service
    session.put("heatmpc/h1/prices", message([1.0, 2.0, 3.0]))
    wait_for(lambda: len(stored(client)) == 12, 10, what="12 slots priced")
    assert stored(client) == [1.0] * 4 + [2.0] * 4 + [3.0] * 4

    bad = [
        b"{not json",
        message([1.0, 5000.0]).encode(),  # past the limits
        message([9.0], house="h2").encode(),  # another house's prices on h1's key
        json.dumps(
            {
                "schema_version": 1,
                "house": "h1",
                "prices": [
                    {"time": from_s(START + 3600).isoformat(), "price_per_kwh": 9.0},
                    {"time": from_s(START).isoformat(), "price_per_kwh": 9.0},
                ],
            }
        ).encode(),  # times that do not increase
        message([9.0]).replace("00:00:00", "00:07:00").encode(),  # off the grid
    ]
    for payload in bad:
        session.put("heatmpc/h1/prices", payload)
    session.put("heatmpc/ghost/prices", message([9.0], house="ghost"))
    # A good one after them: its hours replace their range only (a row alone: one slot).
    session.put("heatmpc/h1/prices", message([7.0], first_h=1))
    session.put("heatmpc/h1/prices", message([6.0, 6.0], first_h=2))
    wait_for(lambda: len(stored(client)) == 16, 10, what="16 slots priced")
    assert stored(client) == [1.0] * 4 + [7.0, 2.0, 2.0, 2.0] + [6.0] * 8
    dropped = app.state.bus.dropped
    assert dropped["malformed prices"] == 4
    assert dropped["prices of another house"] == 1
    assert dropped["prices of an unknown house"] == 1
    status = client.get("/api/v1/houses/h1/status").json()
    assert status["dropped"]["malformed prices"] == 4


def test_prices_from_zenoh_reach_the_next_plan(service):
    client, session, _ = service
    client.patch("/api/v1/houses/h1", json={"backoff_quantile": None})
    session.put("heatmpc/h1/prices", message([1.0] * 24))
    wait_for(lambda: len(stored(client)) == 96, 10, what="96 slots priced")
    sample = {"time": from_s(START).isoformat(), "t_in_c": 20.5, "t_out_c": 1.0}
    client.post("/api/v1/houses/h1/samples", json={"samples": [sample]}).raise_for_status()
    plan = client.get("/api/v1/houses/h1/plan").json()
    assert plan["cost"] == pytest.approx(sum(plan["q_heat_w"]) * 0.25 / 1000, rel=1e-6)


def test_prices_the_database_was_too_busy_for_are_stored_again_not_dropped(service, monkeypatch):
    """SQLite's ``database is locked`` under load once dropped a day of a house's prices."""
    import sqlite3

    from sqlalchemy.exc import OperationalError

    import service.control.ingest as ingest

    client, session, app = service
    store_prices, busy = ingest.store_prices, {"left": 2}

    def locked_twice(db, house_id, rows):
        if busy["left"]:
            busy["left"] -= 1
            raise OperationalError("DELETE …", {}, sqlite3.OperationalError("database is locked"))
        return store_prices(db, house_id, rows)

    monkeypatch.setattr(ingest, "store_prices", locked_twice)
    session.put("heatmpc/h1/prices", message([1.0, 2.0]))
    wait_for(lambda: len(stored(client)) == 8, 10, what="8 slots priced")
    assert stored(client) == [1.0] * 4 + [2.0] * 4
    assert busy["left"] == 0 and not app.state.bus.dropped
