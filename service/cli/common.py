"""What the subcommands share: their error type, safe file output and the weather option."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

ZENOH_CONFIG = "Zenoh configuration file (JSON5): credentials, access control, TLS"
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
WEATHER = (
    "weather file (EPW), or 'generated' for a synthetic Oslo-like year; "
    "default: the Oslo Blindern typical year (TMYx) shipped with heatmpc"
)


class CommandError(Exception):
    """A failure to report in one line and exit with ``status`` (2: bad input)."""

    def __init__(self, message: str, status: int = EXIT_BAD_INPUT):
        super().__init__(message)
        self.status = status


def write_atomically(path: str | Path, write: Callable[[Path], object]) -> None:
    """Let ``write`` fill a temporary file beside ``path``, then move it into place.

    A failure half-way leaves ``path`` as it was: nothing is written. Missing
    parent folders are made.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=target.parent or ".", prefix=f".{target.name}.")
    os.close(handle)
    try:
        write(Path(temporary))
        os.replace(temporary, target)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def add_weather_option(parser: Any) -> None:
    """``--epw FILE|generated``, the same on every command that runs the EnergyPlus house."""
    parser.add_argument("--epw", metavar="FILE|generated", help=WEATHER)


def weather(choice: str | None, folder: Path) -> Path:
    """The weather file of ``--epw`` (see :func:`service.emulator.epw.weather_file`)."""
    from service.emulator.epw import WeatherFileError, weather_file

    try:
        return weather_file(choice, folder)
    except WeatherFileError as err:
        raise CommandError(f"--epw: {err}") from err
