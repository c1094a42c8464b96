"""The job pool's worker processes die with ``heatmpc serve``, even of a SIGKILL."""

import os
import signal
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from service.demo import free_port, sample_rows
from service.sim.rc_plant import example_series
from tests.support.cli import heatmpc_executable

TOKEN = "t0ken"
PROC = Path("/proc")

pytestmark = pytest.mark.skipif(not PROC.is_dir(), reason="reads the process table in /proc")


def _stat(pid: int) -> tuple[int, str, int] | None:
    """A process's parent, state and start time (clock ticks since boot); ``None`` if gone."""
    try:
        text = (PROC / str(pid) / "stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = text[text.rindex(")") + 2 :].split()  # the name may hold spaces and parentheses
    return int(fields[1]), fields[0], int(fields[19])


def descendants(pid: int) -> dict[int, int]:
    """Every process below ``pid``, each with its start time (to tell it from a reused pid)."""
    children: dict[int, list[int]] = {}
    started: dict[int, int] = {}
    for entry in PROC.iterdir():
        if entry.name.isdigit() and (stat := _stat(int(entry.name))) is not None:
            children.setdefault(stat[0], []).append(int(entry.name))
            started[int(entry.name)] = stat[2]
    found: dict[int, int] = {}
    below = list(children.get(pid, []))
    while below:
        child = below.pop()
        found[child] = started[child]
        below += children.get(child, [])
    return found


def still_running(processes: dict[int, int]) -> list[int]:
    """Those of ``processes`` still running: same pid and start time, not a zombie."""
    running = []
    for pid, start in processes.items():
        stat = _stat(pid)
        if stat is not None and stat[2] == start and stat[1] != "Z":
            running.append(pid)
    return running


def command_line(pid: int) -> str:
    try:
        return (PROC / str(pid) / "cmdline").read_bytes().replace(b"\0", b" ").decode()
    except (FileNotFoundError, ProcessLookupError):
        return ""


def wait_for(condition, what: str, timeout_s: float = 60.0):
    """Poll ``condition`` until it gives something true; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        assert time.monotonic() < deadline, what
        time.sleep(0.1)
    return value


@pytest.mark.slow  # a service as a process, its pool's worker started by a job
def test_a_sigkilled_service_leaves_no_worker_behind(tmp_path):
    port = free_port()
    log = tmp_path / "serve.log"
    with log.open("ab") as out:
        service = subprocess.Popen(
            [
                heatmpc_executable(),
                "serve",
                "--clock",
                "sim",
                "--no-zenoh",
                "--db",
                f"sqlite:///{tmp_path / 'heatmpc.db'}",
                "--port",
                str(port),
            ],
            stdout=out,
            stderr=out,
            env={**os.environ, "HEATMPC_API_TOKEN": TOKEN},
        )
    client = httpx.Client(
        base_url=f"http://127.0.0.1:{port}",
        headers={"Authorization": f"Bearer {TOKEN}"},
        timeout=30.0,
    )
    processes: dict[int, int] = {}
    try:

        def up() -> bool:
            assert service.poll() is None, log.read_text()
            try:
                return client.get("/health").status_code == 200
            except httpx.TransportError:
                return False

        wait_for(up, "the service did not come up")
        assert client.post("/api/v1/houses", json={"id": "h1"}).status_code == 201
        rows = sample_rows(example_series(days=8))
        assert client.post("/api/v1/houses/h1/samples", json={"samples": rows}).status_code == 200
        job = client.post("/api/v1/houses/h1/jobs", json={"strategy": "partial"})
        assert job.status_code == 202

        def a_worker() -> dict[int, int]:
            below = descendants(service.pid)
            workers = [pid for pid in below if "spawn_main" in command_line(pid)]
            return below if workers else {}

        processes = wait_for(a_worker, "the job started no worker process")
        service.send_signal(signal.SIGKILL)
        service.wait(10)
        wait_for(
            lambda: not still_running(processes),
            f"left behind: {[command_line(pid) for pid in still_running(processes)]}",
        )
    finally:
        client.close()
        if service.poll() is None:
            service.kill()
            service.wait(10)
        for pid in still_running(processes):  # only those this test saw start
            os.kill(pid, signal.SIGKILL)
