"""The service SIGKILLed again and again during a demo run in sim clock.

The demo's chain runs (router, service, gateway, the EnergyPlus house) while
the test kills the service at random moments and starts it again on the
same database. Beside the house, a REST client keeps writing samples for a
second house and asking for re-identifications; only what got a 2xx counts
as acknowledged. A Zenoh subscriber records every command published.

``HEATMPC_CRASH_KILLS`` sets the number of kills (CI: 3; docs/reliability.md: 12).
"""

import json
import os
import random
import sqlite3
import threading
import time

import httpx
import pytest
import zenoh

from service.bus.zenoh_bus import make_config
from service.control.jobs import JOB_LEASE_S
from service.demo import HOUSE, START, Chain, prepare_house
from service.io.timeseries import parse_time
from service.schemas.common import from_s
from service.sim.rc_plant import example_series
from tests.support.paths import OSLO_EPW
from tests.support.rest import sample_rows, wait_job
from tests.support.waiting import wait_for

pytestmark = pytest.mark.slow

KILLS = int(os.environ.get("HEATMPC_CRASH_KILLS", "3"))
PROBE = "probe"
PROBE_START = 1763856000


class Writer(threading.Thread):
    """Probe samples one request at a time, and jobs; it keeps what was acknowledged."""

    def __init__(self, url: str, token: str):
        super().__init__(daemon=True)
        self.client = httpx.Client(
            base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=5
        )
        self.acknowledged: list[int] = []
        self.jobs: list[int] = []
        self.stop = threading.Event()

    def run(self) -> None:
        k = 7 * 96  # after the probe's week of history
        while not self.stop.is_set():
            time_s = PROBE_START + 900 * k
            row = {
                "time": from_s(time_s).isoformat(),
                "t_in_c": 20.0 + 0.01 * (k % 40),
                "t_out_c": 1.0,
            }
            try:
                r = self.client.post(f"/api/v1/houses/{PROBE}/samples", json={"samples": [row]})
                if r.status_code != 200:
                    time.sleep(0.05)  # the client's pace of retries, not a wait for a state
                    continue
                self.acknowledged.append(time_s)
                k += 1
                if k % 10 == 0:
                    job = self.client.post(f"/api/v1/houses/{PROBE}/jobs", json={})
                    if job.status_code == 202:
                        self.jobs.append(job.json()["id"])
            except httpx.TransportError:
                time.sleep(0.05)  # the service is down: the sample was not acknowledged


def test_repeated_sigkills_lose_nothing_acknowledged_and_command_no_slot_twice(tmp_path):
    # On SQLite: PostgreSQL's replicas are killed while they ingest over REST and Zenoh by
    # tests/bench/test_chaos.py, its interrupted jobs by tests/api/test_restart.py.
    db_url = f"sqlite:///{tmp_path / 'heatmpc.db'}"
    rng = random.Random(7)
    chain = Chain(tmp_path, router=True, db_url=db_url)
    commands: list[str] = []
    try:
        chain.start_router()
        client = chain.start_service()
        prepare_house(client, HOUSE, OSLO_EPW, START)
        client.post("/api/v1/houses", json={"id": PROBE}).raise_for_status()
        history = sample_rows(example_series(7.0, seed=2, start_s=PROBE_START))
        client.post(f"/api/v1/houses/{PROBE}/samples", json={"samples": history}).raise_for_status()

        watcher = zenoh.open(make_config("client", connect=[chain.endpoint]))
        watcher.declare_subscriber(
            f"heatmpc/{HOUSE}/command",
            lambda s: commands.append(json.loads(s.payload.to_bytes())["slot"]),
        )
        chain.start_gateway(HOUSE, "--wait-s", "1", "--idle-exit-s", "120")
        chain.start_house(
            HOUSE,
            OSLO_EPW,
            START,
            2,
            "--slot-timeout-s",
            "5",
            "--stats",
            str(tmp_path / "house.json"),
        )
        writer = Writer(f"http://127.0.0.1:{chain.port}", chain.token)
        writer.start()
        for _ in range(KILLS):
            # Kills at random moments of the run (seeded), and a down time of random length:
            # the moments are what is under test, not a wait for something.
            time.sleep(rng.uniform(1.0, 4.0))
            chain.kill("service")
            time.sleep(rng.uniform(0.0, 1.0))
            client = chain.start_service()
        chain.wait_for(["house"], timeout_s=400)
        writer.stop.set()
        writer.join(10)
        newest = [
            s["slot"]
            for s in client.get(f"/api/v1/houses/{HOUSE}/steps", params={"limit": 10000}).json()
            if s["command_w"] is not None
        ][-1]
        wait_for(  # the house has ended: its last command reached the watcher as well
            lambda: parse_time(newest) in {parse_time(c) for c in commands},
            30,
            what=f"the command of {newest} heard",
        )

        # Every acknowledged sample is there.
        stored = client.get(f"/api/v1/houses/{PROBE}/samples", params={"limit": 100000}).json()
        times = {parse_time(s["time"]) for s in stored}
        assert writer.acknowledged and set(writer.acknowledged) <= times
        # Every acknowledged job ran to its end, interrupted or not (on PostgreSQL, a killed
        # service's job waits for its lease to end: another replica could be running it).
        for job in writer.jobs:
            wait_job(client, job, timeout=60 + JOB_LEASE_S)
        assert writer.jobs
        assert {client.get(f"/api/v1/jobs/{j}").json()["status"] for j in writer.jobs} == {"done"}
        # No slot commanded twice, and, once the service was back, every slot commanded.
        assert len(commands) == len(set(commands))
        runs = json.loads((tmp_path / "house.json").read_text())["timeline"]
        assert runs[-1][0] == "command" and runs[-1][1] >= 20
        missed = sum(count for source, count in runs if source != "command")
        assert missed <= KILLS * 8  # each outage costs a few slots, never the rest of the run
        steps = client.get(f"/api/v1/houses/{HOUSE}/steps", params={"limit": 10000}).json()
        # Each step with a command published it, but a step killed between its commit and
        # its publication (at most one per kill).
        published = {parse_time(c) for c in commands}
        unpublished = [
            s
            for s in steps
            if s["command_w"] is not None and parse_time(s["slot"]) not in published
        ]
        assert len(unpublished) <= KILLS + 1  # the history's step came before the watcher
        watcher.close()
    finally:
        chain.stop()
    database = sqlite3.connect(tmp_path / "heatmpc.db")
    assert database.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    restarts = chain.log("service").read_text().count("heatmpc serving")
    assert restarts == KILLS + 1
    summary = {
        "kills": KILLS,
        "acknowledged_samples": len(writer.acknowledged),
        "jobs": len(writer.jobs),
        "commands": len(commands),
        "slots_without_command": missed,
        "steps_not_published": len(unpublished),
    }
    print(json.dumps(summary))  # pytest -s shows it: the figures of docs/reliability.md
