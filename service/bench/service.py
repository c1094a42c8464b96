"""Benchmarks of the running service: ingestion rates and control-step latency.

Each starts ``heatmpc serve`` as its own process on loopback, in a
temporary folder, as a user would run it, and talks to it over HTTP and
Zenoh from this process.
"""

from __future__ import annotations

import json
import os
import queue
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from service.bench import Record, record
from service.demo import wait_healthy
from service.ports import free_port
from service.schemas.common import from_s

START = 1761955200


class _Served:
    def __init__(self, folder: Path, clock: str, zenoh_port: int | None):
        self.port = free_port()
        args = [
            str(Path(sys.executable).parent / "heatmpc"),
            "serve",
            "--clock",
            clock,
            "--db",
            f"sqlite:///{folder / 'bench.db'}",
            "--port",
            str(self.port),
        ]
        args += ["--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}"] if zenoh_port else ["--no-zenoh"]
        self.log = open(folder / "serve.log", "wb")  # noqa: SIM115 - closed in stop()
        self.process = subprocess.Popen(
            args, stdout=self.log, stderr=self.log, env=dict(os.environ)
        )
        self.client = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=60)
        wait_healthy(self.client)

    def stop(self) -> None:
        self.process.terminate()
        self.process.wait(20)
        self.log.close()


def _samples(first: int, count: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng(first)
    return [
        {
            "time": from_s(START + 900 * (first + j)).isoformat(),
            "t_in_c": round(20.0 + rng.normal(0, 0.5), 3),
            "t_out_c": round(rng.normal(0, 3), 2),
            "ghi_wm2": 0.0,
            "q_heat_w": 500.0,
        }
        for j in range(count)
    ]


def _zenoh_peer(port: int) -> Any:
    import zenoh

    from service.bus.zenoh_bus import make_config

    return zenoh.open(make_config("peer", connect=[f"tcp/127.0.0.1:{port}"]))


def bench_ingest(runs: int) -> Iterator[Record]:
    """Samples per second into SQLite, over REST batches and over Zenoh (wall clock, no steps)."""
    batch, batches = 1000, 10 * max(runs, 1)
    with tempfile.TemporaryDirectory() as folder:
        zenoh_port = free_port()
        served = _Served(Path(folder), "wall", zenoh_port)
        try:
            client = served.client
            client.post("/api/v1/houses", json={"id": "rest"})
            client.post("/api/v1/houses", json={"id": "bus"})
            bodies = [{"samples": _samples(i * batch, batch)} for i in range(batches)]
            seconds = []
            for body in bodies:
                started = time.perf_counter()
                response = client.post("/api/v1/houses/rest/samples", json=body)
                seconds.append(time.perf_counter() - started)
                response.raise_for_status()
            total = sum(seconds)
            yield record(
                "ingest_rest_batch",
                seconds,
                samples=batch * batches,
                batch=batch,
                samples_per_s=batch * batches / total,
            )
            session = _zenoh_peer(zenoh_port)
            time.sleep(0.5)
            per_message = 100
            messages = [
                json.dumps({"house": "bus", "samples": _samples(i * per_message, per_message)})
                for i in range(batch * batches // per_message)
            ]
            expected = per_message * len(messages)
            started = time.perf_counter()
            import zenoh

            # A house's publisher blocks rather than drops under congestion: no sample lost.
            publisher = session.declare_publisher(
                "heatmpc/bus/measurements", congestion_control=zenoh.CongestionControl.BLOCK
            )
            for payload in messages:
                publisher.put(payload)
            last = _samples((len(messages) - 1) * per_message, per_message)[-1]["time"]
            while time.perf_counter() - started < 120:
                if client.get("/api/v1/houses/bus/samples", params={"start": last}).json():
                    break
                time.sleep(0.01)
            elapsed = time.perf_counter() - started
            stored = len(client.get("/api/v1/houses/bus/samples").json())
            session.close()
            yield record(
                "ingest_zenoh",
                [elapsed],
                samples=stored,
                sent=expected,
                per_message=per_message,
                samples_per_s=stored / elapsed,
            )
        finally:
            served.stop()


def bench_step_latency(runs: int) -> Iterator[Record]:
    """A control step seen from outside: measurement on Zenoh in, command on Zenoh out."""
    with tempfile.TemporaryDirectory() as folder:
        zenoh_port = free_port()
        served = _Served(Path(folder), "sim", zenoh_port)
        try:
            served.client.post("/api/v1/houses", json={"id": "h1", "mode": "mpc"})
            session = _zenoh_peer(zenoh_port)
            commands: queue.Queue[bytes] = queue.Queue()
            session.declare_subscriber(
                "heatmpc/h1/command", lambda s: commands.put(s.payload.to_bytes())
            )
            time.sleep(0.5)
            latencies = []
            for k in range(60 * max(runs, 1) + 5):
                payload = json.dumps({"house": "h1", "samples": _samples(k, 1)})
                started = time.perf_counter()
                session.put("heatmpc/h1/measurements", payload)
                commands.get(timeout=30)
                if k >= 5:  # the first steps build the MPC and warm caches
                    latencies.append(time.perf_counter() - started)
            session.close()
            ordered = sorted(latencies)
            yield record(
                "control_step_zenoh_latency",
                latencies,
                p99_s=ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
                max_s=ordered[-1],
                mean_s=statistics.fmean(latencies),
            )
        finally:
            served.stop()


BENCHES = {"ingest": bench_ingest, "step_latency": bench_step_latency}
