"""``heatmpc bench``: the benchmarks, one JSON object per line on stdout."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from service.bench import registry
from service.cli.common import EXIT_OK, CommandError


def register(sub: Any) -> None:
    parser = sub.add_parser("bench", help="run the benchmarks (one JSON object per line)")
    parser.add_argument("names", nargs="*", help="benchmark groups to run (default: all)")
    parser.add_argument("--runs", type=int, default=5, help="timed runs of each benchmark")
    parser.add_argument("--list", action="store_true", help="list the groups and exit")
    fleet = parser.add_argument_group("fleet", "the options of the fleet and chaos benches")
    fleet.add_argument(
        "--db",
        help="sqlite or postgresql (a throw-away database), or a URL of either "
        "(default: fleet sqlite, chaos postgresql)",
    )
    fleet.add_argument("--houses", type=int, help="houses (default: fleet 1000, chaos 20)")
    fleet.add_argument(
        "--replicas", type=int, help="replicas of heatmpc serve (default: fleet 1, chaos 2)"
    )
    fleet.add_argument("--kill-one", action="store_true", help="SIGKILL one replica during a slot")
    chaos = parser.add_argument_group("chaos", "the options of the chaos bench")
    chaos.add_argument("--minutes", type=float, default=2.0, help="length of the run (default 2)")
    chaos.add_argument("--seed", type=int, default=0, help="seed of the fault schedule")
    chaos.add_argument(
        "--slot-s", type=float, default=6.0, help="wall seconds a slot lasts (default 6)"
    )
    chaos.add_argument(
        "--pg-data",
        type=Path,
        help="with a --db URL: its server's data folder, for pg_ctl to stop and start",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    benches = registry()
    if args.list:
        for name, fn in benches.items():
            print(f"{name}: {(fn.__doc__ or '').strip().splitlines()[0]}")
        return EXIT_OK
    # The fleet and chaos benches import the store and the service's schemas: every other
    # command (the gateway's, the router's) would pay for them at start-up.
    from service.bench.chaos import ChaosOptions, bench_chaos
    from service.bench.fleet import FleetOptions, bench_fleet

    unknown = [n for n in args.names if n not in benches]
    if unknown:
        raise CommandError(
            f"unknown benchmark(s) {', '.join(unknown)}; choose among {', '.join(benches)}"
        )
    if args.runs < 1:
        raise CommandError(f"--runs: must be at least 1, got {args.runs}")
    names = args.names or list(benches)
    fleet = FleetOptions(
        db=args.db or "sqlite",
        houses=1000 if args.houses is None else args.houses,
        replicas=1 if args.replicas is None else args.replicas,
        kill_one=args.kill_one,
    )
    chaos = ChaosOptions(
        db=args.db or "postgresql",
        houses=20 if args.houses is None else args.houses,
        replicas=2 if args.replicas is None else args.replicas,
        minutes=args.minutes,
        seed=args.seed,
        pg_data=args.pg_data,
        slot_s=args.slot_s,
    )
    try:
        if "fleet" in names:
            fleet.check()
        if "chaos" in names:
            chaos.check()
    except ValueError as err:
        raise CommandError(str(err)) from err
    for name in names:
        if name == "fleet":
            records = bench_fleet(args.runs, fleet)
        elif name == "chaos":
            records = bench_chaos(args.runs, chaos)
        else:
            records = benches[name](args.runs)
        for rec in records:
            print(json.dumps(rec), flush=True)
    sys.stdout.flush()
    return EXIT_OK
