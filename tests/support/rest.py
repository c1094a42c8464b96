"""The service driven over REST: houses, sample rows, jobs, and everything a write can change."""

from typing import Any

from tests.support.waiting import wait_for

START = 1763856000  # 2025-11-23T00:00Z
JOB_TIMEOUT_S = 120.0  # a re-identification in the pool of a busy machine


def create_house(client: Any, house_id: str = "h1", **settings: Any) -> str:
    """A new house (``mode`` MPC unless said), by ``POST /api/v1/houses``."""
    r = client.post("/api/v1/houses", json={"id": house_id, "mode": "mpc", **settings})
    assert r.status_code == 201, r.text
    return house_id


def sample_rows(series: Any, *, with_gains: bool = True) -> list[dict[str, Any]]:
    """A series as the REST body's sample rows (without the gains column if asked)."""
    from service.demo import sample_rows as rows_of

    rows = rows_of(series)
    if not with_gains:
        for row in rows:
            del row["q_int_w"]
    return rows


def wait_job(client: Any, job_id: int, timeout: float = JOB_TIMEOUT_S) -> dict[str, Any]:
    """The job once it is done or failed."""

    def finished() -> dict[str, Any] | None:
        job: dict[str, Any] = client.get(f"/api/v1/jobs/{job_id}").json()
        return job if job["status"] in ("done", "failed") else None

    return wait_for(finished, timeout, what=f"job {job_id} to finish", interval_s=0.2)


def snapshot(client: Any, house: str = "h1") -> dict[str, Any]:
    """Everything a write could have changed, as read through the API."""
    base = f"/api/v1/houses/{house}"
    reads = ["", "/samples", "/forecasts", "/steps", "/comfort", "/overrides", "/parameter-sets"]
    state = {path: client.get(base + path).json() for path in reads}
    state["houses"] = client.get("/api/v1/houses").json()
    state["jobs"] = client.get(f"{base}/jobs").json()
    return state
