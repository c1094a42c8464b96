"""What every subcommand shares: its version, its output files' mode, its start-up."""

import os
import stat
import subprocess
import sys
from importlib.metadata import version


def test_version_is_the_installed_packages(heatmpc):
    done = heatmpc("--version")
    assert done.returncode == 0
    assert done.stdout.strip() == f"heatmpc {version('heatmpc')}"


def test_an_output_file_gets_the_mode_of_a_plain_open_not_0600(heatmpc_here, tmp_path):
    umask = os.umask(0o022)
    os.umask(umask)
    out = tmp_path / "data.csv"
    done = heatmpc_here("example-data", "--days", "2", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~umask
    out.chmod(0o640)  # a file replaced keeps the mode it had
    assert heatmpc_here("example-data", "--days", "2", "--out", str(out)).returncode == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o640


def test_the_command_line_imports_no_solver_store_or_web_framework_before_a_command_runs():
    # Every gateway, router and replica starts through it: each pays for what it imports.
    heavy = ("cvxpy", "scipy.optimize", "sqlalchemy", "fastapi", "zenoh", "service.store")
    probe = f"import sys, service.cli.main; print([m for m in {heavy!r} if m in sys.modules])"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
