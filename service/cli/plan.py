"""``heatmpc plan``: one MPC solve, offline, from files."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from service.cli.common import EXIT_OK, CommandError, write_atomically
from service.core.comfort import ComfortSchedule
from service.core.horizon import build_inputs, slot_starts
from service.core.identify import estimate_te0
from service.core.kalman import SeriesFilter, correct
from service.core.prices import PriceSeries, horizon_prices
from service.core.series import SLOT_S
from service.io.params_json import ParamsFileError, read_params
from service.io.timeseries import (
    SeriesFormatError,
    format_time,
    parse_time,
    read_forecast_csv,
    read_series_csv,
)


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "plan",
        help="plan the heating 24 h ahead from a parameter set, recent data and a forecast",
        description=(
            "Filters RECENT.csv with the Kalman predictor to the state at TIME (the row at TIME "
            "carries its measurement; its q_heat_w is what the plan decides), then solves the MPC."
        ),
    )
    parser.add_argument("--params", type=Path, required=True, help="parameter-set JSON")
    parser.add_argument("--data", type=Path, required=True, help="recent time-series CSV")
    parser.add_argument(
        "--forecast", type=Path, help="forecast CSV (time,t_out_c,ghi_wm2[,q_int_w]) from TIME on"
    )
    parser.add_argument(
        "--prices",
        type=Path,
        metavar="FILE",
        help="price CSV (time,price_per_kwh): plan for cost where a price is known",
    )
    parser.add_argument("--at", help="the slot to plan from (RFC 3339); default: the last row")
    parser.add_argument("--out", type=Path, required=True, help="plan JSON to write")
    parser.add_argument(
        "--time-zone", type=_time_zone, default="Europe/Oslo", help="the house's time zone (IANA)"
    )
    parser.add_argument("--q-max-w", type=float, default=3220.0, help="heating power limit (W)")
    parser.set_defaults(run=run)


def _time_zone(name: str) -> str:
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        ZoneInfo(name)
    except (ZoneInfoNotFoundError, ValueError):
        raise argparse.ArgumentTypeError(
            f"{name!r} is not an IANA time zone such as Europe/Oslo"
        ) from None
    return name


def read_prices_option(path: Path) -> PriceSeries:
    """The ``--prices FILE`` of ``plan``, ``demo`` and ``experiment paper``; a bad file exits 2."""
    from service.io.prices_csv import read_prices_csv

    try:
        return read_prices_csv(path)
    except (OSError, SeriesFormatError, ValueError) as err:
        raise CommandError(f"--prices: {path}: {err}") from err


def run(args: argparse.Namespace) -> int:
    from service.core.mpc import MPC, MPCSettings  # here: cvxpy takes seconds to import

    try:
        params, meta = read_params(args.params)
    except (OSError, ParamsFileError) as err:
        raise CommandError(f"{args.params}: {err}") from err
    try:
        recent = read_series_csv(args.data)
    except (OSError, SeriesFormatError) as err:
        raise CommandError(f"{args.data}: {err}") from err
    forecast = None
    if args.forecast is not None:
        try:
            forecast = read_forecast_csv(args.forecast)
        except (OSError, SeriesFormatError, ValueError) as err:
            raise CommandError(f"{args.forecast}: {err}") from err
    prices = None if args.prices is None else read_prices_option(args.prices)
    if not args.q_max_w > 0:
        raise CommandError(f"--q-max-w: must be positive, got {args.q_max_w}")

    at_s = int(recent.time_s[-1])
    if args.at is not None:
        try:
            at_s = parse_time(args.at)
        except ValueError as err:
            raise CommandError(f"--at: {err}") from err
    k = (at_s - int(recent.time_s[0])) // SLOT_S
    if at_s % SLOT_S or not 0 <= k < len(recent):
        raise CommandError(
            f"--at: {format_time(at_s)} must be a slot of {args.data} "
            f"({format_time(int(recent.time_s[0]))} to {format_time(int(recent.time_s[-1]))})"
        )
    history = recent.slice(0, k + 1)
    measured = np.flatnonzero(np.isfinite(history.y[:k]))
    if measured.size == 0:
        raise CommandError(f"{args.data}: no t_in_c measurement before {format_time(at_s)}")
    model = params.discretise()
    te0 = estimate_te0(params, history.slice(0, k))
    y0 = float(history.y[measured[0]])
    before = SeriesFilter(history.y[:k], history.u[:k]).run(model, np.array([y0, te0]))
    x_filt, _ = correct(before.x_pred[-1], float(history.y[k]), model)

    settings = MPCSettings(q_max_w=args.q_max_w)
    inputs = build_inputs(
        at_s,
        settings.horizon,
        time_zone=args.time_zone,
        schedule=ComfortSchedule(),
        forecast=forecast,
        history=history,
    )
    if prices is not None:
        price = horizon_prices(prices, slot_starts(at_s, settings.horizon))
        if np.isfinite(price).any():
            inputs = replace(inputs, price_per_kwh=price)
    version = meta.get("version")  # a set downloaded from the service carries its number
    number = version if isinstance(version, int) and not isinstance(version, bool) else None
    plan = MPC(params, settings, version=number).solve(x_filt, inputs)
    fields = plan.as_dict().items()
    text = (
        "{\n"
        + ",\n".join(f"  {json.dumps(k)}: {json.dumps(v, allow_nan=False)}" for k, v in fields)
        + "\n}"
    )
    write_atomically(args.out, lambda path: path.write_text(text + "\n", encoding="utf-8"))
    print(
        f"{plan.status}: {plan.command_w:.0f} W now; {plan.energy_kwh:.2f} kWh and "
        f"{plan.discomfort_kh:.3f} Kh planned over 24 h from {format_time(at_s)}"
        + ("" if plan.cost is None else f", costing {plan.cost:.2f}")
        + (f" (fallbacks: {', '.join(plan.fallbacks)})" if plan.fallbacks else "")
    )
    print(f"wrote {args.out}")
    return EXIT_OK
