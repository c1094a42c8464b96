"""What every subcommand shares: its version, its output files' mode."""

import os
import stat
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
