"""A throw-away PostgreSQL cluster, for the tests and the fleet bench: Debian's binaries.

``initdb`` and ``pg_ctl`` build and start a cluster in a temporary folder,
listening on a free loopback port with its socket in that folder; each test
gets a database of its own, dropped afterwards. initdb refuses to run as
root, so under root the cluster belongs to the ``postgres`` user of the
package. For the tests ``fsync`` is off: they kill services, never the
machine, and a killed client loses nothing that the server acknowledged.
The bench's cluster is ``durable`` (the server's defaults: ``fsync``,
``synchronous_commit``), as a fleet's database runs.
"""

from __future__ import annotations

import glob
import itertools
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from service.ports import free_port

INSTALL = "apt-get install -y postgresql"


def find_bindir() -> Path | None:
    """The newest ``/usr/lib/postgresql/<version>/bin`` with initdb, or None."""
    found = sorted(
        glob.glob("/usr/lib/postgresql/*/bin/initdb"),
        key=lambda p: int(Path(p).parts[-3]) if Path(p).parts[-3].isdigit() else 0,
    )
    return Path(found[-1]).parent if found else None


class Cluster:
    """A running cluster; ``create_database()`` gives a URL to a new, empty database."""

    def __init__(self, bindir: Path, *, durable: bool = False):
        self.bindir = bindir
        self.root = Path(tempfile.mkdtemp(prefix="heatmpc-pg-"))
        self.data = self.root / "data"
        self.port = free_port()
        self.user = "heatmpc"
        self._as: list[str] = []
        if os.geteuid() == 0:
            shutil.chown(self.root, "postgres", "postgres")
            self._as = ["runuser", "-u", "postgres", "--"]
        self._names = itertools.count(1)
        self._run(
            "initdb",
            "-D",
            str(self.data),
            "-U",
            self.user,
            "-A",
            "trust",
            "-E",
            "UTF8",
            "--locale=C",
            "--no-sync",
        )
        settings = [
            "-c listen_addresses=127.0.0.1",
            f"-c port={self.port}",
            f"-c unix_socket_directories={self.root}",
            "-c max_connections=300",
        ]
        if not durable:
            settings += ["-c fsync=off", "-c synchronous_commit=off", "-c full_page_writes=off"]
        self._options = " ".join(settings)
        self.start()

    def start(self) -> None:
        """Start the server (again, after :meth:`halt`), and wait until it takes connections."""
        options = self._options
        self._run("pg_ctl", "-D", str(self.data), "-l", str(self.log), "-o", options, "-w", "start")

    def halt(self) -> None:
        """Stop the server, keeping the cluster: its sessions are ended, new ones refused."""
        self._run("pg_ctl", "-D", str(self.data), "-m", "fast", "-w", "stop")

    @property
    def log(self) -> Path:
        return self.root / "server.log"

    def _run(self, program: str, *args: str) -> None:
        done = subprocess.run(
            [*self._as, str(self.bindir / program), *args],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
        if done.returncode != 0:
            log = self.log.read_text() if self.log.exists() else ""
            raise RuntimeError(f"{program} failed: {done.stderr.strip()}\n{log}")

    def url(self, database: str) -> str:
        """The URL a user would give: ``postgresql://`` without a driver."""
        return f"postgresql://{self.user}@127.0.0.1:{self.port}/{database}"

    def _admin(self, sql: str) -> None:
        import psycopg

        with psycopg.connect(
            host="127.0.0.1", port=self.port, user=self.user, dbname="postgres", autocommit=True
        ) as connection:
            connection.execute(sql)  # type: ignore[arg-type,unused-ignore]

    def create_database(self) -> str:
        name = f"test_{os.getpid()}_{next(self._names)}"
        self._admin(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def drop_database(self, url: str) -> None:
        name = url.rsplit("/", 1)[1]
        self._admin(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    def stop(self) -> None:
        """Stop the server if it runs, and remove the cluster."""
        try:
            if (self.data / "postmaster.pid").exists():  # not halted
                self._run("pg_ctl", "-D", str(self.data), "-m", "immediate", "-w", "stop")
        finally:
            shutil.rmtree(self.root, ignore_errors=True)
