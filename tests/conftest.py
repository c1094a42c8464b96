import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from service.emulator.epw import bundled_epw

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
