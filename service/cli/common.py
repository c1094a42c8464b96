"""What the subcommands share: their error type, safe file output and the weather option."""

from __future__ import annotations

import argparse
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


class ShownDefaults(argparse.HelpFormatter):
    """Help that ends with the default, where there is one worth showing and none is told."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        return f"{text} (default: %(default)s)"


def add_log_format(parser: Any) -> None:
    """``--log-format text|json``: lines for people, or one JSON object a line for collectors."""
    parser.add_argument(
        "--log-format",
        choices=("text", "json"),
        default="text",
        help="text for people, json (one object a line) for log collectors",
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
        os.chmod(temporary, _mode_for(target))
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


def _mode_for(target: Path) -> int:
    """The file's mode as a plain ``open`` would give it (not mkstemp's 0600): the mode of the
    file it replaces, else 0666 less the umask."""
    if target.exists():
        return target.stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask
