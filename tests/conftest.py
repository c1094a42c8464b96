import contextlib
import io
import itertools
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tests.support.cli import heatmpc_executable
from tests.support.databases import copy_sqlite
from tests.support.homeassistant import started_instance
from tests.support.paths import OSLO_EPW
from tests.support.services import in_process

COPIES = itertools.count(1)

# The long runs of the suite, started first: with `-n auto` an idle worker takes tests from a
# busy one, so the suite ends on short tests instead of a worker alone with a long one.
LONG_FIRST = (
    "tests/e2e/",
    "tests/experiment/",
    "tests/bench/",
    "tests/cli/test_emulate.py",
    "tests/ui/",
)


def pytest_collection_modifyitems(config, items):
    """The long runs first, then the rest of the slow tier, then the fast tests (stable)."""

    def rank(item) -> int:
        if not item.get_closest_marker("slow"):
            return 2
        return 0 if item.nodeid.startswith(LONG_FIRST) else 1

    items.sort(key=rank)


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


@pytest.fixture
def heatmpc_here():
    """``heatmpc ARGS…`` run in this process by the console script's own ``main``.

    For the runs that end at once (bad input, exit 2, a key printed): a new process would
    spend a second or more importing heatmpc for them. What is about the process itself (the
    console script, a terminal, a pipe, signals, a server) runs through ``heatmpc``.
    """
    from service.cli.main import main

    def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
        stdout, stderr = io.StringIO(), io.StringIO()
        root, quiet = logging.getLogger(), logging.getLogger("httpx")
        kept = (root.level, list(root.handlers), quiet.level)
        with contextlib.ExitStack() as stack:
            if cwd is not None:
                stack.enter_context(contextlib.chdir(cwd))
            stack.enter_context(contextlib.redirect_stdout(stdout))
            stack.enter_context(contextlib.redirect_stderr(stderr))
            try:
                code = main(list(args))
            except SystemExit as exit_:  # argparse's exit 2, --version's 0
                if isinstance(exit_.code, str):
                    print(exit_.code, file=sys.stderr)
                code = exit_.code if isinstance(exit_.code, int) else int(exit_.code is not None)
            finally:
                root.setLevel(kept[0])
                root.handlers[:] = kept[1]
                quiet.setLevel(kept[2])
        return subprocess.CompletedProcess(args, code, stdout.getvalue(), stderr.getvalue())

    return run


@pytest.fixture(scope="session")
def router_demo(tmp_path_factory):
    """A day of ``heatmpc demo --router``, run once for the session.

    Its end to end test checks the run, the dashboard's browser test the pages of a service
    started on its database afterwards.
    """
    workdir = tmp_path_factory.mktemp("router-demo")
    args = ["--days", "1", "--router", "--start", "2025-11-01", "--epw", str(OSLO_EPW)]
    done = subprocess.run(
        [heatmpc_executable(), "demo", *args, "--json", "--workdir", str(workdir)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    return done, workdir


def new_cluster():
    """A new PostgreSQL cluster; without PostgreSQL: a failure in CI, else a skip."""
    from service.store.cluster import INSTALL, Cluster, find_bindir

    bindir = find_bindir()
    if bindir is None:
        message = f"PostgreSQL is not installed (no /usr/lib/postgresql/*/bin/initdb): {INSTALL}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    return Cluster(bindir)


@pytest.fixture(scope="session")
def pg_cluster():
    """One PostgreSQL cluster for the session."""
    cluster = new_cluster()
    yield cluster
    cluster.stop()


@pytest.fixture
def own_pg_cluster():
    """A PostgreSQL cluster of the test's own, that it may stop (``halt``) and start again."""
    cluster = new_cluster()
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


# A service in process migrates its database at start-up: a second on SQLite, more on
# PostgreSQL. The tests that are about something else start on a copy of a database migrated
# once per session (SQLite's backup, PostgreSQL's CREATE DATABASE … TEMPLATE); the migrations
# themselves are run from an empty database by tests/store/test_db.py, `heatmpc db upgrade`
# and every `heatmpc serve` process the tests start.
@pytest.fixture(scope="session")
def migrated_sqlite(tmp_path_factory) -> Path:
    """A SQLite database at the head revision, to be copied, never opened."""
    from service.store.db import upgrade

    path = tmp_path_factory.mktemp("migrated") / "template.db"
    upgrade(f"sqlite:///{path}")
    return path


@pytest.fixture(scope="session")
def migrated_pg(pg_cluster) -> str:
    """The name of a PostgreSQL database at the head revision, a template for copies."""
    from service.store.db import upgrade

    url = pg_cluster.create_database()
    upgrade(url)
    name = url.rsplit("/", 1)[1]
    # A template may have no session open while it is copied.
    pg_cluster._admin(
        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
        f"WHERE datname = '{name}' AND pid <> pg_backend_pid()"
    )
    return name


@pytest.fixture
def migrated_sqlite_url(tmp_path, migrated_sqlite) -> str:
    """A SQLite database of the test's own, already at the head revision."""
    return copy_sqlite(migrated_sqlite, tmp_path / "heatmpc.db")


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.slow)])
def migrated_db_url(request, tmp_path):
    """As ``db_url``, but already at the head revision: a copy of a database migrated once."""
    if request.param == "sqlite":
        yield request.getfixturevalue("migrated_sqlite_url")
        return
    cluster = request.getfixturevalue("pg_cluster")
    template = request.getfixturevalue("migrated_pg")
    name = f"{template}_copy_{next(COPIES)}"
    url = cluster.url(name)
    cluster._admin(f'CREATE DATABASE "{name}" TEMPLATE "{template}"')
    yield url
    cluster.drop_database(url)


@pytest.fixture
def serve(tmp_path, migrated_sqlite):
    """``serve(read_token=…, …)``: the service in process with those settings, for this test.

    Each on a SQLite copy of its own of the migrated database unless ``db_url`` names one.
    """
    copies = itertools.count(1)
    with contextlib.ExitStack() as stack:

        def start(*, db_url: str | None = None, **settings):
            if db_url is None:
                db_url = copy_sqlite(migrated_sqlite, tmp_path / f"served-{next(copies)}.db")
            return stack.enter_context(in_process(db_url, **settings))

        yield start


@pytest.fixture(scope="module")
def homeassistant():
    """A running, onboarded Home Assistant with the house ``HOUSE``, shared by a module.

    Skipped without Home Assistant installed (failed with ``CI=true``); a test may restart it.
    Its folder is a temporary one of its own, as a test cluster's is: pytest's base folder
    keeps only the last three runs' and removes older ones under a running process.
    """
    config_dir = Path(tempfile.mkdtemp(prefix="heatmpc-ha-"))
    try:
        with started_instance(config_dir) as instance:
            yield instance
    finally:
        shutil.rmtree(config_dir, ignore_errors=True)
