"""``heatmpc gateway --house ID`` (the reference Zenoh radiator gateway) and its key."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from service.cli.common import EXIT_OK, ZENOH_CONFIG, CommandError, ShownDefaults, add_log_format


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
        "--key-file",
        type=Path,
        help="the house's command key (hex; else HEATMPC_GATEWAY_KEY): see heatmpc gateway-key",
    )
    parser.add_argument(
        "--q-max-w", type=float, default=3220.0, help="the radiators' power, W: more is refused"
    )
    parser.add_argument(
        "--wait-s", type=float, default=5.0, help="how long to wait for a command, s"
    )
    parser.add_argument(
        "--follower-kp-w-per-k",
        type=float,
        help="a device of setpoints: its thermostat's proportional gain, W per K",
    )
    parser.add_argument(
        "--follower-ki-w-per-kh",
        type=float,
        help="a device of setpoints: its thermostat's integral gain, W per K·h",
    )
    parser.add_argument(
        "--idle-exit-s", type=float, default=None, help="stop after this long without a slot, s"
    )
    add_log_format(parser)
    parser.set_defaults(run=run)

    key = sub.add_parser(
        "gateway-key",
        help="print a house's command key, from the service's secret (HEATMPC_COMMAND_SECRET)",
    )
    key.add_argument("--house", required=True, help="the house's id, as in the service")
    key.add_argument("--config", type=Path, help="the service's settings file (JSON)")
    key.set_defaults(run=run_key)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from service.bus.commands import load_key
    from service.bus.zenoh_bus import make_config
    from service.gateway import run_gateway

    if not args.q_max_w > 0:
        raise CommandError(f"--q-max-w: expected a positive power, got {args.q_max_w}")
    for name in ("follower_kp_w_per_k", "follower_ki_w_per_kh"):
        value = getattr(args, name)
        if value is not None and not 0 <= value < float("inf"):
            option = "--" + name.replace("_", "-")
            raise CommandError(f"{option}: expected a finite gain ≥ 0, got {value}")
    try:
        load_key(args.key_file)  # refused before anything connects
    except (OSError, ValueError) as err:
        raise CommandError(str(err)) from err
    try:  # a bad configuration would not get better with retries: refuse it now
        make_config(args.zenoh_mode, connect=args.zenoh_connect, file=args.zenoh_config)
    except zenoh.ZError as err:
        raise CommandError(f"the Zenoh configuration: {err}") from err
    return run_gateway(args)


def run_key(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from service.bus.signing import house_key
    from service.schemas.house import HouseCreate
    from service.settings import load_settings

    try:
        HouseCreate(id=args.house)
        settings = load_settings(args.config)
    except ValidationError as err:
        first = err.errors()[0]
        raise CommandError(f"{'.'.join(map(str, first['loc']))}: {first['msg']}") from err
    except (OSError, ValueError) as err:
        raise CommandError(str(err)) from err
    if settings.command_secret is None:
        raise CommandError("HEATMPC_COMMAND_SECRET (or command_secret in --config) is not set")
    print(house_key(settings.command_secret.get_secret_value().encode(), args.house).hex())
    return EXIT_OK
