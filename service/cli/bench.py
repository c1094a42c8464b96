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
    fleet = parser.add_argument_group("fleet", "the options of the fleet bench")
    fleet.add_argument(
        "--db",
        default="sqlite",
        help="sqlite or postgresql (a throw-away database), or a URL of either (default sqlite)",
    )
    fleet.add_argument("--houses", type=int, default=1000, help="houses (default 1000)")
    fleet.add_argument("--replicas", type=int, default=1, help="replicas of heatmpc serve")
    fleet.add_argument("--kill-one", action="store_true", help="SIGKILL one replica during a slot")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    benches = registry()
    if args.list:
        for name, fn in benches.items():
            print(f"{name}: {(fn.__doc__ or '').strip().splitlines()[0]}")
        return EXIT_OK
    # The fleet bench imports the store and the service's schemas: every other command
    # (the gateway's, the router's) would pay for them at start-up.
    from service.bench.fleet import FleetOptions, bench_fleet

    unknown = [n for n in args.names if n not in benches]
    if unknown:
        raise CommandError(
            f"unknown benchmark(s) {', '.join(unknown)}; choose among {', '.join(benches)}"
        )
    if args.runs < 1:
        raise CommandError(f"--runs: must be at least 1, got {args.runs}")
    fleet = FleetOptions(args.db, args.houses, args.replicas, args.kill_one)
    try:
        fleet.check()
    except ValueError as err:
        raise CommandError(str(err)) from err
    for name in args.names or list(benches):
        records = bench_fleet(args.runs, fleet) if name == "fleet" else benches[name](args.runs)
        for rec in records:
            print(json.dumps(rec), flush=True)
    sys.stdout.flush()
    return EXIT_OK
