"""Prices over REST: stored per slot, a PUT replaces its range whole, bad rows store nothing."""

import threading
from concurrent.futures import ThreadPoolExecutor

from service.schemas.common import from_s
from service.schemas.rest import MAX_PRICE_SLOTS

START = 1763856000  # 2025-11-23T00:00Z


def at(k, minutes=15):
    return from_s(START + 60 * minutes * k).isoformat()


def hourly(prices, first=0):
    return {
        "prices": [{"time": at(first + h, 60), "price_per_kwh": p} for h, p in enumerate(prices)]
    }


def stored(client, house, **params):
    response = client.get(f"/api/v1/houses/{house}/prices", params=params)
    assert response.status_code == 200
    return [(row["time"], row["price_per_kwh"]) for row in response.json()["prices"]]


def test_a_day_of_hourly_prices_is_stored_per_slot_and_read_back(client, house):
    day = [1.0 + 0.1 * h for h in range(24)]
    response = client.put(f"/api/v1/houses/{house}/prices", json=hourly(day))
    assert response.status_code == 200
    answered = response.json()["prices"]
    assert len(answered) == 96  # each hour's price over its four slots
    rows = stored(client, house)
    assert len(rows) == 96
    assert rows[0] == (at(0).replace("+00:00", "Z"), 1.0)
    assert rows[4][1] == 1.1 and rows[95][1] == day[23]
    # A range: [start, end)
    assert len(stored(client, house, start=at(8), end=at(16))) == 8


def test_a_put_replaces_its_range_and_leaves_the_rest(client, house):
    client.put(f"/api/v1/houses/{house}/prices", json=hourly([1.0] * 24)).raise_for_status()
    # Quarter-hourly prices for 02:00-03:00: the four slots of that hour, nothing else.
    quarter = {"prices": [{"time": at(8 + k), "price_per_kwh": 5.0 + k} for k in range(4)]}
    client.put(f"/api/v1/houses/{house}/prices", json=quarter).raise_for_status()
    rows = stored(client, house)
    assert len(rows) == 96
    assert [p for _, p in rows[6:14]] == [1.0, 1.0, 5.0, 6.0, 7.0, 8.0, 1.0, 1.0]
    # The next day's prices come a day later: appended, the first day untouched.
    client.put(f"/api/v1/houses/{house}/prices", json=hourly([2.0] * 24, first=24))
    rows = stored(client, house)
    assert len(rows) == 192 and rows[8][1] == 5.0 and rows[96][1] == 2.0


def test_bad_rows_are_refused_naming_the_row_and_field_and_nothing_is_stored(client, house):
    client.put(f"/api/v1/houses/{house}/prices", json=hourly([1.0] * 24)).raise_for_status()
    before = stored(client, house)
    url = f"/api/v1/houses/{house}/prices"
    cases = [
        # out of the limits
        (
            {
                "prices": [
                    {"time": at(0), "price_per_kwh": 3.0},
                    {"time": at(1), "price_per_kwh": 1e6},
                ]
            },
            ["body", "prices", 1, "price_per_kwh"],
        ),
        # off the 15-min grid
        (
            {
                "prices": [
                    {"time": at(0), "price_per_kwh": 3.0},
                    {"time": at(7, 1), "price_per_kwh": 3.0},
                ]
            },
            ["body", "prices", 1, "time"],
        ),
        # times that do not increase
        (
            {
                "prices": [
                    {"time": at(4), "price_per_kwh": 3.0},
                    {"time": at(2), "price_per_kwh": 3.0},
                ]
            },
            ["body", "prices", 1, "time"],
        ),
        # no offset
        (
            {"prices": [{"time": "2025-11-23T00:00:00", "price_per_kwh": 3.0}]},
            ["body", "prices", 0, "time"],
        ),
        # a text is not a number
        (
            {"prices": [{"time": at(0), "price_per_kwh": "3.0"}]},
            ["body", "prices", 0, "price_per_kwh"],
        ),
        # an unknown field
        (
            {"prices": [{"time": at(0), "price_per_kwh": 3.0, "currency": "NOK"}]},
            ["body", "prices", 0, "currency"],
        ),
        # more than a month
        (
            {
                "prices": [
                    {"time": at(0), "price_per_kwh": 3.0},
                    {"time": at(MAX_PRICE_SLOTS), "price_per_kwh": 3.0},
                ]
            },
            ["body", "prices"],
        ),
        ({"prices": []}, ["body", "prices"]),
    ]
    for body, loc in cases:
        response = client.put(url, json=body)
        assert response.status_code == 422, body
        assert response.json()["detail"][0]["loc"] == loc, response.json()
    # NaN and infinity as JSON literals
    for literal in ("NaN", "Infinity", "-Infinity"):
        text = f'{{"prices": [{{"time": "{at(0)}", "price_per_kwh": {literal}}}]}}'
        response = client.put(url, content=text, headers={"Content-Type": "application/json"})
        assert response.status_code == 422
        assert response.json()["detail"][0]["loc"][:3] == ["body", "prices", 0]
    assert stored(client, house) == before


def test_prices_need_the_token_and_a_house(client, house):
    body = hourly([1.0])
    anonymous = client.put(
        f"/api/v1/houses/{house}/prices", json=body, headers={"Authorization": ""}
    )
    assert anonymous.status_code == 401
    assert client.put("/api/v1/houses/nobody/prices", json=body).status_code == 404
    assert client.get("/api/v1/houses/nobody/prices").status_code == 404
    assert stored(client, house) == []


def test_overlapping_puts_at_once_on_postgresql_are_all_stored_whole(serve, pg_url):
    """Writes of one house's prices are serialised: none fails on the slots another wrote."""
    client = serve(db_url=pg_url, api_token="s3cret")
    client.headers["Authorization"] = "Bearer s3cret"
    assert client.post("/api/v1/houses", json={"id": "h1"}).status_code == 201
    url = "/api/v1/houses/h1/prices"
    # Sixteen bodies of 12 h each from 00:00 to 07:00: body i has price 1 + i throughout.
    firsts = [i % 8 for i in range(16)]
    bodies = [hourly([1.0 + i] * 12, first=first) for i, first in enumerate(firsts)]
    barrier = threading.Barrier(len(bodies))

    def put(body):
        barrier.wait()
        return client.put(url, json=body)

    for _ in range(3):
        with ThreadPoolExecutor(len(bodies)) as pool:
            responses = list(pool.map(put, bodies))
        assert [r.status_code for r in responses] == [200] * len(bodies)
        rows = stored(client, "h1")
        assert [time for time, _ in rows] == [at(k).replace("+00:00", "Z") for k in range(4 * 19)]
        for k, (_, price) in enumerate(rows):
            covering = {1.0 + i for i, h in enumerate(firsts) if 4 * h <= k < 4 * h + 48}
            assert price in covering, (k, price)
