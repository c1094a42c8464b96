"""PostgreSQL stopped under a running service: 503 with Retry-After, then answers again."""

import time

from prometheus_client.parser import text_string_to_metric_families

from service.api.errors import RETRY_AFTER_S
from service.schemas.common import from_s
from tests.support.auth import TOKEN

START = 1763856000


def refused_so_far(client) -> float:
    """``heatmpc_database_unavailable_total`` as ``/metrics`` shows it now."""
    for family in text_string_to_metric_families(client.get("/metrics").text):
        if family.name == "heatmpc_database_unavailable":
            return sum(s.value for s in family.samples if s.name.endswith("_total"))
    raise AssertionError("no heatmpc_database_unavailable counter in /metrics")


def test_requests_while_postgresql_is_down_get_503_and_the_service_answers_once_it_is_up(
    own_pg_cluster, serve
):
    client = serve(db_url=own_pg_cluster.create_database(), api_token=TOKEN)
    client.headers["Authorization"] = f"Bearer {TOKEN}"
    assert client.post("/api/v1/houses", json={"id": "h1"}).status_code == 201
    assert client.get("/health").json()["database"] is True
    before = refused_so_far(client)

    own_pg_cluster.halt()
    read = client.get("/api/v1/houses")
    sample = {"time": from_s(START).isoformat(), "t_in_c": 20.0, "t_out_c": 1.0}
    write = client.post("/api/v1/houses/h1/samples", json={"samples": [sample]})
    for answer in (read, write):
        assert answer.status_code == 503, answer.text
        assert answer.headers["Retry-After"] == str(RETRY_AFTER_S)
        assert answer.json()["detail"] == "the database is unavailable; try again later"
    health = client.get("/health")
    assert health.status_code == 200
    assert health.json()["status"] == "degraded"
    assert health.json()["database"] is False
    assert any(a.startswith("database unavailable: ") for a in health.json()["alarms"])
    assert refused_so_far(client) - before == 2

    own_pg_cluster.start()
    deadline = time.monotonic() + 30
    while (answer := client.get("/api/v1/houses")).status_code != 200:
        assert answer.status_code == 503, answer.text
        assert time.monotonic() < deadline, "the service did not answer again"
        time.sleep(0.1)
    assert [h["id"] for h in answer.json()] == ["h1"]
    assert client.post("/api/v1/houses/h1/samples", json={"samples": [sample]}).status_code == 200
    assert client.get("/health").json()["database"] is True
