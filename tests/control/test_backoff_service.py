"""The back-off in the service: the prior first, then learned from the house's own record
after a step, stored per version, and held by the next plans."""

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.core.backoff import BackoffSettings, prior_backoff, relearn_due
from service.core.controller import phase_of as phase_s
from service.schemas.common import from_s
from service.settings import Settings
from service.sim.rc_plant import DRIFTED_HOUSE, example_series
from tests.support.rest import sample_rows

START = 1763856000  # 2025-11-23T00:00Z
TOKEN = "backoff-token"


@pytest.fixture
def client(db_url):
    settings = Settings(db_url=db_url, zenoh_enabled=False, clock="sim", api_token=TOKEN)
    with TestClient(create_app(settings)) as test_client:
        test_client.headers["Authorization"] = f"Bearer {TOKEN}"
        yield test_client


def effective_margin(plan):
    return np.array(plan["t_low_effective_c"]) - np.array(plan["t_low_c"])


def below_the_top(plan):
    """Slots where the raised limit is not capped by the upper one."""
    return np.array(plan["t_low_c"]) + 2.0 < np.array(plan["t_up_c"])


def test_the_prior_then_the_learned_back_off_raise_the_plans_lower_limit(client):
    client.post("/api/v1/houses", json={"id": "b1", "mode": "mpc"}).raise_for_status()
    assert client.get("/api/v1/houses/b1").json()["backoff_quantile"] == 0.95
    first = {"time": from_s(START).isoformat(), "t_in_c": 20.5, "t_out_c": 1.0}
    client.post("/api/v1/houses/b1/samples", json={"samples": [first]}).raise_for_status()
    plan = client.get("/api/v1/houses/b1/plan").json()
    prior = prior_backoff(96, BackoffSettings())
    mask = below_the_top(plan)
    # No history yet: the documented prior, the limit above the band.
    assert np.allclose(effective_margin(plan)[mask], prior[mask], atol=1e-4)
    assert (effective_margin(plan) > 0).all()
    backoff = client.get("/api/v1/houses/b1/backoff").json()
    assert backoff["source"] == "prior" and backoff["version"] == 1
    assert np.allclose(backoff["by_lead_k"], prior, atol=1e-4)

    # A week of the house's own record, made by a house the model does not fit (the
    # drifted one), then a new version (an upload of the same set): a new version learns
    # from the record at its first step, without waiting for the house's daily slot.
    history = example_series(7.0, seed=5, params=DRIFTED_HOUSE, start_s=START + 900)
    client.post("/api/v1/houses/b1/samples", json={"samples": sample_rows(history)})
    daily = client.get("/api/v1/houses/b1/backoff").json()  # the house's day came round
    assert daily["source"] == "learned" and daily["version"] == 1
    assert daily["learned_until"] == from_s(int(history.time_s[-1])).isoformat().replace(
        "+00:00", "Z"
    )
    versions = client.get("/api/v1/houses/b1/parameter-sets/1").json()
    upload = {
        key: versions["params"][key] for key in ("Ci", "Ce", "UAie", "UAea", "UAinf", "Ai", "Ae")
    }
    client.post("/api/v1/houses/b1/parameter-sets", json=upload).raise_for_status()  # version 2
    after = int(history.time_s[-1]) + 900
    nxt = {"time": from_s(after).isoformat(), "t_in_c": float(history.t_in_c[-1]), "t_out_c": 1.0}
    client.post("/api/v1/houses/b1/samples", json={"samples": [nxt]}).raise_for_status()
    learned = client.get("/api/v1/houses/b1/backoff").json()
    assert learned["source"] == "learned" and learned["version"] == 2
    assert learned["readings"] > 600
    by_lead = np.array(learned["by_lead_k"])
    assert not np.allclose(by_lead, prior, atol=0.02)  # learned from the errors, not the prior
    assert (by_lead >= 0).all() and (by_lead <= 2.0).all()
    # The step after it plans with the learned margin: max(by lead, by time of day).
    later = {"time": from_s(after + 900).isoformat(), "t_in_c": nxt["t_in_c"], "t_out_c": 1.0}
    client.post("/api/v1/houses/b1/samples", json={"samples": [later]}).raise_for_status()
    plan = client.get("/api/v1/houses/b1/plan").json()
    assert plan["parameter_version"] == 2
    ends = (after + 900 + 900 * np.arange(1, 97)) // 900 % 96
    expected = np.maximum(by_lead, np.array(learned["by_clock_k"])[ends])
    mask = below_the_top(plan)
    assert np.allclose(effective_margin(plan)[mask], expected[mask], atol=1e-4)
    assert (effective_margin(plan)[mask] > 0).all()


def test_the_back_off_is_off_at_null_and_the_plan_holds_the_band(client):
    new = {"id": "b0", "mode": "mpc", "backoff_quantile": None}
    client.post("/api/v1/houses", json=new).raise_for_status()
    first = {"time": from_s(START).isoformat(), "t_in_c": 20.5, "t_out_c": 1.0}
    client.post("/api/v1/houses/b0/samples", json={"samples": [first]}).raise_for_status()
    plan = client.get("/api/v1/houses/b0/plan").json()
    assert plan["t_low_effective_c"] == plan["t_low_c"]
    assert client.get("/api/v1/houses/b0/backoff").json()["source"] == "off"


def test_learning_again_is_due_once_a_day_at_the_houses_own_phase():
    settings = BackoffSettings()
    phase = phase_s("house-1")
    assert phase % 900 == 0 and 0 <= phase < 86400
    assert phase_s("house-1") != phase_s("house-2")  # spread, not all in one slot
    learned_at = START + phase + 3600
    due = [
        relearn_due(
            learned_at + 900 * k,
            settings,
            version=1,
            learned_version=1,
            learned_s=learned_at,
            phase_s=START + phase,
        )
        for k in range(1, 200)
    ]
    # The next boundary of the house's day: 23 h later, then every 24 h.
    assert due.index(True) == 23 * 4 - 1
    assert relearn_due(
        learned_at + 900, settings, version=2, learned_version=1, learned_s=learned_at
    )  # a new version learns at once
    assert relearn_due(learned_at, settings, version=1, learned_version=None, learned_s=None)


def test_a_house_without_a_stored_back_off_stores_the_prior_and_learns_at_its_phase():
    from service.control.backoffs import margins_of, row_of
    from service.control.data import house_config
    from service.core.controller import ControllerState, horizon_inputs, prior, relearn_due
    from service.core.readings import SensorRules
    from service.store.models import House

    house = House(
        id="fleet-7",
        active_version=3,
        backoff_quantile=0.95,
        backoff_upper=False,
        horizon_slots=96,
        peak_weight_per_kw=0.4,
        mode="mpc",
        q_max_w=3220.0,
        strategy="full",
        error_mode="open_loop",
        error_window=12,
        error_threshold_k=5.0,
        training_days=7.0,
        command="power",
        time_zone="Europe/Oslo",
        floor_area_m2=160.0,
        comfort={"low_c": 20.0, "high_c": 24.0, "periods": []},
    )
    config = house_config(house, SensorRules())
    slot = START + 900 * 40
    margins = prior(config, 3, slot)  # what the first step stores
    state = ControllerState(margins=margins)
    assert not relearn_due(config, state, 3, slot)  # not in this slot for every house at once
    row = row_of(house, config, margins, 0)
    assert row.version == 3 and row.readings == 0 and row.up_by_lead_k is None
    stored = ControllerState(margins=margins_of(row, config))
    phase = START + phase_s(house.id)
    due = [relearn_due(config, stored, 3, slot + 900 * k) for k in range(1, 97)]
    # Due from the house's own slot of the day on (until it is learned), not before.
    first = due.index(True)
    assert all(due[first:]) and ((slot + 900 * (first + 1)) - phase) % 86400 == 0
    assert relearn_due(config, stored, 4, slot + 900)  # a new version: at once
    price = np.full(96, np.nan)
    price[0] = 1.0
    inputs = horizon_inputs(config, stored, slot, price_per_kwh=price)
    assert inputs.peak_weight_per_kw == 0.4
    assert inputs.price_per_kwh[0] == 1.0 and np.isnan(inputs.price_per_kwh[1:]).all()
    assert np.allclose(inputs.backoff_k, row.by_lead_k) and inputs.backoff_up_k is None
    house.backoff_quantile = None
    off_config = house_config(house, SensorRules())
    off = horizon_inputs(off_config, ControllerState(), slot, price_per_kwh=np.full(96, np.nan))
    assert off.backoff_k is None and off.price_per_kwh is None
    assert prior(off_config, 3, slot) is None
    assert not relearn_due(off_config, stored, 3, slot)
    assert margins_of(row, off_config) is None


def test_a_fitted_version_keeps_the_replaced_versions_margin_while_it_learns_on_its_fit_days(
    client,
):
    from service.store.models import BackoffRow, ParameterSet

    client.post("/api/v1/houses", json={"id": "b2", "mode": "mpc"}).raise_for_status()
    history = example_series(7.0, seed=5, params=DRIFTED_HOUSE, start_s=START)
    client.post("/api/v1/houses/b2/samples", json={"samples": sample_rows(history)})
    assert client.get("/api/v1/houses/b2/backoff").json()["version"] == 1
    params = client.get("/api/v1/houses/b2/parameter-sets/1").json()["params"]
    keys = ("Ci", "Ce", "UAie", "UAea", "UAinf", "Ai", "Ae")
    client.post(
        "/api/v1/houses/b2/parameter-sets", json={k: params[k] for k in keys}
    ).raise_for_status()
    after = int(history.time_s[-1]) + 900
    # Version 2 as a re-identification makes it: fitted to the record up to now, over
    # version 1, whose stored margin is wider than anything the record shows.
    with client.app.state.sessions.begin() as db:
        version = db.query(ParameterSet).filter_by(house_id="b2", version=2).one()
        version.training_start_s, version.training_end_s = START, after
        parent = db.get(BackoffRow, ("b2", 1))
        parent.by_lead_k = [1.9] * 96
        parent.by_clock_k = [0.0] * 95 + [1.95]
    nxt = {"time": from_s(after).isoformat(), "t_in_c": float(history.t_in_c[-1]), "t_out_c": 1.0}
    client.post("/api/v1/houses/b2/samples", json={"samples": [nxt]}).raise_for_status()
    learned = client.get("/api/v1/houses/b2/backoff").json()
    assert learned["version"] == 2 and learned["source"] == "learned"
    # b = max(b_learned, b_predecessor), both margins.
    assert np.all(np.array(learned["by_lead_k"]) >= 1.9)
    assert learned["by_clock_k"][95] >= 1.95
    assert min(learned["by_clock_k"][:95]) < 1.0  # the clock margin is not the lead's
