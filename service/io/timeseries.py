"""Read and write the time-series CSV of docs/design.md.

    time,t_in_c,t_out_c,ghi_wm2,q_heat_w,q_int_w

``time`` is RFC 3339 with its offset (``Z`` or ``+01:00``), converted to UTC
and on the 15-min grid; rows strictly increasing in time. ``t_in_c``,
``t_out_c`` and ``q_heat_w`` are required columns, ``ghi_wm2`` and
``q_int_w`` default to 0 when the column is absent; extra columns are
ignored. An empty ``t_in_c`` cell is a slot without a measurement; an empty
cell elsewhere, a text that is not a number, NaN or an infinite value is an
error that names the line and the column.

Missing slots (a jump in time) become rows without a measurement, with the
weather interpolated linearly across the gap and the heating power and
internal gains held at the last row's value, so that the predictor can run
open loop through them.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterable, Iterator, Sequence
from datetime import datetime
from pathlib import Path

import numpy as np

from service.core.horizon import Forecast
from service.core.localtime import format_time as format_time  # the CSV's time column
from service.core.series import COLUMNS, SLOT_S, Series

REQUIRED = ("time", "t_in_c", "t_out_c", "q_heat_w")
DEFAULTS = {"ghi_wm2": 0.0, "q_int_w": 0.0}
HELD_OVER_GAPS = ("q_heat_w", "q_int_w")
RFC3339 = re.compile(
    r"^\d{4}-\d{2}-\d{2}[Tt ]\d{2}:\d{2}:\d{2}(?:\.\d+)?(?P<offset>[Zz]|[+-]\d{2}:\d{2})?$"
)
"""RFC 3339's date-time (section 5.6), its offset left optional so that its absence is named."""


class SeriesFormatError(ValueError):
    """A CSV that cannot be read; ``line`` and ``column`` say where (1-based line)."""

    def __init__(self, message: str, line: int | None = None, column: str | None = None):
        where = ", ".join(
            part
            for part in (f"line {line}" if line else "", f"column {column!r}" if column else "")
            if part
        )
        super().__init__(f"{where}: {message}" if where else message)
        self.line = line
        self.column = column


def parse_time(text: str) -> int:
    """UTC seconds of an RFC 3339 time; one without its offset is refused.

    Only RFC 3339: ISO 8601's other forms (``20251101T0000Z``, a week date,
    minutes without seconds) are refused, as everywhere in the service.
    """
    found = RFC3339.match(text.strip())
    if found is None:
        raise ValueError(f"{text!r} is not an RFC 3339 time such as 2025-11-01T00:00:00Z")
    if found["offset"] is None:
        raise ValueError(f"{text!r} has no UTC offset (write it as ...Z or ...+01:00)")
    try:
        moment = datetime.fromisoformat(found[0].upper())
    except ValueError as err:
        raise ValueError(f"{text!r} is not a valid time ({err})") from err
    return int(moment.timestamp())


def _number(text: str, line: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise SeriesFormatError(f"{text!r} is not a number", line, column) from None
    if not math.isfinite(value):
        raise SeriesFormatError(f"{text!r} is not a finite number", line, column)
    return value


def read_series_csv(path: str | Path) -> Series:
    """Read a CSV file into a :class:`Series`; raises :class:`SeriesFormatError`."""
    with open(path, newline="", encoding="utf-8-sig") as handle:  # a spreadsheet's BOM too
        return parse_series_rows(csv.reader(handle))


def _timed_rows(
    rows: Iterable[list[str]], required: Sequence[str], columns: Sequence[str]
) -> Iterator[tuple[int, int, list[str], dict[str, int]]]:
    """``(line, UTC seconds, row, column index)`` of each non-empty row, times increasing.

    Checks the header for ``required`` columns and each row's field count and
    time; ``columns`` are the value columns the caller may read.
    """
    iterator = iter(rows)
    try:
        header = [name.strip() for name in next(iterator)]
    except StopIteration:
        raise SeriesFormatError("the file is empty; expected a header line", 1) from None
    missing = [name for name in required if name not in header]
    if missing:
        hint = ""
        if len(header) == 1 and ";" in header[0]:
            hint = " (the columns are separated by ';': save the file with ',' as the separator)"
        raise SeriesFormatError(
            f"missing required column(s) {', '.join(missing)}; the header has "
            f"{', '.join(header)}{hint}",
            1,
        )
    index = {name: header.index(name) for name in ("time", *columns) if name in header}
    previous: int | None = None
    for line, row in enumerate(iterator, start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) < len(header):
            raise SeriesFormatError(
                f"has {len(row)} fields, the header has {len(header)}", line, header[len(row)]
            )
        try:
            moment = parse_time(row[index["time"]])
        except ValueError as err:
            raise SeriesFormatError(str(err), line, "time") from None
        if previous is not None and moment <= previous:
            raise SeriesFormatError(
                f"{row[index['time']]!r} does not come after the previous row's "
                f"{format_time(previous)}: times must increase",
                line,
                "time",
            )
        previous = moment
        yield line, moment, row, index


def parse_series_rows(rows: Iterable[list[str]]) -> Series:
    """Parse CSV rows (the header first) into a :class:`Series`."""
    times: list[int] = []
    values: dict[str, list[float]] = {name: [] for name in COLUMNS}
    for line, moment, row, index in _timed_rows(rows, REQUIRED, COLUMNS):
        if moment % SLOT_S:
            raise SeriesFormatError(
                f"{row[index['time']]!r} is not on the 15-min grid (:00, :15, :30, :45)",
                line,
                "time",
            )
        times.append(moment)
        for name in COLUMNS:
            if name not in index:
                values[name].append(DEFAULTS[name])
                continue
            cell = row[index[name]].strip()
            if name == "t_in_c" and cell == "":
                values[name].append(math.nan)
            elif cell == "":
                raise SeriesFormatError("is empty", line, name)
            else:
                values[name].append(_number(cell, line, name))
    if not times:
        raise SeriesFormatError("the file has a header but no rows", 2)
    return _on_grid(np.array(times, dtype=np.int64), {k: np.array(v) for k, v in values.items()})


def _on_grid(times: np.ndarray, columns: dict[str, np.ndarray]) -> Series:
    slots = (times - times[0]) // SLOT_S
    n = int(slots[-1]) + 1
    grid = times[0] + SLOT_S * np.arange(n, dtype=np.int64)
    if n == times.shape[0]:
        return Series(time_s=grid, **columns)
    filled: dict[str, np.ndarray] = {}
    for name, column in columns.items():
        if name == "t_in_c":
            out = np.full(n, np.nan)
            out[slots] = column
        elif name in HELD_OVER_GAPS:
            out = column[np.searchsorted(slots, np.arange(n), side="right") - 1]
        else:
            out = np.interp(np.arange(n), slots, column)
        filled[name] = out
    return Series(time_s=grid, **filled)


def write_series_csv(path: str | Path, series: Series) -> None:
    """Write a :class:`Series` in the CSV format; a missing ``t_in_c`` is an empty cell."""
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["time", *COLUMNS])
        for k in range(len(series)):
            t_in = series.t_in_c[k]
            writer.writerow(
                [
                    format_time(int(series.time_s[k])),
                    "" if math.isnan(t_in) else f"{t_in:.4f}",
                    f"{series.t_out_c[k]:.3f}",
                    f"{series.ghi_wm2[k]:.2f}",
                    f"{series.q_heat_w[k]:.2f}",
                    f"{series.q_int_w[k]:.2f}",
                ]
            )


FORECAST_REQUIRED = ("time", "t_out_c", "ghi_wm2")


def read_forecast_csv(path: str | Path) -> Forecast:
    """Read a forecast CSV, ``time,t_out_c,ghi_wm2[,q_int_w]``, times increasing.

    Times need not be on the slot grid (the MPC resamples); an empty or
    non-finite value is an error that names the line and the column.
    """
    optional = ("q_int_w",)
    times: list[int] = []
    values: dict[str, list[float]] = {}
    with open(path, newline="", encoding="utf-8-sig") as handle:
        rows = _timed_rows(csv.reader(handle), FORECAST_REQUIRED, ("t_out_c", "ghi_wm2", *optional))
        for line, moment, row, index in rows:
            times.append(moment)
            for name in index:
                if name == "time":
                    continue
                cell = row[index[name]].strip()
                if cell == "":
                    raise SeriesFormatError("is empty", line, name)
                values.setdefault(name, []).append(_number(cell, line, name))
    if not times:
        raise SeriesFormatError("the file has a header but no rows", 2)
    return Forecast(
        time_s=np.array(times, dtype=np.int64),
        t_out_c=np.array(values["t_out_c"]),
        ghi_wm2=np.array(values["ghi_wm2"]),
        q_int_w=np.array(values["q_int_w"]) if "q_int_w" in values else None,
    )
