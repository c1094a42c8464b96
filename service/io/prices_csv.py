"""Read a price file, ``time,price_per_kwh``: the price of a kWh from each time on.

``time`` is RFC 3339 with its offset, rows strictly increasing; each price
holds until the next row's time (the last for the spacing before it), as
the day-ahead market's hourly prices do (:class:`~service.core.prices.PriceSeries`).
An empty cell, a text that is not a number, NaN or an infinite value is an
error that names the line and the column; negative prices are prices.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from service.core.prices import PriceSeries
from service.io.timeseries import SeriesFormatError, _number, _timed_rows

PRICE_COLUMNS = ("time", "price_per_kwh")


def read_prices_csv(path: str | Path) -> PriceSeries:
    """Read a price CSV; raises :class:`~service.io.timeseries.SeriesFormatError`."""
    times: list[int] = []
    prices: list[float] = []
    with open(path, newline="", encoding="utf-8-sig") as handle:
        for line, moment, row, index in _timed_rows(
            csv.reader(handle), PRICE_COLUMNS, ("price_per_kwh",)
        ):
            cell = row[index["price_per_kwh"]].strip()
            if cell == "":
                raise SeriesFormatError("is empty", line, "price_per_kwh")
            times.append(moment)
            prices.append(_number(cell, line, "price_per_kwh"))
    if not times:
        raise SeriesFormatError("the file has a header but no rows", 2)
    return PriceSeries(time_s=np.array(times, dtype=np.int64), price_per_kwh=np.array(prices))
