"""Property-based: every input parses or is refused with a clear error, and never half-stored.

The CSV reader, the REST sample validation (with what it stores), and the
Zenoh payload decoder, each fed by Hypothesis with text built from the
grammar of the valid input, bent at random.
"""

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.api.app import create_app
from service.bus.ingress import decode_payload
from service.io.timeseries import SeriesFormatError, parse_time, read_series_csv
from service.schemas.bus import ForecastMessage, MeasurementMessage
from service.schemas.common import MAX_BATCH, from_s
from service.settings import Settings

START = 1763856000
HEADER = ["time", "t_in_c", "t_out_c", "ghi_wm2", "q_heat_w", "q_int_w"]

times = st.integers(0, 96 * 3).map(lambda k: from_s(START + 900 * k).isoformat())
odd_times = st.sampled_from(["2025-11-23T00:07:00Z", "2025-11-23T00:15:00", "yesterday", "", "0"])
numbers = st.floats(-100, 5000, allow_nan=False).map(lambda v: f"{v:.3f}")
odd_numbers = st.sampled_from(["", "nan", "inf", "abc", "1e999", "-", "1,5", "true"])
cells = st.one_of(numbers, numbers, numbers, odd_numbers)
header = st.one_of(
    st.just(HEADER),
    st.permutations(HEADER),
    st.lists(st.sampled_from([*HEADER, "colour", ""]), min_size=1, max_size=7),
)


@st.composite
def csv_text(draw):
    columns = draw(header)
    rows = draw(
        st.lists(
            st.lists(
                st.one_of(times, odd_times, cells), min_size=len(columns), max_size=len(columns)
            ),
            max_size=12,
        )
    )
    lines = [",".join(columns), *(",".join(r) for r in rows)]
    if draw(st.booleans()):
        lines.insert(draw(st.integers(0, len(lines))), draw(st.text(max_size=20)))
    return "\n".join(lines) + "\n"


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(text=csv_text())
def test_the_csv_reader_reads_or_names_line_and_column(tmp_path, text):
    path = tmp_path / "data.csv"
    path.write_text(text, encoding="utf-8")
    refused: SeriesFormatError | None = None
    try:
        series = read_series_csv(path)
    except SeriesFormatError as err:  # any other exception fails the test
        refused = err
    if refused is not None:
        assert refused.line is not None and f"line {refused.line}" in str(refused)
        return
    assert len(series) >= 1
    assert np.all(np.diff(series.time_s) == 900)  # on the grid, in order


def sample_row():
    return st.fixed_dictionaries(
        {"time": st.one_of(times, times, odd_times, st.integers())},
        optional={
            "t_in_c": st.one_of(st.floats(-50, 80), st.none(), st.booleans(), st.text(max_size=3)),
            "t_out_c": st.one_of(st.floats(-70, 70), st.just("NaN")),
            "ghi_wm2": st.floats(-10, 2000),
            "q_heat_w": st.one_of(st.floats(-10, 2e5), st.none()),
            "colour": st.just("blue"),
        },
    )


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    path = tmp_path_factory.mktemp("props") / "heatmpc.db"
    settings_ = Settings(db_url=f"sqlite:///{path}", zenoh_enabled=False, clock="sim")
    with TestClient(create_app(settings_)) as client:
        assert client.post("/api/v1/houses", json={"id": "h1"}).status_code == 201
        client.patch("/api/v1/houses/h1", json={"mode": "shadow"})
        yield client


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(rows=st.lists(sample_row(), min_size=1, max_size=6))
def test_a_sample_batch_is_stored_whole_or_refused_with_the_row_and_field_and_nothing_stored(
    api, rows
):
    before = api.get("/api/v1/houses/h1/samples").json()
    response = api.post("/api/v1/houses/h1/samples", json={"samples": rows})
    after = api.get("/api/v1/houses/h1/samples").json()
    assert response.status_code in (200, 422), response.text
    if response.status_code == 422:
        assert after == before  # nothing of a refused batch
        loc = response.json()["detail"][0]["loc"]
        assert loc[:2] == ["body", "samples"]
        assert len(loc) == 2 or isinstance(loc[2], int)  # the row, when one is to blame
        return
    stored = {parse_time(s["time"]) for s in after}
    assert {parse_time(row["time"]) for row in rows} <= stored  # every row of the batch


def payloads():
    measurement = st.builds(
        lambda house, rows: {"schema_version": 1, "house": house, "samples": rows},
        st.sampled_from(["h1", "h2", "", "H1"]),
        st.lists(sample_row(), max_size=3),
    )
    forecast = st.builds(
        lambda house, times_: {
            "house": house,
            "forecast": [{"time": t, "t_out_c": 1.0} for t in times_],
        },
        st.sampled_from(["h1", "h2"]),
        st.lists(times, max_size=3),
    )
    as_json = st.one_of(measurement, forecast).map(json.dumps).map(str.encode)
    return st.one_of(as_json, as_json, st.binary(max_size=40), st.just(b""), st.just(b"{}"))


@settings(max_examples=400, deadline=None)
@given(kind=st.sampled_from(["measurements", "forecast"]), payload=payloads())
def test_a_zenoh_payload_decodes_or_is_dropped_with_a_reason_never_an_exception(kind, payload):
    message, why = decode_payload(kind, f"heatmpc/h1/{kind}", payload, MAX_BATCH)
    assert (message is None) != (why is None)
    if message is not None:
        assert message.house == "h1"  # a payload for another house never passes
        assert isinstance(
            message, MeasurementMessage if kind == "measurements" else ForecastMessage
        )
    else:
        assert why
