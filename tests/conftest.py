import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from service.emulator.epw import bundled_epw

REPO = Path(__file__).resolve().parents[1]
OSLO_EPW = bundled_epw()


def heatmpc_executable() -> str:
    """The installed console script, as a user runs it."""
    beside = Path(sys.executable).parent / "heatmpc"
    found = str(beside) if beside.exists() else shutil.which("heatmpc")
    if found is None:
        pytest.fail("the heatmpc console script is not installed (pip install -e .[test])")
    return found


@pytest.fixture
def heatmpc():
    """Run ``heatmpc ARGS…`` as a subprocess; returns the completed process."""

    def run(*args: str, cwd: Path | None = None, timeout: float = 120.0):
        return subprocess.run(
            [heatmpc_executable(), *args],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )

    return run


@pytest.fixture(scope="session")
def pg_cluster():
    """One PostgreSQL cluster for the session; without PostgreSQL: a failure in CI, else a skip."""
    from service.store.cluster import INSTALL, Cluster, find_bindir

    bindir = find_bindir()
    if bindir is None:
        message = f"PostgreSQL is not installed (no /usr/lib/postgresql/*/bin/initdb): {INSTALL}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    cluster = Cluster(bindir)
    yield cluster
    cluster.stop()


@pytest.fixture
def pg_url(pg_cluster):
    """A new, empty PostgreSQL database, dropped after the test."""
    url = pg_cluster.create_database()
    yield url
    pg_cluster.drop_database(url)


# The PostgreSQL variants run in the full suite; the fast tier (-m "not slow") keeps SQLite's
# and the tests written for PostgreSQL alone (claims, SKIP LOCKED, replicas).
@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.slow)])
def db_url(request, tmp_path):
    """The test's database, once on each engine: a SQLite file, then a PostgreSQL database."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'heatmpc.db'}"
    return request.getfixturevalue("pg_url")
