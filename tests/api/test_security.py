"""Who may do what: the write and read tokens, request size limits, nothing changed when refused."""

import json
import logging

import pytest

from tests.support.auth import READ_TOKEN, TOKEN, bearer
from tests.support.openapi import WRITES, concrete
from tests.support.rest import snapshot


def test_the_spec_has_the_writes_this_test_covers():
    assert len(WRITES) >= 8
    assert ("POST", "/api/v1/houses/{house_id}/samples") in WRITES


@pytest.mark.parametrize(("header", "status"), [(None, 401), ("Basic abc", 401), ("Bearer x", 403)])
def test_every_write_without_the_token_is_refused_and_changes_nothing(
    client, house, header, status
):
    before = snapshot(client)
    headers = {"Authorization": header or ""}
    for method, path in WRITES:
        response = client.request(method, concrete(path), json={}, headers=headers)
        assert response.status_code == status, (method, path, response.text)
    assert snapshot(client) == before


def test_a_token_differing_only_at_its_end_or_in_length_is_refused(client, house):
    path = f"/api/v1/houses/{house}/samples"
    for wrong in (TOKEN[:-1] + "X", TOKEN + "X", TOKEN[:-1], "", "é" * 8):
        response = client.post(
            path,
            json={"samples": []},
            headers={"Authorization": f"Bearer {wrong}".encode("latin-1")},
        )
        assert response.status_code in (401, 403), wrong


@pytest.fixture
def guarded(serve):
    return serve(api_token=TOKEN, read_token=READ_TOKEN, max_body_bytes=64 * 1024)


def test_with_a_read_token_reads_need_it_and_it_cannot_write(guarded):
    assert (
        guarded.post("/api/v1/houses", json={"id": "h1"}, headers=bearer(TOKEN)).status_code == 201
    )
    assert guarded.get("/api/v1/houses").status_code == 401
    assert guarded.get("/api/v1/houses", headers=bearer("guess")).status_code == 403
    assert guarded.get("/api/v1/houses", headers=bearer(READ_TOKEN)).status_code == 200
    assert guarded.get("/api/v1/houses/h1/steps", headers=bearer(TOKEN)).status_code == 200
    refused = guarded.patch(
        "/api/v1/houses/h1", json={"mode": "manual"}, headers=bearer(READ_TOKEN)
    )
    assert refused.status_code == 403
    house = guarded.get("/api/v1/houses/h1", headers=bearer(READ_TOKEN)).json()
    assert house["mode"] == "shadow"
    assert guarded.get("/health").status_code == 200  # liveness stays open, and says little


def rows(n: int) -> list[dict]:
    return [
        {"time": f"2025-11-01T{k // 4:02d}:{15 * (k % 4):02d}:00Z", "t_in_c": 20.0, "t_out_c": 1.0}
        for k in range(n)
    ]


def test_a_body_over_the_limit_is_refused_with_413_and_nothing_is_stored(guarded):
    guarded.post("/api/v1/houses", json={"id": "h1"}, headers=bearer(TOKEN))
    path = "/api/v1/houses/h1/samples"
    big = json.dumps({"samples": rows(96) * 20}).encode()
    assert len(big) > 64 * 1024
    response = guarded.post(
        path, content=big, headers={**bearer(TOKEN), "Content-Type": "application/json"}
    )
    assert response.status_code == 413
    assert "65536 bytes" in response.json()["detail"]

    def chunks():  # no Content-Length: the body arrives in pieces
        for k in range(0, len(big), 4096):
            yield big[k : k + 4096]

    chunked = guarded.post(
        path, content=chunks(), headers={**bearer(TOKEN), "Content-Type": "application/json"}
    )
    assert chunked.status_code == 413
    assert guarded.get(path, headers=bearer(TOKEN)).json() == []

    small = json.dumps({"samples": rows(8)}).encode()

    def small_chunks():
        yield small[:100]
        yield small[100:]

    accepted = guarded.post(
        path, content=small_chunks(), headers={**bearer(TOKEN), "Content-Type": "application/json"}
    )
    assert accepted.status_code == 200, accepted.text
    assert len(guarded.get(path, headers=bearer(TOKEN)).json()) == 8


def test_tokens_are_never_logged(guarded, caplog):
    caplog.set_level(logging.DEBUG)
    guarded.post("/api/v1/houses", json={"id": "h1"}, headers=bearer(TOKEN))
    guarded.get("/api/v1/houses", headers=bearer(READ_TOKEN))
    guarded.post("/api/v1/houses", json={"id": "h2"}, headers=bearer("wr0ng-t0ken"))
    assert caplog.records  # something was logged, and none of it a token
    for secret in (TOKEN, READ_TOKEN, "wr0ng-t0ken"):
        assert secret not in caplog.text
    assert TOKEN not in repr(guarded.app.state.settings)
