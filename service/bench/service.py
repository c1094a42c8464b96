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
from service.demo import free_port, wait_healthy
from service.schemas import from_s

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


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def run_fleet(houses: int, slots: int) -> dict[str, Any]:
    """``houses`` houses in one service, all reporting at each slot over Zenoh.

    Each slot, every house publishes its reading on its own key at once; the
    slot is done when every house's command is back on Zenoh. Slot 0 is
    the cold one (each house's MPC is built then); the others are the
    steady state. Returns the commands received and the time of each slot
    (a slot short of a command ends the run), the per-house latency
    (reading out to command in) of the warm slots, and the service's RSS.
    """
    import zenoh

    with tempfile.TemporaryDirectory() as folder:
        zenoh_port = free_port()
        served = _Served(Path(folder), "sim", zenoh_port)
        try:
            ids = [f"house-{i:04d}" for i in range(houses)]
            for house in ids:
                served.client.post(
                    "/api/v1/houses", json={"id": house, "mode": "mpc"}
                ).raise_for_status()
            session = _zenoh_peer(zenoh_port)
            arrived: dict[str, float] = {}
            session.declare_subscriber(
                "heatmpc/*/command",
                lambda s: arrived.setdefault(str(s.key_expr).split("/")[1], time.perf_counter()),
            )
            block = zenoh.CongestionControl.BLOCK
            publishers = {
                h: session.declare_publisher(f"heatmpc/{h}/measurements", congestion_control=block)
                for h in ids
            }
            for h in ids:  # a day of forecast each, as a house would send it
                points = [
                    {"time": from_s(START + 900 * k).isoformat(), "t_out_c": 0.0, "ghi_wm2": 0.0}
                    for k in range(2 * 96)
                ]
                session.put(f"heatmpc/{h}/forecast", json.dumps({"house": h, "forecast": points}))
            time.sleep(2.0)
            slot_s: list[float] = []
            commands: list[int] = []
            latencies: list[float] = []
            rss_cold = 0.0
            for k in range(slots):
                arrived.clear()
                sent: dict[str, float] = {}
                started = time.perf_counter()
                for i, h in enumerate(ids):
                    row = _samples(k, 1)[0]
                    row["t_in_c"] = round(19.5 + (i % 20) * 0.1, 2)
                    sent[h] = time.perf_counter()
                    publishers[h].put(json.dumps({"house": h, "samples": [row]}))
                while len(arrived) < houses and time.perf_counter() - started < 600:
                    time.sleep(0.05)
                slot_s.append(max(arrived.values(), default=started) - started)
                commands.append(len(arrived))
                if k == 0:
                    rss_cold = _rss_mb(served.process.pid)
                else:
                    latencies += [arrived[h] - sent[h] for h in ids if h in arrived]
                if len(arrived) < houses:
                    break
            rss = _rss_mb(served.process.pid)
            session.close()
        finally:
            served.stop()
    ordered = sorted(latencies) or [float("nan")]
    return {
        "houses": houses,
        "slots": len(slot_s),
        "commands_per_slot": commands,
        "cold_slot_s": slot_s[0],
        "warm_slot_s": slot_s[1:],
        "latency_p50_s": ordered[len(ordered) // 2],
        "latency_p90_s": ordered[int(0.9 * (len(ordered) - 1))],
        "latency_p99_s": ordered[int(0.99 * (len(ordered) - 1))],
        "latency_max_s": ordered[-1],
        "rss_after_cold_mb": rss_cold,
        "rss_mb": rss,
    }


def bench_fleet(runs: int) -> Iterator[Record]:
    """1000 houses in one service: every step of a slot done, within 60 s (the aim)."""
    result = run_fleet(1000, 1 + max(runs, 2))
    warm = result.pop("warm_slot_s")
    yield record("fleet_1000_houses_slot", warm, cold_slot_s=result.pop("cold_slot_s"), **result)


BENCHES = {"ingest": bench_ingest, "step_latency": bench_step_latency, "fleet": bench_fleet}
