"""The ``heatmpc`` command line: one console script, a subcommand per job."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from importlib.metadata import version

from service.cli import (
    bench,
    demo,
    emulate,
    example,
    gateway,
    ha,
    identify,
    plan,
    router,
    serve,
)
from service.cli.common import CommandError
from service.observability.logs import configure_logging

COMMANDS = (serve, demo, gateway, ha, router, identify, plan, emulate, example, bench)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="heatmpc",
        description="Model predictive control of home heating with adaptive 3R2C grey-box models.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    parser.add_argument("--version", action="version", version=f"heatmpc {version('heatmpc')}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(getattr(args, "log_format", "text"), verbose=args.verbose)
    try:
        status: int = args.run(args)
    except CommandError as err:
        print(f"heatmpc {args.command}: error: {err}", file=sys.stderr)
        return err.status
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader went away (``heatmpc openapi | head``): what it read was right, and the
        # rest goes nowhere instead of failing again when Python flushes stdout at exit.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return status


if __name__ == "__main__":
    sys.exit(main())
