"""Read and write parameter sets as JSON, in the format of docs/design.md.

    {"Ci": …, "Ce": …, "UAie": …, "UAea": …, "UAinf": …, "Ai": …, "Ae": …,
     "K": [k1, k2], "dt_h": 0.25, "units": {…}, "fit": {…}, "training": {…}}

The seven physical parameters are required; ``K`` may be left out (it is
then derived from the default noise model, see :mod:`service.core.model`);
everything else is metadata, kept as it is.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from service.core.model import PHYSICAL, UNITS, ParameterError, Params3R2C

SCHEMA_VERSION = 1


class ParamsFileError(ValueError):
    """A parameter-set document that cannot be read."""


def params_from_dict(doc: dict[str, Any]) -> tuple[Params3R2C, dict[str, Any]]:
    """The parameter set of a JSON document and its metadata (everything else)."""
    if not isinstance(doc, dict):
        raise ParamsFileError(f"expected a JSON object, got {type(doc).__name__}")
    missing = [name for name in PHYSICAL if name not in doc]
    if missing:
        raise ParamsFileError(f"missing parameter(s): {', '.join(missing)}")
    values: dict[str, float] = {}
    for name in PHYSICAL:
        value = doc[name]
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise ParamsFileError(f"{name}: expected a finite number, got {value!r}")
        values[name] = float(value)
    gain = doc.get("K")
    if gain is not None and (
        not isinstance(gain, list)
        or len(gain) != 2
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in gain)
    ):
        raise ParamsFileError(f"K: expected a list of two numbers, got {gain!r}")
    dt_h = doc.get("dt_h", 0.25)
    if isinstance(dt_h, bool) or not isinstance(dt_h, int | float):
        raise ParamsFileError(f"dt_h: expected a number of hours, got {dt_h!r}")
    try:
        params = Params3R2C(
            **values, K=None if gain is None else (float(gain[0]), float(gain[1])), dt_h=float(dt_h)
        )
    except ParameterError as err:
        raise ParamsFileError(str(err)) from err
    metadata = {k: v for k, v in doc.items() if k not in (*PHYSICAL, "K", "dt_h")}
    if gain is None:
        metadata["K_source"] = "derived from the default noise model"
    return params, metadata


def params_to_dict(params: Params3R2C, metadata: dict[str, Any] | None = None) -> dict[str, Any]:
    doc: dict[str, Any] = {"schema_version": SCHEMA_VERSION, **params.as_dict(), "units": UNITS}
    for key, value in (metadata or {}).items():
        if key not in doc:
            doc[key] = value
    return doc


def read_params(path: str | Path) -> tuple[Params3R2C, dict[str, Any]]:
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ParamsFileError(f"not valid JSON: {err}") from err
    return params_from_dict(doc)


def write_params(
    path: str | Path, params: Params3R2C, metadata: dict[str, Any] | None = None
) -> None:
    text = json.dumps(params_to_dict(params, metadata), indent=2, allow_nan=False)
    Path(path).write_text(text + "\n", encoding="utf-8")
