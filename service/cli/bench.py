"""``heatmpc bench``: the benchmarks, one JSON object per line on stdout."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from service.bench import registry
from service.cli.common import EXIT_OK, CommandError


def register(sub: Any) -> None:
    parser = sub.add_parser("bench", help="run the benchmarks (one JSON object per line)")
    parser.add_argument("names", nargs="*", help="benchmark groups to run (default: all)")
    parser.add_argument("--runs", type=int, default=5, help="timed runs of each benchmark")
    parser.add_argument("--list", action="store_true", help="list the groups and exit")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    benches = registry()
    if args.list:
        for name, fn in benches.items():
            print(f"{name}: {(fn.__doc__ or '').strip().splitlines()[0]}")
        return EXIT_OK
    unknown = [n for n in args.names if n not in benches]
    if unknown:
        raise CommandError(
            f"unknown benchmark(s) {', '.join(unknown)}; choose among {', '.join(benches)}"
        )
    if args.runs < 1:
        raise CommandError(f"--runs: must be at least 1, got {args.runs}")
    for name in args.names or list(benches):
        for rec in benches[name](args.runs):
            print(json.dumps(rec), flush=True)
    sys.stdout.flush()
    return EXIT_OK
