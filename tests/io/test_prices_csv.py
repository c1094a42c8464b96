"""The price file: ``time,price_per_kwh``, errors that name the line and the column."""

import numpy as np
import pytest

from service.io.prices_csv import read_prices_csv
from service.io.timeseries import SeriesFormatError


def write(tmp_path, text):
    path = tmp_path / "prices.csv"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_price_file_is_read_as_a_step_function(tmp_path):
    path = write(
        tmp_path,
        "time,price_per_kwh,area\n"
        "2025-12-01T00:00:00+01:00,0.81,NO1\n"
        "2025-12-01T01:00:00+01:00,-0.02,NO1\n",
    )
    prices = read_prices_csv(path)
    np.testing.assert_array_equal(prices.time_s, [1764543600, 1764547200])
    np.testing.assert_array_equal(prices.price_per_kwh, [0.81, -0.02])
    assert prices.at(np.array([1764543600 + 2700]))[0] == 0.81


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("time,price\n2025-12-01T00:00:00Z,1\n", "line 1"),
        ("time,price_per_kwh\n2025-12-01T00:00:00Z,cheap\n", "line 2, column 'price_per_kwh'"),
        ("time,price_per_kwh\n2025-12-01T00:00:00Z,1\n2025-12-01T00:00:00Z,2\n", "line 3"),
        ("time,price_per_kwh\n2025-12-01T00:00:00,1\n", "line 2, column 'time'"),
        ("time,price_per_kwh\n2025-12-01T00:00:00Z,\n", "line 2, column 'price_per_kwh'"),
        ("time,price_per_kwh\n2025-12-01T00:00:00Z,nan\n", "line 2, column 'price_per_kwh'"),
        ("time,price_per_kwh\n", "line 2"),
    ],
)
def test_a_bad_price_file_names_where(tmp_path, text, where):
    with pytest.raises(SeriesFormatError, match=where):
        read_prices_csv(write(tmp_path, text))
