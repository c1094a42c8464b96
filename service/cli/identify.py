"""``heatmpc identify DATA.csv --out P.json``: two-stage identification of a 3R2C model."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from service.cli.common import EXIT_OK, CommandError, write_atomically
from service.core.identify import OBJECTIVES, IdentificationError, identify
from service.core.model import PHYSICAL, UNITS
from service.io.params_json import ParamsFileError, read_params, write_params
from service.io.timeseries import SeriesFormatError, format_time, read_series_csv


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "identify",
        help="fit a 3R2C model to a time-series CSV",
        description="Particle swarm, then a least-squares polish of the prediction error.",
    )
    parser.add_argument("data", type=Path, help="time-series CSV (time,t_in_c,t_out_c,...)")
    parser.add_argument("--out", type=Path, required=True, help="parameter-set JSON to write")
    parser.add_argument(
        "--only",
        help="comma-separated parameters to fit (e.g. Ai), the others held at --init",
    )
    parser.add_argument("--init", type=Path, help="starting parameter set (JSON)")
    parser.add_argument("--objective", choices=OBJECTIVES, default="one_step")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the swarm")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    try:
        series = read_series_csv(args.data)
    except (OSError, SeriesFormatError) as err:
        raise CommandError(f"{args.data}: {err}") from err
    init = None
    if args.init is not None:
        try:
            init, _ = read_params(args.init)
        except (OSError, ParamsFileError) as err:
            raise CommandError(f"{args.init}: {err}") from err
    only = [name.strip() for name in args.only.split(",")] if args.only else None
    try:
        result = identify(series, objective=args.objective, only=only, init=init, seed=args.seed)
    except IdentificationError as err:
        raise CommandError(str(err)) from err
    metadata = {
        "fit": result.fit.as_dict(),
        "training": {
            "file": str(args.data),
            "start": format_time(int(series.time_s[0])),
            "end": format_time(int(series.time_s[-1]) + 900),
            "rows": len(series),
        },
    }
    write_atomically(args.out, lambda path: write_params(path, result.params, metadata))
    fit = result.fit
    print(
        f"identified {len(fit.estimated)} unknowns on {fit.samples} samples in {fit.time_s:.2f} s"
    )
    for name in PHYSICAL:
        mark = "  (at a bound of the search)" if name in fit.at_bounds else ""
        print(f"  {name:6s} {getattr(result.params, name):10.4g} {UNITS[name]}{mark}")
    k1, k2 = result.params.gain
    print(f"  K      [{k1:.4f}, {k2:.4f}]")
    print(f"RMSE one step: {fit.rmse_one_step_c:.3f} K, over 24 h ahead: {fit.rmse_24h_c:.3f} K")
    print(f"wrote {args.out}")
    return EXIT_OK
