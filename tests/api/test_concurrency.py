"""Many clients at once on one house, against ``heatmpc serve`` as a process.

Threads hammer creation, uploads, activations and job requests: no answer
is a 5xx, each is one of those documented, a house is created once, the
versions are unique and consecutive, and a house never has two open jobs.
"""

import random
import threading
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

from service.demo import Chain
from service.io.params_json import params_to_dict
from service.sim.rc_plant import EXAMPLE_HOUSE

PARAMS = params_to_dict(EXAMPLE_HOUSE)
OPEN = ("queued", "running")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    chain = Chain(tmp_path_factory.mktemp("concurrency"))
    try:
        chain.start_service("--no-zenoh", bus=False).close()
        yield chain
    finally:
        chain.stop()
    assert " ERROR " not in chain.log("service").read_text()  # nothing failed inside


def client_of(served):
    return httpx.Client(
        base_url=f"http://127.0.0.1:{served.port}",
        headers={"Authorization": f"Bearer {served.token}"},
        timeout=120,
    )


def at_once(served, calls):
    """Run ``calls`` (each ``client -> response``) in threads released together."""
    barrier = threading.Barrier(len(calls))

    def run(call):
        with client_of(served) as client:
            barrier.wait()
            return call(client)

    with ThreadPoolExecutor(len(calls)) as pool:
        return list(pool.map(run, calls))


def statuses(responses):
    return sorted(r.status_code for r in responses)


def test_a_house_created_by_eight_clients_at_once_is_created_once(served):
    for house in ("race-1", "race-2", "race-3"):
        responses = at_once(
            served, [lambda c, h=house: c.post("/api/v1/houses", json={"id": h})] * 8
        )
        assert statuses(responses) == [201] + [409] * 7


def test_uploads_at_once_take_consecutive_versions(served):
    at_once(served, [lambda c: c.post("/api/v1/houses", json={"id": "uploads"})])
    upload = lambda c: c.post("/api/v1/houses/uploads/parameter-sets", json=PARAMS)  # noqa: E731
    responses = at_once(served, [upload] * 8)
    assert statuses(responses) == [201] * 8
    assert sorted(r.json()["version"] for r in responses) == list(range(2, 10))


def test_job_requests_at_once_open_one_job(served):
    at_once(served, [lambda c: c.post("/api/v1/houses", json={"id": "jobs"})])
    request = lambda c: c.post("/api/v1/houses/jobs/jobs", json={})  # noqa: E731
    assert statuses(at_once(served, [request] * 6)) == [202] + [409] * 5


def test_a_mix_of_everything_at_once_on_one_house_keeps_the_rules(served):
    house = "mixed"
    base = f"/api/v1/houses/{house}"
    rng = random.Random(12)
    calls, documented = [], {"create": {409}, "upload": {201}, "activate": {200}, "job": {202, 409}}
    for _ in range(48):
        kind = rng.choice(sorted(documented))
        if kind == "create":
            call = lambda c: c.post("/api/v1/houses", json={"id": house})  # noqa: E731
        elif kind == "upload":
            active = rng.random() < 0.5
            call = lambda c, a=active: c.post(  # noqa: E731
                f"{base}/parameter-sets", params={"activate": a}, json=PARAMS
            )
        elif kind == "activate":
            call = lambda c: c.post(f"{base}/parameter-sets/1/activate")  # noqa: E731
        else:
            call = lambda c: c.post(f"{base}/jobs", json={"strategy": "full"})  # noqa: E731
        calls.append((kind, call))
    at_once(served, [lambda c: c.post("/api/v1/houses", json={"id": house})])
    open_seen: list[int] = []
    done = threading.Event()

    def watch() -> None:  # the open jobs as a reader sees them meanwhile
        with client_of(served) as client:
            while not done.is_set():
                jobs = client.get(f"{base}/jobs").json()
                open_seen.append(sum(job["status"] in OPEN for job in jobs))

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        for _ in range(3):  # rounds, so that jobs finish (fail: no data) and new ones open
            responses = at_once(served, [call for _, call in calls])
            for (kind, _), response in zip(calls, responses, strict=True):
                assert response.status_code < 500, (kind, response.text)
                assert response.status_code in documented[kind], (kind, response.text)
    finally:
        done.set()
        watcher.join()
    assert open_seen and max(open_seen) <= 1
    with client_of(served) as client:
        uploads = 3 * sum(kind == "upload" for kind, _ in calls)
        versions = [row["version"] for row in client.get(f"{base}/parameter-sets").json()]
        assert versions == list(range(1, 2 + uploads))
        jobs = client.get(f"{base}/jobs").json()
    assert sum(job["status"] in OPEN for job in jobs) <= 1
    assert jobs
