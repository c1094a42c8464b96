import json
import logging
import sys

from service.observability.logs import JsonFormatter, log_step


def test_a_control_step_is_one_line_with_its_fields_in_both_formats(caplog):
    with caplog.at_level(logging.INFO, logger="heatmpc.step"):
        log_step("h1", "2026-01-15T06:45:00+00:00", "optimal", 1234.4, 2.345, 0.0123)
        log_step("h2", "2026-01-15T06:45:00+00:00", "manual", None, None, None)
    first, second = caplog.records
    assert first.getMessage() == (
        "house h1 slot 2026-01-15T06:45:00+00:00: optimal, command 1234 W, "
        "ErrorS 2.35 K, solved in 0.0123 s"
    )
    assert "command - W, ErrorS - K" in second.getMessage()
    entry = json.loads(JsonFormatter().format(first))
    assert entry["logger"] == "heatmpc.step" and entry["level"] == "INFO"
    assert entry["message"] == first.getMessage()
    assert {k: entry[k] for k in ("house", "status", "command_w", "error_s", "solve_time_s")} == {
        "house": "h1",
        "status": "optimal",
        "command_w": 1234.4,
        "error_s": 2.345,
        "solve_time_s": 0.0123,
    }


def test_an_exception_is_kept_in_the_json_line():
    try:
        raise ValueError("bad")
    except ValueError:
        record = logging.LogRecord("x", logging.ERROR, __file__, 1, "failed", None, sys.exc_info())
    entry = json.loads(JsonFormatter().format(record))
    assert entry["message"] == "failed" and "ValueError: bad" in entry["exception"]
