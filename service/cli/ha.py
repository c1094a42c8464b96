"""``heatmpc ha --config FILE`` and ``heatmpc mqtt --config FILE``: the bridges."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from service.cli.common import CommandError, ShownDefaults, add_log_format


def register(sub: Any) -> None:
    _bridge_parser(
        sub,
        "ha",
        help="run the bridge to Home Assistant: its sensors in, the plan to its device",
        description="Readings of a house's Home Assistant entities to the service, the "
        "service's signed command to its climate, number or switch entity, under a gateway's "
        "rules; heatmpc's state as Home Assistant entities.",
        run=run,
    )
    _bridge_parser(
        sub,
        "mqtt",
        help="run the bridge for devices on an MQTT broker (zigbee2mqtt, Shelly, Tasmota)",
        description="Readings of a house's MQTT sensors to the service on the same broker, the "
        "service's signed commands to its device's topics under a gateway's rules; the "
        "bridge's state with Home Assistant MQTT discovery.",
        run=run_mqtt,
    )


def _bridge_parser(
    sub: Any, name: str, *, help: str, description: str, run: Callable[..., int]
) -> None:
    parser = sub.add_parser(name, help=help, description=description, formatter_class=ShownDefaults)
    parser.add_argument(
        "--config", type=Path, required=True, help="the bridge's file (TOML): see the README"
    )
    parser.add_argument(
        "--idle-exit-s",
        type=float,
        default=None,
        help="stop after this long without a slot, s (a simulated house's end)",
    )
    add_log_format(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from service.bridge.config import ConfigError, load_config
    from service.bridge.ha import run_bridge
    from service.bus.commands import load_key

    try:
        config = load_config(args.config)
        config.ha_token()
        config.service_token()
        load_key(config.service.key_file)  # refused before anything connects
    except (ConfigError, OSError, ValueError) as err:
        raise CommandError(str(err)) from err
    return asyncio.run(run_bridge(config, stop_after_idle_s=args.idle_exit_s))


def run_mqtt(args: argparse.Namespace) -> int:
    import asyncio

    from service.bridge.config import ConfigError, load_mqtt_config
    from service.bridge.mqtt import BrokerRefusedError, run_mqtt_bridge
    from service.bus.commands import load_key

    try:
        config = load_mqtt_config(args.config)
        config.broker.secret()
        load_key(config.service.key_file)  # refused before anything connects
    except (ConfigError, OSError, ValueError) as err:
        raise CommandError(str(err)) from err
    try:
        return asyncio.run(run_mqtt_bridge(config, stop_after_idle_s=args.idle_exit_s))
    except BrokerRefusedError as err:
        raise CommandError(f"the broker refused the bridge: {err}") from err
