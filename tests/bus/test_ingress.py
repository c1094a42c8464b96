"""Bus messages that arrive while the database is away: kept, then stored, or counted."""

import json

import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families
from sqlalchemy.exc import OperationalError, PendingRollbackError

from service.api.app import create_app
from service.bus import ingress
from service.demo import free_port
from service.schemas.common import from_s
from service.settings import Settings
from tests.support.rest import create_house
from tests.support.services import COMMAND_SECRET
from tests.support.waiting import wait_for
from tests.support.zenoh_sessions import peer, wait_for_subscribers

START = 1763856000
UNSTORED = "measurements unstored, database unavailable"


def measurement(k: int) -> str:
    row = {"time": from_s(START + 900 * k).isoformat(), "t_in_c": 20.0 + 0.1 * k, "t_out_c": 1.0}
    return json.dumps({"house": "h1", "samples": [row]})


def dropped_in_metrics(client, reason: str) -> float:
    for family in text_string_to_metric_families(client.get("/metrics").text):
        if family.name == "heatmpc_payloads_dropped":
            return sum(s.value for s in family.samples if s.labels.get("reason") == reason)
    return 0.0


def test_a_transaction_whose_connection_ended_is_the_database_s_absence_not_the_batch_s():
    # What a batch meets when pg_ctl stop ends its connection between the upsert and the
    # commit: kept for when the database is back, not dropped as unstorable.
    assert ingress.database_away(PendingRollbackError("Can't reconnect until rolled back"))
    refused = OperationalError("SELECT 1", {}, Exception("connection refused"))
    assert "connection refused" in (ingress.database_away(refused) or "")
    assert ingress.database_away(ValueError("a bug")) is None


@pytest.mark.slow
def test_measurements_while_postgresql_is_down_are_stored_when_it_returns_or_counted(
    own_pg_cluster, monkeypatch
):
    monkeypatch.setattr(ingress, "KEPT_MAX", 2)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = Settings(
        db_url=own_pg_cluster.create_database(),
        clock="sim",
        zenoh_listen=[endpoint],
        command_secret=COMMAND_SECRET,
    )
    app = create_app(settings)
    with TestClient(app) as client:
        create_house(client, "h1")
        session = peer(endpoint)
        try:
            wait_for_subscribers(session, "heatmpc/h1/measurements")
            before = dropped_in_metrics(client, UNSTORED)
            own_pg_cluster.halt()
            for k in range(3):  # one more than is kept: the oldest is dropped, counted
                session.put("heatmpc/h1/measurements", measurement(k))
            wait_for(
                lambda: app.state.ingress.dropped[UNSTORED] == 1,
                30,
                what="the oldest measurement dropped as the database stays away",
            )
            assert dropped_in_metrics(client, UNSTORED) - before == 1
            own_pg_cluster.start()

            def stored() -> list[str]:
                answer = client.get("/api/v1/houses/h1/samples")
                return [s["time"][:19] for s in answer.json()] if answer.status_code == 200 else []

            times = wait_for(lambda: len(stored()) == 2 and stored(), 30, what="two samples")
            assert times == ["2025-11-23T00:15:00", "2025-11-23T00:30:00"]
            assert app.state.ingress.dropped[UNSTORED] == 1
            assert app.state.ingress.kept == 0
        finally:
            session.close()
