"""``heatmpc gateway --house ID``: the reference Zenoh radiator gateway."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from service.cli.common import ZENOH_CONFIG, add_log_format


def register(sub: Any) -> None:
    parser = sub.add_parser("gateway", help="run the radiator gateway of a house on Zenoh")
    parser.add_argument("--house", required=True)
    parser.add_argument("--connect", dest="zenoh_connect", action="append", default=[])
    parser.add_argument("--zenoh-mode", default="peer", choices=("peer", "client"))
    parser.add_argument("--zenoh-config", type=Path, help=ZENOH_CONFIG)
    parser.add_argument("--prefix", default="heatmpc")
    parser.add_argument("--wait-s", type=float, default=5.0, help="how long to wait for a command")
    parser.add_argument(
        "--idle-exit-s", type=float, default=None, help="stop after this long without a slot"
    )
    add_log_format(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from service.gateway import run_gateway

    return run_gateway(args)
