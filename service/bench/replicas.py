"""What the benches that run replicas share: the processes, their database, the fleet's history.

``heatmpc bench fleet`` and ``heatmpc bench chaos`` start replicas of
``heatmpc serve`` (sim clock) as real processes on one database, register
the houses over REST and write each a week of history and a forecast
straight into the database (what a migration of an existing fleet would
load; REST would take longer than the run).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from sqlalchemy import Engine, insert

from service.ports import free_port
from service.store.cluster import Cluster
from service.store.models import ForecastPoint, Sample

START_S = 1764547200  # 2025-12-01T00:00Z: a winter's day
HISTORY_DAYS = 7
INSERT_ROWS = 20000


class Replica:
    """``heatmpc serve --clock sim`` on ``db_url``; started again on the same ports by
    :meth:`restart`. Zenoh: a peer listening on a port of its own, or with ``connect`` a
    client of that router."""

    def __init__(
        self,
        folder: Path,
        index: int,
        db_url: str,
        *,
        lease_s: int,
        connect: str | None = None,
    ):
        self.port, self.zenoh_port = free_port(), free_port()
        zenoh = ["--zenoh-listen", f"tcp/127.0.0.1:{self.zenoh_port}"]
        if connect is not None:
            zenoh = ["--zenoh-mode", "client", "--zenoh-connect", connect]
        self.args = [
            str(Path(sys.executable).parent / "heatmpc"),
            *("serve", "--clock", "sim", "--db", db_url, "--port", str(self.port)),
            *zenoh,
        ]
        self.env = {**os.environ, "HEATMPC_STEP_LEASE_S": str(lease_s)}
        self.log_path = folder / f"serve-{index}.log"
        self.log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.process = self._start()
        self.client = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=60)

    def _start(self) -> subprocess.Popen[bytes]:
        return subprocess.Popen(self.args, stdout=self.log, stderr=self.log, env=self.env)

    @property
    def alive(self) -> bool:
        return self.process.poll() is None

    def kill(self) -> None:
        """SIGKILL, as a machine's failure or the OOM killer would end it."""
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(10)

    def restart(self) -> None:
        """A new process on the same ports (the old one gone)."""
        self.process = self._start()

    def cpu_s(self) -> float:
        """User and system time of the process so far (0 once it is gone)."""
        try:
            fields = Path(f"/proc/{self.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return 0.0
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def rss_mb(self) -> float | None:
        """Resident memory, ``None`` once the process is gone."""
        if self.alive:
            with contextlib.suppress(OSError):
                for line in Path(f"/proc/{self.process.pid}/status").read_text().splitlines():
                    if line.startswith("VmRSS:"):
                        return round(int(line.split()[1]) / 1024, 1)
        return None

    def stop(self) -> None:
        if self.alive:
            self.process.terminate()
            try:
                self.process.wait(30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(10)
        self.client.close()
        self.log.close()


@contextlib.contextmanager
def database(db: str, folder: Path) -> Iterator[tuple[str, Cluster | None]]:
    """The URL to run on (the one given, or a throw-away SQLite file or PostgreSQL cluster),
    and the cluster if the bench started it."""
    if db == "sqlite":
        yield f"sqlite:///{folder / 'fleet.db'}", None
    elif db == "postgresql":
        from service.store.cluster import INSTALL, find_bindir

        bindir = find_bindir()
        if bindir is None:
            raise RuntimeError(f"--db postgresql: PostgreSQL is not installed ({INSTALL})")
        cluster = Cluster(bindir, durable=True)
        try:
            yield cluster.create_database(), cluster
        finally:
            cluster.stop()
    else:
        yield db, None


def register(replicas: list[Replica], ids: list[str]) -> None:
    """Each house created over REST (``mode`` MPC), the replicas taking turns."""

    def one(i: int) -> None:
        client = replicas[i % len(replicas)].client
        client.post("/api/v1/houses", json={"id": ids[i], "mode": "mpc"}).raise_for_status()

    with ThreadPoolExecutor(4) as pool:
        list(pool.map(one, range(len(ids))))


def _insert(engine: Engine, model: Any, rows: list[dict[str, Any]]) -> None:
    with engine.begin() as connection:
        for i in range(0, len(rows), INSERT_ROWS):
            connection.execute(insert(model), rows[i : i + INSERT_ROWS])


def history(engine: Engine, ids: list[str], slots: int) -> None:
    """A week of samples and a forecast from the week's end over the run and its horizon."""
    rng = np.random.default_rng(13)
    first = START_S - HISTORY_DAYS * 86400
    times = np.arange(first, START_S, 900)
    t_out = -3.0 + 4.0 * np.sin(2 * np.pi * (times % 86400) / 86400)
    ahead = np.arange(START_S - 900, START_S + (slots + 97) * 900, 900)
    t_out_ahead = -3.0 + 4.0 * np.sin(2 * np.pi * (ahead % 86400) / 86400)
    for chunk in range(0, len(ids), 200):
        samples, forecast = [], []
        for house in ids[chunk : chunk + 200]:
            t_in = 20.5 + 0.3 * rng.standard_normal(len(times))
            samples += [
                {
                    "house_id": house,
                    "time_s": int(t),
                    "t_in_c": round(float(y), 2),
                    "t_out_c": round(float(a), 2),
                    "ghi_wm2": 0.0,
                    "q_heat_w": 1500.0,
                    "q_int_w": None,
                    "received_s": START_S,
                }
                for t, y, a in zip(times, t_in, t_out, strict=True)
            ]
            forecast += [
                {
                    "house_id": house,
                    "time_s": int(t),
                    "t_out_c": round(float(a), 2),
                    "ghi_wm2": 0.0,
                    "q_int_w": None,
                    "issued_s": START_S,
                }
                for t, a in zip(ahead, t_out_ahead, strict=True)
            ]
        _insert(engine, Sample, samples)
        _insert(engine, ForecastPoint, forecast)
