"""The console script, as a user runs it."""

import shutil
import sys
from pathlib import Path

import pytest


def heatmpc_executable() -> str:
    """The installed ``heatmpc`` beside this interpreter (else on the PATH)."""
    beside = Path(sys.executable).parent / "heatmpc"
    found = str(beside) if beside.exists() else shutil.which("heatmpc")
    if found is None:
        pytest.fail("the heatmpc console script is not installed (pip install -e .[test])")
    return found
