"""``heatmpc demo``: service, gateway and simulated house together; prints the KPIs."""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

from service.cli.common import EXIT_OK, CommandError, add_weather_option, weather


def register(sub: Any) -> None:
    parser = sub.add_parser("demo", help="run the service with a simulated house and its gateway")
    parser.add_argument("--days", type=int, default=7)
    parser.add_argument("--json", action="store_true", help="end with one JSON line of KPIs")
    parser.add_argument("--workdir", type=Path, help="folder for the database, logs and data")
    add_weather_option(parser)
    parser.add_argument(
        "--router", action="store_true", help="a Zenoh router in the middle, everyone its client"
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from service.demo import run_demo

    if not 1 <= args.days <= 61:
        raise CommandError(f"--days: between 1 and 61, got {args.days}")
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="heatmpc-demo-"))
    kpis = run_demo(args.days, workdir, weather(args.epw, workdir), router=args.router)
    rows = [
        ("control steps", f"{kpis['control_steps']} of {kpis['slots']} slots"),
        ("commands applied", str(kpis["commands_applied"])),
        ("gateway fail-safe slots", str(kpis["gateway_fallback_slots"])),
        ("energy", f"{kpis['energy_kwh']:.1f} kWh"),
        ("discomfort", f"{kpis['discomfort_kh']:.2f} Kh"),
        ("parameter updates", str(kpis["parameter_updates"])),
        ("errors logged", str(kpis["errors"])),
        ("wall time", f"{kpis['wall_s']:.0f} s"),
        ("data and logs", kpis["workdir"]),
    ]
    width = max(len(name) for name, _ in rows)
    print(f"heatmpc demo: {kpis['days']} simulated days")
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")
    if args.json:
        print(json.dumps(kpis))
    return EXIT_OK
