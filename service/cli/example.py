"""``heatmpc example-data --out DATA.csv``: training data from the project's example house."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from service.cli.common import EXIT_OK, CommandError, write_atomically
from service.io.params_json import write_params
from service.io.timeseries import write_series_csv


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "example-data",
        help="write example training data from a simulated 3R2C house",
        description=(
            "A passive house of known parameters under a safety-limited PRBS, with synthetic "
            "Oslo-like weather, process and sensor noise. Seeded: the same seed, the same file."
        ),
    )
    parser.add_argument("--out", type=Path, required=True, help="time-series CSV to write")
    parser.add_argument("--days", type=float, default=14.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--truth", type=Path, help="also write the true parameter set (JSON)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from service.core.model import EXAMPLE_HOUSE
    from service.sim.rc_plant import example_series

    if not 2 <= args.days <= 366:
        raise CommandError(f"--days: choose between 2 and 366, got {args.days:g}")
    series = example_series(args.days, args.seed)
    write_atomically(args.out, lambda path: write_series_csv(path, series))
    print(f"wrote {len(series)} slots ({args.days:g} days) to {args.out}")
    if args.truth is not None:
        meta = {"source": "the example house of heatmpc example-data"}
        write_atomically(args.truth, lambda path: write_params(path, EXAMPLE_HOUSE, meta))
        print(f"wrote the true parameters to {args.truth}")
    return EXIT_OK
