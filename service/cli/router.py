"""``heatmpc router --listen ENDPOINT``: a Zenoh router, for a topology without Docker."""

from __future__ import annotations

import argparse
import contextlib
import signal
import threading
from pathlib import Path
from typing import Any

from service.cli.common import ZENOH_CONFIG


def register(sub: Any) -> None:
    parser = sub.add_parser("router", help="run a Zenoh router (what eclipse/zenoh is in compose)")
    parser.add_argument("--listen", action="append", help="endpoint to listen on")
    parser.add_argument("--zenoh-config", type=Path, help=ZENOH_CONFIG)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from service.bus.zenoh_bus import make_config

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with (
        zenoh.open(make_config("router", listen=args.listen, file=args.zenoh_config)),
        contextlib.suppress(KeyboardInterrupt),
    ):
        stop.wait()
    return 0
