"""Never a 5xx for what a client sends: each class the black-box run found, over HTTP.

Each test sends what the attacker or the careless client sent, and checks
both the answer (a 4xx naming the field) and that nothing was stored.
"""

import json

import pytest

from service.io.params_json import params_to_dict
from service.sim.rc_plant import EXAMPLE_HOUSE
from service.store.db import make_engine
from service.store.models import ParameterSet
from tests.support.auth import READ_TOKEN, TOKEN, bearer
from tests.support.openapi import SPEC, concrete
from tests.support.rest import snapshot

PARAMS = params_to_dict(EXAMPLE_HOUSE)
NON_FINITE = ["NaN", "Infinity", "-Infinity", "1e400", "-1e400"]
SAMPLE = '{"time": "2025-11-01T00:00:00Z", "t_in_c": N, "t_out_c": 1.0}'
BODIES = {  # N: where the number goes
    "/api/v1/houses": '{"id": "h2", "q_max_w": N}',
    "/api/v1/houses/h1": '{"latitude_deg": N}',
    "/api/v1/houses/h1/samples": '{"samples": [' + SAMPLE + "]}",
    "/api/v1/houses/h1/forecasts": (
        '{"forecast": [{"time": "2025-11-01T00:00:00Z", "t_out_c": N}]}'
    ),
    "/api/v1/houses/h1/comfort": '{"low_c": N, "high_c": 24.0, "periods": []}',
    "/api/v1/houses/h1/overrides": (
        '{"start": "2025-11-01T00:00:00Z", "end": "2025-11-02T00:00:00Z", '
        '"low_c": N, "high_c": 24.0}'
    ),
    "/api/v1/houses/h1/parameter-sets": json.dumps({**PARAMS, "Ci": "N"}).replace('"N"', "N"),
}
METHOD = {"/api/v1/houses/h1": "PATCH", "/api/v1/houses/h1/comfort": "PUT"}


def send(client, path, text, method=None):
    return client.request(
        method or METHOD.get(path, "POST"),
        path,
        content=text.encode(),
        headers={"Content-Type": "application/json"},
    )


@pytest.mark.parametrize("number", NON_FINITE)
def test_a_non_finite_number_anywhere_gets_422_naming_the_field(client, house, number):
    before = snapshot(client)
    for path, template in BODIES.items():
        response = send(client, path, template.replace("N", number))
        assert response.status_code == 422, (path, response.text)
        assert response.json()["detail"], path
    # Deep in a sample list, far from the top, too.
    rows = [SAMPLE.replace("N", "20.0")] * 3 + [SAMPLE.replace("N", number)]
    response = send(client, "/api/v1/houses/h1/samples", '{"samples": [' + ",".join(rows) + "]}")
    assert response.status_code == 422
    assert snapshot(client) == before


def test_the_same_bodies_with_a_finite_number_are_taken(client, house):
    for path, template in BODIES.items():
        number = str(PARAMS["Ci"]) if path.endswith("parameter-sets") else "21.0"
        response = send(client, path, template.replace("N", number))
        assert response.status_code < 300, (path, response.text)


@pytest.mark.parametrize(
    "zone", ["Europe", "America", "Europe/", "A" * 300, "/etc/localtime", "../UTC", "", "UTC\x00"]
)
def test_a_time_zone_that_is_no_zone_is_refused(client, house, zone):
    before = snapshot(client)
    for method, path, body in [
        ("POST", "/api/v1/houses", {"id": "h2", "time_zone": zone}),
        ("PATCH", "/api/v1/houses/h1", {"time_zone": zone}),
    ]:
        response = client.request(method, path, json=body)
        assert response.status_code == 422, (zone, response.text)
        assert response.json()["detail"][0]["loc"] == ["body", "time_zone"]
    assert snapshot(client) == before


def nested(levels):
    document: object = 1
    for _ in range(levels):
        document = {"x": document}
    return document


@pytest.mark.parametrize("levels", [9, 300, 900])
def test_a_deeply_nested_parameter_set_is_refused_whole_and_nothing_activated(
    client, house, levels
):
    before = snapshot(client)
    response = client.post(
        "/api/v1/houses/h1/parameter-sets", json={**PARAMS, "notes": nested(levels)}
    )
    assert response.status_code == 422, response.text
    assert response.json()["detail"][0]["loc"][:2] == ["body", "notes"]
    assert snapshot(client) == before
    assert client.get("/api/v1/houses/h1").json()["active_version"] == 1
    text = '{"Ci": 3, "notes": ' + "[" * 100_000 + "]" * 100_000 + "}"
    assert send(client, "/api/v1/houses/h1/parameter-sets", text).status_code in (400, 422)


def test_a_set_stored_nested_before_the_bounds_held_stays_readable(client, house):
    engine = make_engine(client.app.state.settings.db_url)
    with engine.begin() as connection:  # as an earlier release let it in
        connection.execute(
            ParameterSet.__table__.insert().values(
                house_id="h1",
                version=2,
                params={**PARAMS, "notes": nested(400)},
                status="accepted",
                trigger="upload",
                reason="uploaded",
                created_s=0,
            )
        )
    engine.dispose()
    listed = client.get("/api/v1/houses/h1/parameter-sets")
    assert listed.status_code == 200
    notes = listed.json()[1]["params"]["notes"]
    assert notes.startswith("(not shown: nested deeper than")
    assert client.get("/api/v1/houses/h1/parameter-sets/2").status_code == 200
    assert client.post("/api/v1/houses/h1/parameter-sets/2/activate").status_code == 200


def test_every_405_names_the_methods_of_its_path(client, house):
    methods = {"get", "post", "put", "patch", "delete"}
    for path, operations in SPEC["paths"].items():
        for method in sorted(methods - set(operations)):
            response = client.request(method.upper(), concrete(path))
            assert response.status_code == 405, (method, path)
            allowed = {m.strip() for m in response.headers["Allow"].split(",")}
            assert {m.upper() for m in operations} <= allowed, (method, path, allowed)


@pytest.mark.parametrize("scheme", ["bearer", "BEARER", "Bearer", "bEaReR"])
def test_the_bearer_scheme_is_matched_in_any_case(client, house, scheme):
    headers = {"Authorization": f"{scheme} {TOKEN}"}
    response = client.patch("/api/v1/houses/h1", json={"mode": "manual"}, headers=headers)
    assert response.status_code == 200


@pytest.fixture
def guarded(serve):
    test_client = serve(api_token=TOKEN, read_token=READ_TOKEN)
    response = test_client.post("/api/v1/houses", json={"id": "h1"}, headers=bearer(TOKEN))
    assert response.status_code == 201
    return test_client


def test_with_a_read_token_health_tells_anonymous_callers_only_that_it_lives(guarded):
    for headers in ({}, bearer("guess"), {"Authorization": "Basic abc"}):
        response = guarded.get("/health", headers=headers)
        assert response.status_code == 200
        assert response.json() == {"status": "ok"}
    for token in (READ_TOKEN, TOKEN):
        detail = guarded.get("/health", headers={"Authorization": f"bearer {token}"}).json()
        assert detail["houses"] == 1 and detail["alarms"] == []


@pytest.mark.parametrize(
    ("period", "field"),
    [
        ({"start": "-0:30"}, "start"),
        ({"start": "\u0667:\u0660\u0660"}, "start"),  # Arabic-Indic digits
        ({"end": "7:00"}, "end"),
        ({"end": "07:00:00"}, "end"),
        ({"start": "25:00"}, "comfort"),
        ({"days": [1, 1, 1]}, "days"),
        ({"days": []}, "days"),
    ],
)
def test_comfort_times_are_hh_mm_in_ascii_digits_and_days_distinct(client, house, period, field):
    before = client.get("/api/v1/houses/h1/comfort").json()
    body = {
        "periods": [{"start": "23:00", "end": "07:00", "low_c": 16.0, "high_c": 24.0, **period}]
    }
    response = client.put("/api/v1/houses/h1/comfort", json=body)
    assert response.status_code == 422, response.text
    assert field in json.dumps(response.json()["detail"])
    assert client.get("/api/v1/houses/h1/comfort").json() == before


def test_an_override_can_be_deleted(client, house):
    body = {
        "start": "2025-11-01T00:00:00Z",
        "end": "2025-11-02T00:00:00Z",
        "low_c": 18.0,
        "high_c": 22.0,
    }
    kept = client.post("/api/v1/houses/h1/overrides", json=body).json()
    gone = client.post("/api/v1/houses/h1/overrides", json=body).json()
    assert client.delete(f"/api/v1/houses/h1/overrides/{gone['id']}").status_code == 204
    assert client.get("/api/v1/houses/h1/overrides").json() == [kept]
    assert client.delete(f"/api/v1/houses/h1/overrides/{gone['id']}").status_code == 404
    assert client.delete(f"/api/v1/houses/h9/overrides/{kept['id']}").status_code == 404


def test_a_new_house_starts_in_shadow_until_its_own_model_or_the_operators_word(client):
    created = client.post("/api/v1/houses", json={"id": "h2"}).json()
    assert (created["mode"], created["shadow_until_identified"]) == ("shadow", True)
    status = client.get("/api/v1/houses/h2/status").json()
    assert status["mode"] == "shadow" and "own model" in status["mode_reason"]
    explicit = client.post("/api/v1/houses", json={"id": "h3", "mode": "mpc"}).json()
    assert (explicit["mode"], explicit["shadow_until_identified"]) == ("mpc", False)
    # An upload is not an identification of the house's own data: it still waits.
    assert client.post("/api/v1/houses/h2/parameter-sets", json=PARAMS).status_code == 201
    assert client.get("/api/v1/houses/h2").json()["mode"] == "shadow"
    switched = client.patch("/api/v1/houses/h2", json={"mode": "mpc"}).json()
    assert (switched["mode"], switched["shadow_until_identified"]) == ("mpc", False)
    assert client.get("/api/v1/houses/h2/status").json()["mode_reason"] is None
