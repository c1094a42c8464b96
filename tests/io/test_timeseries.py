import numpy as np
import pytest

from service.io.timeseries import SeriesFormatError, read_series_csv, write_series_csv
from service.sim.rc_plant import example_series

HEADER = "time,t_in_c,t_out_c,ghi_wm2,q_heat_w,q_int_w\n"


def write(tmp_path, text):
    path = tmp_path / "data.csv"
    path.write_text(text)
    return path


def test_round_trip_keeps_the_series(tmp_path):
    series = example_series(2.0, seed=2)
    path = tmp_path / "out.csv"
    write_series_csv(path, series)
    back = read_series_csv(path)
    np.testing.assert_array_equal(back.time_s, series.time_s)
    np.testing.assert_allclose(back.t_in_c, series.t_in_c, atol=5e-5)
    np.testing.assert_allclose(back.q_heat_w, series.q_heat_w, atol=5e-3)


def test_offsets_are_converted_to_utc_and_optional_columns_default(tmp_path):
    path = write(
        tmp_path,
        "time,t_in_c,t_out_c,q_heat_w,comment\n"
        "2025-11-23T01:00:00+01:00,20.0,3.0,500,a\n"
        "2025-11-23t00:15:00.000z,20.1,3.1,0,b\n",  # RFC 3339 allows lower case
    )
    series = read_series_csv(path)
    assert list(series.time_s) == [1763856000, 1763856900]
    assert list(series.ghi_wm2) == [0.0, 0.0]
    assert list(series.q_int_w) == [0.0, 0.0]


def test_missing_slots_become_gaps_without_measurement(tmp_path):
    path = write(
        tmp_path,
        HEADER
        + "2025-11-23T00:00:00Z,20.0,2.0,0,1000,300\n"
        + "2025-11-23T00:15:00Z,,3.0,0,1000,300\n"
        + "2025-11-23T01:00:00Z,21.0,5.0,100,0,400\n",
    )
    series = read_series_csv(path)
    assert len(series) == 5
    assert np.isnan(series.t_in_c[1:4]).all()
    np.testing.assert_allclose(series.t_out_c, [2.0, 3.0, 3 + 2 / 3, 4 + 1 / 3, 5.0])
    np.testing.assert_allclose(series.q_heat_w, [1000, 1000, 1000, 1000, 0])


@pytest.mark.parametrize(
    ("rows", "line", "column", "reason"),
    [
        ("2025-11-23T00:00:00Z,20,abc,0,0,0\n", 2, "t_out_c", "'abc' is not a number"),
        ("2025-11-23T00:00:00Z,20,nan,0,0,0\n", 2, "t_out_c", "not a finite number"),
        ("2025-11-23T00:00:00Z,inf,1,0,0,0\n", 2, "t_in_c", "not a finite number"),
        ("2025-11-23T00:00:00Z,20,1,0,,0\n", 2, "q_heat_w", "is empty"),
        ("2025-11-23T00:00:00,20,1,0,0,0\n", 2, "time", "has no UTC offset"),
        ("2025-11-23T00:07:00Z,20,1,0,0,0\n", 2, "time", "not on the 15-min grid"),
        ("yesterday,20,1,0,0,0\n", 2, "time", "not an RFC 3339 time"),
        ("2025-11-23T00:00Z,20,1,0,0,0\n", 2, "time", "not an RFC 3339 time"),
        ("20251123T000000Z,20,1,0,0,0\n", 2, "time", "not an RFC 3339 time"),
        ("2025-11-23T25:00:00Z,20,1,0,0,0\n", 2, "time", "not a valid time"),
        (
            "2025-11-23T00:15:00Z,20,1,0,0,0\n2025-11-23T00:00:00Z,20,1,0,0,0\n",
            3,
            "time",
            "times must increase",
        ),
        ("2025-11-23T00:00:00Z,20,1\n", 2, "ghi_wm2", "has 3 fields"),
    ],
)
def test_bad_rows_are_refused_with_line_and_column(tmp_path, rows, line, column, reason):
    with pytest.raises(SeriesFormatError, match=reason) as caught:
        read_series_csv(write(tmp_path, HEADER + rows))
    assert caught.value.line == line
    assert caught.value.column == column
    assert f"line {line}, column '{column}'" in str(caught.value)


def test_a_missing_required_column_is_named(tmp_path):
    with pytest.raises(SeriesFormatError, match="missing required column.*t_out_c"):
        read_series_csv(write(tmp_path, "time,t_in_c,q_heat_w\n2025-11-23T00:00:00Z,20,0\n"))


def test_an_empty_file_is_refused(tmp_path):
    with pytest.raises(SeriesFormatError, match="empty"):
        read_series_csv(write(tmp_path, ""))
    with pytest.raises(SeriesFormatError, match="no rows"):
        read_series_csv(write(tmp_path, HEADER))


def test_a_csv_saved_by_a_spreadsheet_with_a_bom_reads_as_any_other(tmp_path):
    path = tmp_path / "data.csv"
    path.write_bytes(
        "\ufefftime,t_in_c,t_out_c,q_heat_w\n2025-11-23T00:00:00Z,20.0,3.0,500\n".encode()
    )
    assert list(read_series_csv(path).t_in_c) == [20.0]


def test_a_csv_with_semicolons_is_refused_with_a_hint_at_the_separator(tmp_path):
    path = write(tmp_path, "time;t_in_c;t_out_c;q_heat_w\n2025-11-23T00:00:00Z;20,0;3,0;500\n")
    with pytest.raises(SeriesFormatError, match="separated by ';'"):
        read_series_csv(path)
