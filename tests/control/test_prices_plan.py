"""A plan through the real service follows the house's prices: heat moves to the cheap slots."""

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.schemas.common import from_s
from service.settings import Settings
from service.store import repo
from service.store.db import make_engine, make_sessions

START = 1763856000  # 2025-11-23T00:00Z, 01:00 in Oslo: night setback until 07:00
TOKEN = "prices-token"


@pytest.fixture
def client(db_url):
    settings = Settings(db_url=db_url, zenoh_enabled=False, clock="sim", api_token=TOKEN)
    with TestClient(create_app(settings)) as test_client:
        test_client.headers["Authorization"] = f"Bearer {TOKEN}"
        yield test_client


def start_house(client, house, prices=None):
    new = {"id": house, "mode": "mpc", "backoff_quantile": None}
    client.post("/api/v1/houses", json=new).raise_for_status()
    forecast = [
        {"time": from_s(START + 3600 * h).isoformat(), "t_out_c": -5.0, "ghi_wm2": 0.0}
        for h in range(27)
    ]
    client.post(f"/api/v1/houses/{house}/forecasts", json={"forecast": forecast})
    if prices is not None:
        body = {
            "prices": [
                {"time": from_s(START + 3600 * h).isoformat(), "price_per_kwh": p}
                for h, p in enumerate(prices)
            ]
        }
        client.put(f"/api/v1/houses/{house}/prices", json=body).raise_for_status()
    sample = {"time": from_s(START).isoformat(), "t_in_c": 20.5, "t_out_c": -5.0}
    client.post(f"/api/v1/houses/{house}/samples", json={"samples": [sample]}).raise_for_status()
    return client.get(f"/api/v1/houses/{house}/plan").json()


def test_a_plan_moves_its_heat_to_the_cheap_night_and_reports_its_cost(client):
    # Cheap until 07:00 local (the first 6 hours), dear for the rest of the day.
    prices = [0.2] * 6 + [2.0] * 18
    flat = start_house(client, "flat")
    priced = start_house(client, "priced", prices)
    assert flat["status"] == priced["status"] == "optimal"
    assert flat["cost"] is None and priced["cost"] is not None
    q_flat, q_priced = np.array(flat["q_heat_w"]), np.array(priced["q_heat_w"])
    cheap = slice(0, 24)
    # More of the heat in the cheap hours, less in the dear ones, and a lower bill.
    assert q_priced[cheap].sum() > q_flat[cheap].sum() + 1000.0
    assert q_priced[24:].sum() < q_flat[24:].sum()
    slot_price = np.repeat(prices, 4)
    bill = lambda q: float(np.sum(slot_price * q) * 0.25 / 1000)  # noqa: E731
    assert priced["cost"] == pytest.approx(bill(q_priced), rel=1e-6)
    assert bill(q_priced) < 0.9 * bill(q_flat)
    # Both stay in the band they were given (no back-off: the band's own limits).
    for plan in (flat, priced):
        assert plan["t_low_effective_c"] == plan["t_low_c"]
        assert plan["t_up_effective_c"] == plan["t_up_c"]
        hours = np.array(plan["q_heat_w"]).reshape(-1, 4).mean(axis=1) / 1000
        assert plan["peak_kw"] == pytest.approx(hours.max(), rel=1e-6)
        assert plan["discomfort_kh"] < 0.05


def test_slots_past_the_known_prices_are_planned_for_energy(client):
    # Prices only for the first 12 hours: the plan still covers 24 h, costs what is known.
    plan = start_house(client, "half", [1.0] * 12)
    assert plan["status"] == "optimal" and len(plan["q_heat_w"]) == 96
    q = np.array(plan["q_heat_w"])
    assert plan["cost"] == pytest.approx(float(q[:48].sum()) * 0.25 / 1000, rel=1e-6)


def stored_plan(db_url, house):
    engine = make_engine(db_url)
    try:
        with make_sessions(engine)() as db:
            step = repo.last_plan_step(db, house)
            assert step is not None and step.plan is not None
            return step.slot_s, step.plan
    finally:
        engine.dispose()


def test_the_plan_answered_keeps_its_peak_with_the_hours_heat_so_far(client, db_url):
    new = {"id": "peaky", "mode": "mpc", "backoff_quantile": None, "peak_weight_per_kw": 5.0}
    client.post("/api/v1/houses", json=new).raise_for_status()
    forecast = [
        {"time": from_s(START + 3600 * h).isoformat(), "t_out_c": 5.0, "ghi_wm2": 0.0}
        for h in range(27)
    ]
    client.post("/api/v1/houses/peaky/forecasts", json={"forecast": forecast}).raise_for_status()
    # The clock hour's first three slots heated hard, as the gateway reported; the last
    # sample's slot (:45) is the plan's first, mid-hour.
    samples = [
        {"time": from_s(START + 900 * k).isoformat(), "t_in_c": 20.5, "t_out_c": 5.0}
        | ({"q_heat_w": 3200.0} if k < 3 else {})
        for k in range(4)
    ]
    client.post("/api/v1/houses/peaky/samples", json={"samples": samples}).raise_for_status()
    answered = client.get("/api/v1/houses/peaky/plan").json()
    slot_s, stored = stored_plan(db_url, "peaky")
    assert slot_s == START + 2700 and answered["start"].startswith("2025-11-23T00:45")
    assert stored["peak_kw"] is not None
    assert answered["peak_kw"] == pytest.approx(stored["peak_kw"])
    # The first hour's own 2.4 kWh so far count: above any hour the plan heats (a mild day).
    first_slot_kwh = answered["q_heat_w"][0] * 0.25 / 1000
    assert answered["peak_kw"] == pytest.approx(2.4 + first_slot_kwh, abs=1e-6)
    hours = np.array(answered["q_heat_w"][1:-3]).reshape(-1, 4).mean(axis=1) / 1000
    assert hours.max() < 2.4 - 0.1
