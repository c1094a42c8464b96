"""``heatmpc serve`` and ``heatmpc db upgrade``: the service and its database."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from service.cli.common import (
    EXIT_FAILED,
    EXIT_OK,
    ZENOH_CONFIG,
    CommandError,
    ShownDefaults,
    add_log_format,
)


def register(sub: Any) -> None:
    serve = sub.add_parser(
        "serve",
        help="run the service: REST API, Zenoh, MQTT, control loop, jobs",
        description="Options override HEATMPC_* environment variables, which override --config.",
        formatter_class=ShownDefaults,
    )
    serve.add_argument("--config", type=Path, help="settings file (JSON)")
    serve.add_argument("--db", dest="db_url", help="database URL (default: sqlite:///heatmpc.db)")
    serve.add_argument("--host", help="address the REST API listens on (default: 127.0.0.1)")
    serve.add_argument("--port", type=int, help="port of the REST API (default: 8000)")
    serve.add_argument(
        "--clock",
        choices=("wall", "sim"),
        help="wall: a step at each slot boundary; sim: as soon as a slot's sample arrives "
        "(default: wall)",
    )
    serve.add_argument(
        "--no-zenoh",
        dest="zenoh_enabled",
        action="store_false",
        default=None,
        help="REST only: no Zenoh session",
    )
    serve.add_argument(
        "--zenoh-mode", choices=("peer", "client", "router"), help="Zenoh mode (default: peer)"
    )
    serve.add_argument("--zenoh-listen", action="append", help="endpoint, e.g. tcp/127.0.0.1:7447")
    serve.add_argument("--zenoh-connect", action="append", help="endpoint to connect to")
    serve.add_argument("--zenoh-config", dest="zenoh_config_file", type=Path, help=ZENOH_CONFIG)
    serve.add_argument(
        "--mqtt-url",
        help="MQTT broker, mqtt://host:port or mqtts://host:port (default: none, no MQTT); "
        "the login from HEATMPC_MQTT_USERNAME and HEATMPC_MQTT_PASSWORD",
    )
    serve.add_argument(
        "--sim-job-wait-s",
        type=float,
        help="sim clock: a house's step waits this long for its open re-identification to end, "
        "as a wall-clock slot holds it (default: 0, no wait)",
    )
    add_log_format(serve)
    serve.set_defaults(run=run_serve)

    db = sub.add_parser("db", help="database maintenance")
    db_sub = db.add_subparsers(dest="db_command", required=True)
    upgrade = db_sub.add_parser("upgrade", help="apply the migrations")
    upgrade.add_argument("--db", dest="db_url", help="database URL")
    upgrade.add_argument("--config", type=Path)
    upgrade.set_defaults(run=run_upgrade)

    openapi = sub.add_parser("openapi", help="print the OpenAPI document of the REST API")
    openapi.set_defaults(run=run_openapi)


def _settings(args: argparse.Namespace) -> Any:
    from service.settings import load_settings

    keys = (
        "db_url",
        "host",
        "port",
        "clock",
        "zenoh_enabled",
        "zenoh_mode",
        "zenoh_listen",
        "zenoh_connect",
        "zenoh_config_file",
        "mqtt_url",
        "sim_job_wait_s",
    )
    overrides = {k: getattr(args, k, None) for k in keys}
    try:
        return load_settings(args.config, **overrides)
    except ValidationError as err:
        first = err.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        # A rule between settings (read_token and api_token, …) names them in its message.
        raise CommandError(f"setting {field}: {first['msg']}" if field else first["msg"]) from err
    except (OSError, ValueError) as err:
        raise CommandError(str(err)) from err


def _wait_for_database(settings: Any) -> None:
    """The database answers within ``db_connect_timeout_s``, or the command stops with one
    line naming it (its password hidden) and why."""
    from sqlalchemy.exc import ArgumentError

    from service.store.db import DatabaseUnavailableError, shown_url, wait_for_database

    try:
        wait_for_database(settings.db_url, settings.db_connect_timeout_s)
    except DatabaseUnavailableError as err:
        raise CommandError(str(err), EXIT_FAILED) from err
    except (ArgumentError, ImportError) as err:  # no such dialect, or its driver not installed
        raise CommandError(f"the database {shown_url(settings.db_url)}: {err}") from err


def run_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from service.api.app import create_app

    settings = _settings(args)
    if settings.zenoh_enabled:
        import zenoh

        from service.bus.zenoh_bus import zenoh_config

        try:  # a bad configuration would not get better with retries: refuse it now
            zenoh_config(settings)
        except zenoh.ZError as err:
            raise CommandError(f"the Zenoh configuration: {err}") from err
    _wait_for_database(settings)
    # log_config=None: uvicorn's loggers propagate to the root one, in --log-format.
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_config=None)
    return EXIT_OK


def run_upgrade(args: argparse.Namespace) -> int:
    from sqlalchemy.engine import make_url

    from service.store.db import upgrade

    settings = _settings(args)
    _wait_for_database(settings)
    upgrade(settings.db_url)
    print(f"{make_url(settings.db_url).render_as_string(hide_password=True)}: at the latest schema")
    return EXIT_OK


def run_openapi(args: argparse.Namespace) -> int:
    import json

    from service.api.app import create_app
    from service.settings import Settings

    app = create_app(Settings(zenoh_enabled=False), start_services=False)
    print(json.dumps(app.openapi(), indent=2, sort_keys=True))
    return EXIT_OK
