"""``heatmpc gateway --house ID``: the reference Zenoh radiator gateway."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from service.cli.common import ZENOH_CONFIG, CommandError, ShownDefaults, add_log_format


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "gateway",
        help="run the radiator gateway of a house on Zenoh",
        formatter_class=ShownDefaults,
    )
    parser.add_argument("--house", required=True, help="the house's id, as in the service")
    parser.add_argument(
        "--connect",
        dest="zenoh_connect",
        action="append",
        default=[],
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--zenoh-mode", default="peer", choices=("peer", "client"), help="Zenoh mode"
    )
    parser.add_argument("--zenoh-config", type=Path, help=ZENOH_CONFIG)
    parser.add_argument("--prefix", default="heatmpc", help="the service's Zenoh key prefix")
    parser.add_argument(
        "--wait-s", type=float, default=5.0, help="how long to wait for a command, s"
    )
    parser.add_argument(
        "--idle-exit-s", type=float, default=None, help="stop after this long without a slot, s"
    )
    add_log_format(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from service.bus.zenoh_bus import make_config
    from service.gateway import run_gateway

    try:  # a bad configuration would not get better with retries: refuse it now
        make_config(args.zenoh_mode, connect=args.zenoh_connect, file=args.zenoh_config)
    except zenoh.ZError as err:
        raise CommandError(f"the Zenoh configuration: {err}") from err
    return run_gateway(args)
