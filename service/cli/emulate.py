"""``heatmpc emulate`` and ``heatmpc experiment paper|beyond``: the EnergyPlus house at work."""

from __future__ import annotations

import argparse
import json
from datetime import date
from pathlib import Path
from typing import TYPE_CHECKING, Any

from service.cli.common import (
    EXIT_FAILED,
    EXIT_OK,
    ZENOH_CONFIG,
    CommandError,
    add_weather_option,
    weather,
    write_atomically,
)

if TYPE_CHECKING:
    from service.emulator.house import HouseSpec


def register(sub: Any) -> None:
    emulate = sub.add_parser(
        "emulate",
        help="run the EnergyPlus house under a local controller and write its CSV",
        description="Training data from the emulated house: the local thermostat or a PRBS.",
    )
    emulate.add_argument(
        "--mode",
        choices=("thermostat", "prbs", "external", "ha", "mqtt"),
        required=True,
        help="a local controller (thermostat, prbs), or a house of the service: over Zenoh "
        "(external), through Home Assistant's entities (ha), or as zigbee2mqtt devices (mqtt)",
    )
    emulate.add_argument(
        "--start", type=date.fromisoformat, required=True, help="first day, YYYY-MM-DD"
    )
    emulate.add_argument("--end", type=date.fromisoformat, help="last day, inclusive")
    add_weather_option(emulate)
    emulate.add_argument("--out", type=Path, help="time-series CSV to write (local modes)")
    emulate.add_argument("--days", type=int, help="external mode: days to run from --start")
    emulate.add_argument("--house", help="external mode: the house id on Zenoh")
    emulate.add_argument(
        "--building",
        default="passive",
        help="external mode: the emulated building: passive, brick1970",
    )
    emulate.add_argument("--connect", action="append", default=[], help="Zenoh endpoint")
    emulate.add_argument("--zenoh-mode", default="peer", choices=("peer", "client"))
    emulate.add_argument("--zenoh-config", type=Path, help=ZENOH_CONFIG)
    emulate.add_argument(
        "--register",
        metavar="URL",
        help="external mode: first create the house in the service at URL (with a week of "
        "history and a first model), the token from HEATMPC_API_TOKEN",
    )
    emulate.add_argument("--stats", type=Path, help="external mode: write run statistics (JSON)")
    emulate.add_argument(
        "--slot-timeout-s",
        type=float,
        default=20.0,
        help="external mode: how long a slot waits for the gateway before the radiators' own "
        "thermostat heats it",
    )
    emulate.add_argument(
        "--warmup-h",
        type=float,
        default=0.0,
        help="external mode: hours the house's own PI thermostat heats before the service does",
    )
    emulate.add_argument(
        "--prices",
        type=Path,
        metavar="FILE",
        help="external mode: CSV time,price_per_kwh published on the bus as a day-ahead market "
        "publishes them (the next day's from --price-publish-hour local time)",
    )
    emulate.add_argument(
        "--price-publish-hour",
        type=int,
        default=13,
        help="external mode: the local hour from which the next day's prices are known",
    )
    emulate.add_argument("--ha-url", help="ha mode: Home Assistant's URL (its token from HA_TOKEN)")
    emulate.add_argument(
        "--device",
        choices=("climate", "number"),
        default="climate",
        help="ha mode: the heater's entity: generic_thermostat's switch, or a power in W",
    )
    emulate.add_argument(
        "--fahrenheit", action="store_true", help="ha mode: the sensors report in °F"
    )
    emulate.add_argument(
        "--broker-url", help="mqtt mode: the broker, mqtt://host:port (password: MQTT_PASSWORD)"
    )
    emulate.add_argument("--mqtt-username", help="mqtt mode: the house's login at the broker")
    emulate.add_argument("--seed", type=int, default=1, help="PRBS seed")
    emulate.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    emulate.set_defaults(run=run_emulate)

    experiment = sub.add_parser("experiment", help="the paper's virtual experiment")
    which = experiment.add_subparsers(dest="experiment", required=True)
    paper = which.add_parser("paper", help="four controllers and the thermostat over Nov-Dec")
    paper.add_argument(
        "--out", type=Path, required=True, help="folder for results, report, figures"
    )
    add_weather_option(paper)
    paper.add_argument("--jobs", type=int, default=2, help="controllers run in parallel processes")
    paper.add_argument("--days", type=int, default=61, help="length of the experiment (days)")
    paper.add_argument(
        "--forecast-error",
        action="store_true",
        help="forecasts with errors growing with the lead time instead of perfect ones",
    )
    paper.add_argument(
        "--via",
        choices=("process", "service"),
        default="process",
        help="run the MPCs in process, or as houses of a heatmpc serve over Zenoh and SQLite",
    )
    paper.add_argument(
        "--prices",
        type=Path,
        metavar="FILE",
        help="CSV time,price_per_kwh: the MPCs plan for cost, every price known from the start",
    )
    paper.add_argument(
        "--compare",
        type=Path,
        metavar="RESULTS",
        help="the results.json of another run: print whether the two agree "
        "(energy within 1 %%, discomfort within 5 %% or 1 Kh); exit 1 if not",
    )
    paper.add_argument("--quiet", action="store_true", help="no progress on stderr")
    paper.set_defaults(run=run_experiment)

    beyond = which.add_parser(
        "beyond", help="thermostat, paper MPCs, learned back-off and prices, on a named house"
    )
    beyond.add_argument(
        "--out", type=Path, required=True, help="folder for results, report, figures"
    )
    add_weather_option(beyond)
    beyond.add_argument(
        "--prices",
        type=Path,
        metavar="FILE",
        help="CSV time,price_per_kwh (default: a documented synthetic day-ahead series)",
    )
    beyond.add_argument("--house", default="passive", help="emulated house: passive, brick1970")
    beyond.add_argument("--days", type=int, default=61, help="length of the experiment (days)")
    beyond.add_argument("--jobs", type=int, default=2, help="controllers run in parallel processes")
    beyond.add_argument(
        "--quantile",
        type=float,
        default=0.95,
        help="the back-off's chance constraint: P(not below the limit) (default 0.95)",
    )
    beyond.add_argument(
        "--peak-weight",
        type=float,
        default=2.0,
        help="PeakAware's peak term: kWh of energy per kW of the horizon's peak hour (default 2)",
    )
    beyond.add_argument(
        "--via",
        choices=("process", "service"),
        default="process",
        help="run the MPCs in process, or as houses of a heatmpc serve over Zenoh and SQLite "
        "(prices on the bus, setpoints through the gateway)",
    )
    beyond.add_argument(
        "--compare",
        type=Path,
        metavar="RESULTS",
        help="the results.json of another run: print whether the two agree (energy and cost "
        "within 1 %%, discomfort within 5 %% or 1 Kh); exit 1 if not",
    )
    beyond.add_argument(
        "--rows",
        metavar="NAME,NAME",
        help="run only these controllers (comma-separated names; default: all)",
    )
    beyond.add_argument("--quiet", action="store_true", help="no progress on stderr")
    beyond.set_defaults(run=run_beyond)


def run_emulate(args: argparse.Namespace) -> int:
    from service.core.comfort import ComfortSchedule
    from service.emulator.plant import (
        EnergyPlusPlant,
        emulate,
        prbs_controller,
        thermostat_controller,
    )
    from service.io.timeseries import write_series_csv

    if args.mode == "external":
        return _run_external(args)
    if args.mode == "ha":
        return _run_ha(args)
    if args.mode == "mqtt":
        return _run_mqtt(args)
    if args.end is None or args.out is None:
        raise CommandError("--end and --out: needed for the thermostat and prbs modes")
    if args.end < args.start:
        raise CommandError("--end: must not be before --start")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    epw = weather(args.epw, args.out.parent)
    plant = EnergyPlusPlant(epw, args.start, args.end)
    try:
        if args.mode == "thermostat":
            controller = thermostat_controller(
                ComfortSchedule(), plant.time_zone, pi_hours=12, start_s=plant.start_s
            )
        else:
            controller = prbs_controller(plant.start_s, seed=args.seed)
        series = emulate(plant, controller, progress=None if args.quiet else "emulated slots")
    finally:
        plant.close()
    write_atomically(args.out, lambda path: write_series_csv(path, series))
    print(
        f"wrote {len(series)} slots to {args.out} "
        f"({series.q_heat_w.sum() / 4000:.1f} kWh of heating)"
    )
    return EXIT_OK


def _building(args: argparse.Namespace) -> HouseSpec:
    """The house ``--building`` names."""
    from service.emulator.house import HOUSES

    if args.building not in HOUSES:
        raise CommandError(f"--building: one of {', '.join(HOUSES)}, got {args.building!r}")
    return HOUSES[args.building]


def _run_ha(args: argparse.Namespace) -> int:
    import asyncio
    import os

    from service.emulator.ha_house import run_ha_house

    spec = _building(args)
    if not args.house or not args.days or not args.ha_url:
        raise CommandError("--house, --days and --ha-url: needed for the ha mode")
    token = os.environ.get("HA_TOKEN")
    if not token:
        raise CommandError("HA_TOKEN: Home Assistant's long-lived access token is not set")
    epw = weather(args.epw, args.stats.parent if args.stats else Path("."))
    stats = asyncio.run(
        run_ha_house(
            args.house,
            epw,
            args.start,
            args.days,
            ha_url=args.ha_url,
            ha_token=token,
            device=args.device,
            timeout_s=args.slot_timeout_s,
            fahrenheit=args.fahrenheit,
            stats_path=args.stats,
            spec=spec,
        )
    )
    print(json.dumps(stats))
    return EXIT_OK


def _run_mqtt(args: argparse.Namespace) -> int:
    import os

    from service.emulator.mqtt_house import run_mqtt_house

    spec = _building(args)
    if not args.house or not args.days or not args.broker_url:
        raise CommandError("--house, --days and --broker-url: needed for the mqtt mode")
    epw = weather(args.epw, args.stats.parent if args.stats else Path("."))
    stats = run_mqtt_house(
        args.house,
        epw,
        args.start,
        args.days,
        broker_url=args.broker_url,
        username=args.mqtt_username,
        password=os.environ.get("MQTT_PASSWORD"),
        timeout_s=args.slot_timeout_s,
        stats_path=args.stats,
        spec=spec,
    )
    print(json.dumps(stats))
    return EXIT_OK


def _run_external(args: argparse.Namespace) -> int:
    from service.cli.plan import read_prices_option
    from service.emulator.client import run_external_house

    spec = _building(args)
    if not 0 <= args.price_publish_hour <= 23:
        raise CommandError(f"--price-publish-hour: 0 to 23, got {args.price_publish_hour}")

    if not args.house or not args.days or not args.connect:
        raise CommandError("--house, --days and --connect: needed for the external mode")
    folder = args.stats.parent if args.stats else Path(".")
    epw = weather(args.epw, folder)
    if args.register:
        import os

        import httpx

        from service.demo import prepare_house, wait_healthy

        token = os.environ.get("HEATMPC_API_TOKEN", "")
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        with httpx.Client(base_url=args.register, headers=headers, timeout=60) as client:
            wait_healthy(client)
            prepare_house(client, args.house, epw, args.start)
    stats = run_external_house(
        args.house,
        epw,
        args.start,
        args.days,
        connect=args.connect,
        mode=args.zenoh_mode,
        zenoh_config=args.zenoh_config,
        timeout_s=args.slot_timeout_s,
        warmup_h=args.warmup_h,
        stats_path=args.stats,
        progress=not args.quiet,
        prices=None if args.prices is None else read_prices_option(args.prices),
        price_publish_hour=args.price_publish_hour,
        spec=spec,
    )
    print(json.dumps(stats))
    return EXIT_OK


def run_experiment(args: argparse.Namespace) -> int:
    from service.cli.plan import read_prices_option
    from service.experiment.paper import ExperimentSettings, run_paper_experiment

    if not 2 <= args.days <= 61:
        raise CommandError(f"--days: between 2 and 61, got {args.days}")
    if args.jobs < 1:
        raise CommandError(f"--jobs: at least 1, got {args.jobs}")
    if args.via == "service" and args.forecast_error:
        raise CommandError("--forecast-error: only in process (the house publishes its forecasts)")
    reference = reference_of(args)
    prices = None if args.prices is None else read_prices_option(args.prices)
    args.out.mkdir(parents=True, exist_ok=True)
    epw = weather(args.epw, args.out)
    settings = ExperimentSettings(
        epw=epw,
        days=args.days,
        jobs=args.jobs,
        forecast_error=args.forecast_error,
        via=args.via,
        progress=not args.quiet,
        prices=prices,
    )
    results = run_paper_experiment(args.out, settings)
    print(f"{'controller':<20}{'energy kWh':>12}{'discomfort Kh':>15}{'updates':>9}")
    for name, kpis in results["controllers"].items():
        print(
            f"{name:<20}{kpis['energy_kwh']:>12.1f}{kpis['discomfort_kh']:>15.1f}{kpis['parameter_updates']:>9}"
        )
    print(
        f"wrote {args.out / 'results.json'} and {args.out / 'report.md'} "
        f"({results['wall_time_s']:.0f} s)"
    )
    return EXIT_OK if reference is None else compared(args, results, reference)


def run_beyond(args: argparse.Namespace) -> int:
    from service.emulator.house import HOUSES
    from service.experiment.beyond import CONTROLLERS, BeyondSettings, run_beyond_experiment
    from service.io.prices_csv import read_prices_csv
    from service.io.timeseries import SeriesFormatError

    if not 2 <= args.days <= 61:
        raise CommandError(f"--days: between 2 and 61, got {args.days}")
    if args.jobs < 1:
        raise CommandError(f"--jobs: at least 1, got {args.jobs}")
    if args.house not in HOUSES:
        raise CommandError(f"--house: one of {', '.join(HOUSES)}, got {args.house!r}")
    if not 0.5 <= args.quantile < 1.0:
        raise CommandError(f"--quantile: in [0.5, 1), got {args.quantile}")
    if not 0.0 <= args.peak_weight <= 1000.0:
        raise CommandError(f"--peak-weight: in [0, 1000] kWh per kW, got {args.peak_weight}")
    rows = None
    if args.rows is not None:
        rows = tuple(name.strip() for name in args.rows.split(",") if name.strip())
        unknown = [name for name in rows if name not in CONTROLLERS]
        if unknown or not rows:
            raise CommandError(
                f"--rows: unknown {', '.join(unknown) or 'none given'}; "
                f"expected some of {', '.join(CONTROLLERS)}"
            )
    reference = reference_of(args)
    prices, source = None, ""
    if args.prices is not None:
        try:
            prices = read_prices_csv(args.prices)
        except (OSError, SeriesFormatError, ValueError) as err:
            raise CommandError(f"--prices: {args.prices}: {err}") from err
        source = f"from {args.prices.name}"
    args.out.mkdir(parents=True, exist_ok=True)
    settings = BeyondSettings(
        epw=weather(args.epw, args.out),
        house=args.house,
        days=args.days,
        jobs=args.jobs,
        prices=prices,
        prices_source=source,
        quantile=args.quantile,
        progress=not args.quiet,
        peak_weight_per_kw=args.peak_weight,
        prices_file=args.prices,
        epw_option=args.epw,
        via=args.via,
        rows=rows,
    )
    results = run_beyond_experiment(args.out, settings)
    print(
        f"{'controller':<20}{'heat kWh':>10}{'elec. kWh':>11}{'discomfort Kh':>15}"
        f"{'cost':>10}{'peak kW':>9}"
    )
    for name, k in results["controllers"].items():
        print(
            f"{name:<20}{k['energy_kwh']:>10.1f}{k['electricity_kwh']:>11.1f}"
            f"{k['discomfort_kh']:>15.2f}{k['cost']:>10.1f}{k['peak_kw']:>9.2f}"
        )
    print(
        f"wrote {args.out / 'results.json'} and {args.out / 'report.md'} "
        f"({results['wall_time_s']['total']:.0f} s)"
    )
    return EXIT_OK if reference is None else compared(args, results, reference)


def reference_of(args: argparse.Namespace) -> dict[str, Any] | None:
    """The controllers of ``--compare RESULTS``, or None without it; a bad file exits 2."""
    if args.compare is None:
        return None
    try:
        controllers: dict[str, Any] = json.loads(args.compare.read_text(encoding="utf-8"))[
            "controllers"
        ]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise CommandError(f"--compare: not a results.json ({err})") from err
    return controllers


def compared(args: argparse.Namespace, results: dict[str, Any], reference: dict[str, Any]) -> int:
    """Print and record (results.json, report.md) the agreement with ``--compare``'s run;
    the exit code: 1 when any controller differs."""
    from service.experiment.report import agreement_lines
    from service.experiment.via_service import agreement

    verdicts = agreement(results["controllers"], reference)
    print(f"against {args.compare}:")
    for name, v in verdicts.items():
        cost = "" if v.get("cost_diff_pct") is None else f"{v['cost_diff_pct']:>+9.2f}% cost"
        print(
            f"{name:<20}{v['energy_diff_pct']:>+9.2f}% energy{cost}"
            f"{v['discomfort_diff_kh']:>+9.2f} Kh  {'agrees' if v['agrees'] else 'DIFFERS'}"
        )
    results["agreement"] = {"reference": str(args.compare), "controllers": verdicts}
    path = args.out / "results.json"
    path.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    with (args.out / "report.md").open("a", encoding="utf-8") as report:
        report.write("\n".join(agreement_lines(results["agreement"])) + "\n")
    return EXIT_OK if all(v["agrees"] for v in verdicts.values()) else EXIT_FAILED
