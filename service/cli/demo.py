"""``heatmpc demo``: service, gateway and simulated house together; prints the KPIs."""

from __future__ import annotations

import argparse
import json
import tempfile
from datetime import date
from pathlib import Path
from typing import Any

from service.cli.common import EXIT_OK, CommandError, ShownDefaults, add_weather_option, weather


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "demo",
        help="run the service with a simulated house and its gateway",
        formatter_class=ShownDefaults,
    )
    parser.add_argument("--days", type=int, default=7, help="simulated days, 1 to 61")
    parser.add_argument(
        "--start",
        type=_day,
        help="first simulated day, YYYY-MM-DD (default: mid-January, in the heating season); "
        "the week before it trains the first model",
    )
    parser.add_argument(
        "--json", action="store_true", help="print only one JSON line of KPIs (no progress)"
    )
    parser.add_argument(
        "--workdir",
        type=Path,
        help="folder for the database, logs, data and figure (default: a new temporary one)",
    )
    add_weather_option(parser)
    parser.add_argument(
        "--prices",
        type=Path,
        metavar="FILE",
        help="price CSV (time,price_per_kwh), put into the service over REST before the run",
    )
    parser.add_argument(
        "--router", action="store_true", help="a Zenoh router in the middle, everyone its client"
    )
    parser.add_argument(
        "--via",
        choices=("zenoh", "ha", "mqtt"),
        default="zenoh",
        help="how the house is reached: the Zenoh gateway, a real Home Assistant and the "
        "heatmpc ha bridge, or a Mosquitto broker and the heatmpc mqtt bridge",
    )
    parser.add_argument(
        "--device",
        choices=("climate", "number"),
        default="climate",
        help="--via ha: the heater's entity: generic_thermostat (setpoints), or a power in W",
    )
    parser.add_argument(
        "--ha-venv",
        type=Path,
        help="--via ha: Home Assistant's virtual environment (default: the one "
        "python -m service.bridge.ha_instance install makes)",
    )
    parser.set_defaults(run=run)


def _day(text: str) -> date:
    try:
        return date.fromisoformat(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"not a day as YYYY-MM-DD: {text!r}") from err


def run(args: argparse.Namespace) -> int:
    from service.demo import START, run_demo, run_ha_demo, run_mqtt_demo

    if not 1 <= args.days <= 61:
        raise CommandError(f"--days: between 1 and 61, got {args.days}")
    prices = None
    if args.prices is not None:
        from service.cli.plan import read_prices_option

        prices = read_prices_option(args.prices)
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="heatmpc-demo-"))
    start = args.start or START
    if args.via != "zenoh" and (args.router or prices is not None):
        raise CommandError(f"--via {args.via}: no --router, no --prices")
    if args.via == "mqtt":
        try:
            kpis = run_mqtt_demo(
                args.days, workdir, weather(args.epw, workdir), start=start, progress=not args.json
            )
        except RuntimeError as err:
            raise CommandError(str(err)) from err
    elif args.via == "ha":
        try:
            kpis = run_ha_demo(
                args.days,
                workdir,
                weather(args.epw, workdir),
                start=start,
                device=args.device,
                ha_venv=args.ha_venv,
                progress=not args.json,
            )
        except RuntimeError as err:
            raise CommandError(str(err)) from err
    else:
        kpis = run_demo(
            args.days,
            workdir,
            weather(args.epw, workdir),
            start=start,
            router=args.router,
            progress=not args.json,
            prices=prices,
        )
    if args.json:
        print(json.dumps(kpis))
        return EXIT_OK
    rows = [
        ("control steps", f"{kpis['control_steps']} of {kpis['slots']} slots"),
        ("commands applied", str(kpis["commands_applied"])),
        *(
            [("through Home Assistant", f"{kpis['device']} entity, by heatmpc ha")]
            if kpis.get("via") == "ha"
            else [("through MQTT", "a zigbee2mqtt TRV, by heatmpc mqtt")]
            if kpis.get("via") == "mqtt"
            else [("gateway fail-safe slots", str(kpis["gateway_fallback_slots"]))]
        ),
        ("energy", f"{kpis['energy_kwh']:.1f} kWh"),
        ("discomfort", f"{kpis['discomfort_kh']:.2f} Kh"),
        *([("cost", f"{kpis['cost']:.2f}")] if "cost" in kpis else []),
        ("parameter updates", str(kpis["parameter_updates"])),
        ("errors logged", str(kpis["errors"])),
        ("wall time", f"{kpis['wall_s']:.0f} s"),
        ("data and logs", kpis["workdir"]),
        ("figure", kpis["figure"]),
    ]
    width = max(len(name) for name, _ in rows)
    print(f"heatmpc demo: {kpis['days']} simulated days from {start.isoformat()}")
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")
    return EXIT_OK
