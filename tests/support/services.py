"""The service under test: in this process (a TestClient), or ``heatmpc serve`` as a process."""

import contextlib
import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx

from service.demo import free_port
from tests.support.cli import heatmpc_executable
from tests.support.waiting import wait_for

SERVE_TOKEN = "t0ken"
"""The write token of a ``heatmpc serve`` started by :class:`Service`."""
COMMAND_SECRET = "the secret of the service under test, 32+ characters"


@contextlib.contextmanager
def in_process(db_url: str, **settings: Any) -> Iterator[Any]:
    """The service in process (no bus, sim clock unless said) on ``db_url``: a TestClient."""
    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.settings import Settings

    options = {"zenoh_enabled": False, "clock": "sim", **settings}
    with TestClient(create_app(Settings(db_url=db_url, **options))) as client:
        yield client


class Service:
    """``heatmpc serve --clock sim --no-zenoh`` on ``db``; ``env`` adds ``HEATMPC_…`` settings."""

    def __init__(self, tmp_path: Path, db: str, name: str = "serve", env: dict | None = None):
        self.db = db
        self.port = free_port()
        self.log_path = tmp_path / f"{name}.log"
        self.log = open(self.log_path, "ab")  # noqa: SIM115 - kept across restarts
        self.process: subprocess.Popen[bytes] | None = None
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = env or {}

    def start(self) -> httpx.Client:
        env = {**os.environ, "HEATMPC_API_TOKEN": SERVE_TOKEN, **self.env}
        process = self.process = subprocess.Popen(
            [
                heatmpc_executable(),
                *("serve", "--clock", "sim", "--no-zenoh"),
                *("--db", self.db, "--port", str(self.port)),
            ],
            stdout=self.log,
            stderr=self.log,
            env=env,
        )
        # A sample's POST waits for its step; a fresh process's first builds its MPC.
        client = httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {SERVE_TOKEN}"}, timeout=30.0
        )

        def up() -> bool:
            assert process.poll() is None, self.log_path.read_text()
            return client.get("/health").status_code == 200

        wait_for(up, 30, what="the service to answer /health", ignoring=(httpx.TransportError,))
        return client

    def kill(self) -> None:
        assert self.process is not None
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(10)

    def stop(self) -> None:
        if self.process and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(10)
        self.log.close()
