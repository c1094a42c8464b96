"""The demo's own MQTT broker: Debian's Mosquitto on loopback, with a login of its own.

One listener on 127.0.0.1, anonymous clients refused, one user (written with
``mosquitto_passwd``), no persistence: a broker for one run, its files in its folder.
"""

from __future__ import annotations

import contextlib
import getpass
import secrets
import shutil
import socket
import subprocess
import time
from pathlib import Path

from service.ports import free_port

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
MOSQUITTO_PASSWD = shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd"


class Mosquitto:
    """A Mosquitto process on ``127.0.0.1:port`` whose files live in ``workdir``."""

    def __init__(self, workdir: Path, username: str = "heatmpc"):
        self.workdir = workdir
        self.port = free_port()
        self.username = username
        self.password = secrets.token_hex(12)
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 15.0) -> None:
        if not Path(MOSQUITTO).exists():
            raise RuntimeError(
                "no MQTT broker: install Debian's mosquitto (apt-get install mosquitto)"
            )
        self.workdir.mkdir(parents=True, exist_ok=True)
        passwords = self.workdir / "passwd"
        passwords.write_text("")
        subprocess.run(
            [MOSQUITTO_PASSWD, "-b", str(passwords), self.username, self.password],
            check=True,
            capture_output=True,
        )
        config = self.workdir / "mosquitto.conf"
        config.write_text(
            "\n".join(
                [
                    f"user {getpass.getuser()}",  # as root it would switch to a user of its own
                    "allow_anonymous false",
                    f"password_file {passwords}",
                    "persistence false",
                    "max_queued_messages 100000",
                    f"log_dest file {self.workdir / 'mosquitto.log'}",
                    f"listener {self.port} 127.0.0.1",
                    "",
                ]
            )
        )
        self.process = subprocess.Popen(
            [MOSQUITTO, "-c", str(config)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"mosquitto exited: see {self.workdir / 'mosquitto.log'}")
            with (
                contextlib.suppress(OSError),
                socket.create_connection(("127.0.0.1", self.port), 0.5),
            ):
                return
            time.sleep(0.05)
        raise RuntimeError(f"mosquitto did not listen on {self.port} within {timeout_s} s")

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)
