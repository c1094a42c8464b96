import time

import numpy as np
import pytest

from service.io.timeseries import parse_time
from service.schemas.common import from_s
from service.sim.rc_plant import example_series
from tests.support.rest import START, sample_rows, wait_job


def sample(k, **changes):
    row = {
        "time": from_s(START + 900 * k).isoformat(),
        "t_in_c": 20.5,
        "t_out_c": 2.0,
        "ghi_wm2": 0.0,
    }
    row.update(changes)
    return row


def test_a_house_defaults_to_the_papers(client, house):
    got = client.get(f"/api/v1/houses/{house}").json()
    assert got["time_zone"] == "Europe/Oslo"
    assert got["q_max_w"] == 3220.0
    assert got["strategy"] == "lti" and got["error_mode"] == "open_loop"
    assert got["error_window"] == 12 and got["error_threshold_k"] == 5.0
    assert got["active_version"] == 1
    comfort = client.get(f"/api/v1/houses/{house}/comfort").json()
    assert comfort["low_c"] == 20.0 and comfort["periods"][0]["start"] == "23:00"
    assert client.post("/api/v1/houses", json={"id": house}).status_code == 409
    assert client.get("/api/v1/houses/nowhere").status_code == 404


def test_bad_house_settings_name_the_field(client):
    r = client.post("/api/v1/houses", json={"id": "h2", "time_zone": "Mars/Olympus"})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "time_zone"]
    r = client.post("/api/v1/houses", json={"id": "Bad House!"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "id"]


def test_samples_are_idempotent_on_house_and_time(client, house):
    batch = {"samples": [sample(k) for k in range(4)]}
    for _ in range(2):
        r = client.post(f"/api/v1/houses/{house}/samples", json=batch)
        assert r.status_code == 200, r.text
        assert r.json()["stored"] == 4
    resent = {"samples": [sample(3, t_in_c=21.0)]}
    assert client.post(f"/api/v1/houses/{house}/samples", json=resent).status_code == 200
    stored = client.get(f"/api/v1/houses/{house}/samples").json()
    assert [s["t_in_c"] for s in stored] == [20.5, 20.5, 20.5, 21.0]


@pytest.mark.parametrize(
    ("bad", "field", "message"),
    [
        ({"t_out_c": "NaN"}, "t_out_c", "valid number"),  # text is no number, nor NaN
        ({"t_in_c": True}, "t_in_c", "valid number"),  # nor is a boolean
        ({"time": 1763856000}, "time", "RFC 3339"),  # nor a number a time
        ({"t_in_c": 85.0}, "t_in_c", "less than or equal to 60"),
        ({"ghi_wm2": -3.0}, "ghi_wm2", "greater than or equal to 0"),
        ({"time": "2025-11-23T00:07:00Z"}, "time", "15-min grid"),
        ({"time": "2025-11-23T00:15:00"}, "time", "timezone"),
        ({"time": "2025-11-23T00:15Z"}, "time", "RFC 3339"),  # ISO 8601, not RFC 3339
        ({"time": "20251123T001500Z"}, "time", "RFC 3339"),
        ({"q_heat_w": 1e9}, "q_heat_w", "less than or equal to"),
        ({"colour": "blue"}, "colour", "Extra inputs"),
    ],
)
def test_a_refused_batch_names_row_and_field_and_stores_nothing(client, house, bad, field, message):
    rows = [sample(0), sample(1), sample(2)]
    rows[1].update(bad)
    r = client.post(f"/api/v1/houses/{house}/samples", json={"samples": rows})
    assert r.status_code == 422
    error = r.json()["detail"][0]
    assert error["loc"] == ["body", "samples", 1, field]
    assert message in error["msg"]
    assert client.get(f"/api/v1/houses/{house}/samples").json() == []


def test_samples_for_an_unknown_house_are_refused(client):
    r = client.post("/api/v1/houses/ghost/samples", json={"samples": [sample(0)]})
    assert r.status_code == 404
    assert "ghost" in r.json()["detail"]


def test_writes_need_the_token_and_change_nothing_without_it(client, house):
    body = {"samples": [sample(0)]}
    anonymous = client.post(
        f"/api/v1/houses/{house}/samples", json=body, headers={"Authorization": ""}
    )
    assert anonymous.status_code == 401
    wrong = client.post(
        f"/api/v1/houses/{house}/samples", json=body, headers={"Authorization": "Bearer nope"}
    )
    assert wrong.status_code == 403
    assert client.get(f"/api/v1/houses/{house}/samples", headers={"Authorization": ""}).json() == []


def test_in_sim_clock_a_measured_sample_gets_a_control_step_and_a_plan(client, house):
    history = example_series(2.0, seed=3, start_s=START)
    rows = sample_rows(history, with_gains=False)
    assert client.post(f"/api/v1/houses/{house}/samples", json={"samples": rows}).status_code == 200
    steps = client.get(f"/api/v1/houses/{house}/steps").json()
    assert len(steps) == 1  # a batch of history steps its newest slot only
    assert steps[0]["slot"] == from_s(int(history.time_s[-1])).isoformat().replace("+00:00", "Z")
    assert steps[0]["status"] == "optimal"
    plan = client.get(f"/api/v1/houses/{house}/plan").json()
    assert len(plan["q_heat_w"]) == 96
    assert plan["fallbacks"] == ["forecast_persistence"]
    assert plan["parameter_version"] == 1
    # The next slot's sample gives the next step, from the carried state.
    nxt = sample(192, t_in_c=float(history.t_in_c[-1]), t_out_c=float(history.t_out_c[-1]))
    client.post(f"/api/v1/houses/{house}/samples", json={"samples": [nxt]})
    steps = client.get(f"/api/v1/houses/{house}/steps").json()
    assert len(steps) == 2
    assert abs(steps[1]["error_c"]) < 1.0


def test_the_horizon_and_the_training_days_are_the_houses_settings(client):
    new = {"id": "short", "horizon_slots": 48, "training_days": 3.0, "strategy": "full"}
    assert client.post("/api/v1/houses", json=new).status_code == 201
    history = example_series(2.0, seed=3, start_s=START)
    rows = sample_rows(history, with_gains=False)
    client.post("/api/v1/houses/short/samples", json={"samples": rows}).raise_for_status()
    plan = client.get("/api/v1/houses/short/plan").json()
    assert len(plan["q_heat_w"]) == len(plan["t_in_c"]) == 48
    job = client.post("/api/v1/houses/short/jobs", json={}).json()
    start, end = (parse_time(job[key]) for key in ("training_start", "training_end"))
    assert end - start == 3 * 86400
    refused = client.patch("/api/v1/houses/short", json={"training_days": 1.0})
    assert refused.status_code == 422 and "training_days" in refused.text


def test_comfort_and_overrides(client, house):
    comfort = {"low_c": 19.0, "high_c": 23.0, "periods": []}
    assert client.put(f"/api/v1/houses/{house}/comfort", json=comfort).status_code == 200
    assert client.get(f"/api/v1/houses/{house}/comfort").json() == comfort
    bad = {"low_c": 25.0, "high_c": 21.0, "periods": []}
    r = client.put(f"/api/v1/houses/{house}/comfort", json=bad)
    assert r.status_code == 422 and "above the upper" in r.json()["detail"][0]["msg"]
    override = {
        "start": "2025-12-24T12:00:00Z",
        "end": "2025-12-26T12:00:00Z",
        "low_c": 22,
        "high_c": 24,
    }
    r = client.post(f"/api/v1/houses/{house}/overrides", json=override)
    assert r.status_code == 201
    assert client.get(f"/api/v1/houses/{house}/overrides").json()[0]["low_c"] == 22.0


def test_parameter_sets_upload_roll_back_and_refuse_unphysical(client, house):
    audit = {"Ci": 2.0, "Ce": 20.0, "UAie": 0.4, "UAea": 0.06, "UAinf": 0.03, "Ai": 4.0, "Ae": 1.0}
    r = client.post(f"/api/v1/houses/{house}/parameter-sets", json=audit)
    assert r.status_code == 201
    assert r.json()["version"] == 2 and r.json()["active"]
    assert client.get(f"/api/v1/houses/{house}").json()["active_version"] == 2
    r = client.post(f"/api/v1/houses/{house}/parameter-sets", json={**audit, "UAea": -1})
    assert r.status_code == 422 and "UAea: must be positive" in r.json()["detail"][0]["msg"]
    r = client.post(f"/api/v1/houses/{house}/parameter-sets/1/activate")
    assert r.status_code == 200 and r.json()["active"]
    versions = client.get(f"/api/v1/houses/{house}/parameter-sets").json()
    assert [(v["version"], v["active"]) for v in versions] == [(1, True), (2, False)]
    assert client.post(f"/api/v1/houses/{house}/parameter-sets/9/activate").status_code == 404


def test_a_requested_job_runs_in_the_pool_and_leaves_a_version(client, house):
    data = example_series(7.0, seed=4, start_s=START)
    rows = sample_rows(data)
    client.post(f"/api/v1/houses/{house}/samples", json={"samples": rows})
    r = client.post(f"/api/v1/houses/{house}/jobs", json={"strategy": "partial"})
    assert r.status_code == 202
    job_id = r.json()["id"]
    assert client.post(f"/api/v1/houses/{house}/jobs", json={}).status_code == 409
    job = wait_job(client, job_id)
    assert job["status"] == "done", job
    assert job["result_version"] == 2
    version = client.get(f"/api/v1/houses/{house}/parameter-sets/2").json()
    assert version["trigger"] == "request"
    assert version["parent_version"] == 1
    assert version["status"] in ("accepted", "rejected")
    assert version["reason"].startswith(version["status"][:6])
    assert np.isfinite(version["fit"]["rmse_one_step_c"])


def test_health(client, house):
    health = client.get("/health").json()
    assert health == {
        "status": "ok",
        "database": True,
        "zenoh": None,
        "mqtt": None,
        "clock": "sim",
        "houses": 1,
        "jobs_queued": 0,
        "alarms": [],
        "dropped": {},
    }


def test_a_fit_that_predicts_worse_becomes_a_rejected_version(client, house):
    # Seeded: on this week the re-fit beats the true parameters on the days it
    # saw and loses on the held-out day by more than the tolerance.
    data = example_series(7.0, seed=7, start_s=START)
    rows = sample_rows(data)
    client.post(f"/api/v1/houses/{house}/samples", json={"samples": rows})
    job = client.post(f"/api/v1/houses/{house}/jobs", json={"strategy": "full"}).json()
    assert wait_job(client, job["id"])["result_version"] == 2
    version = client.get(f"/api/v1/houses/{house}/parameter-sets/2").json()
    assert version["status"] == "rejected"
    assert "worse on the held-out day" in version["reason"]
    assert not version["active"]
    assert client.get(f"/api/v1/houses/{house}").json()["active_version"] == 1
    r = client.post(f"/api/v1/houses/{house}/parameter-sets/2/activate")
    assert r.status_code == 409 and "rejected" in r.json()["detail"]


def test_a_later_report_of_the_applied_power_keeps_the_reading(client, house):
    client.post(f"/api/v1/houses/{house}/samples", json={"samples": [sample(0)]})
    later = {"time": sample(0)["time"], "t_out_c": 2.0, "q_heat_w": 1200.0}
    r = client.post(f"/api/v1/houses/{house}/samples", json={"samples": [later]})
    assert r.status_code == 200
    stored = client.get(f"/api/v1/houses/{house}/samples").json()
    assert stored[0]["t_in_c"] == 20.5 and stored[0]["q_heat_w"] == 1200.0


def test_plan_now_steps_a_house_just_registered_without_waiting_for_the_slot(tmp_path):
    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.settings import Settings
    from tests.support.auth import TOKEN

    settings = Settings(
        db_url=f"sqlite:///{tmp_path / 'h.db'}", zenoh_enabled=False, clock="wall", api_token=TOKEN
    )
    with TestClient(create_app(settings)) as client:
        client.headers["Authorization"] = f"Bearer {TOKEN}"
        assert client.post("/api/v1/houses", json={"id": "new"}).status_code == 201
        assert client.get("/api/v1/houses/new/plan").status_code == 404
        before_s = int(time.time()) // 900 * 900
        planned = client.post("/api/v1/houses/new/plan")
        after_s = int(time.time()) // 900 * 900
        assert planned.status_code == 200, planned.text
        plan = planned.json()
        # The slot now: the wall clock's when the request was made, or the next if it began
        # meanwhile (the service reads the clock itself).
        assert parse_time(plan["start"]) in (before_s, after_s)
        assert plan["status"] == "optimal" and len(plan["q_heat_w"]) == 96
        assert "no_measurement" in plan["fallbacks"]  # no reading yet: from the default state
        again = client.post("/api/v1/houses/new/plan").json()
        assert again == plan  # the slot is not stepped twice
        assert len(client.get("/api/v1/houses/new/steps").json()) == 1
        client.patch("/api/v1/houses/new", json={"mode": "manual"}).raise_for_status()
        refused = client.post("/api/v1/houses/new/plan")
        assert refused.status_code == 409 and "manual" in refused.text
        assert client.post("/api/v1/houses/nobody/plan").status_code == 404
