"""Log lines for people (``text``) and for collectors (``json``, one object a line).

The service's events that an operator follows carry their fields as
``extra`` on the record: a control step (house, slot, status, command,
ErrorS, solve time) and a job (house, job, outcome, reason). The text
format shows them in the message; the JSON format also gives each as a key.
"""

from __future__ import annotations

import json
import logging
import sys
from datetime import UTC, datetime
from typing import Any, Literal

LogFormat = Literal["text", "json"]
LOG_FORMATS: tuple[LogFormat, ...] = ("text", "json")
TEXT_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
# The attributes every LogRecord has: anything else on a record came as ``extra``.
_STANDARD = set(vars(logging.LogRecord("", 0, "", 0, "", None, None))) | {"message", "asctime"}

step_log = logging.getLogger("heatmpc.step")
job_log = logging.getLogger("heatmpc.job")


class JsonFormatter(logging.Formatter):
    """``{"time", "level", "logger", "message", …extra fields, "exception"?}`` on one line."""

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, Any] = {
            "time": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
        }
        entry.update({k: v for k, v in vars(record).items() if k not in _STANDARD})
        if record.exc_info:
            entry["exception"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


def configure_logging(log_format: LogFormat = "text", *, verbose: bool = False) -> None:
    """The root logger on stderr in ``log_format``; uvicorn's loggers propagate to it."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        JsonFormatter() if log_format == "json" else logging.Formatter(TEXT_FORMAT)
    )
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, handlers=[handler])
    logging.getLogger("httpx").setLevel(logging.WARNING)


def log_step(
    house_id: str,
    slot: str,
    status: str,
    command_w: float | None,
    error_s: float | None,
    solve_time_s: float | None,
) -> None:
    """One line per control step; ``slot`` as ISO 8601, the command in W, ErrorS in K."""

    def shown(value: float | None, digits: int) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    step_log.info(
        "house %s slot %s: %s, command %s W, ErrorS %s K, solved in %s s",
        house_id,
        slot,
        status,
        shown(command_w, 0),
        shown(error_s, 2),
        shown(solve_time_s, 4),
        extra={
            "house": house_id,
            "slot": slot,
            "status": status,
            "command_w": command_w,
            "error_s": error_s,
            "solve_time_s": solve_time_s,
        },
    )


def log_job(house_id: str, job_id: int, outcome: str, reason: str) -> None:
    """One line per finished job: its outcome and why."""
    job_log.info(
        "house %s job %d: %s (%s)",
        house_id,
        job_id,
        outcome,
        reason,
        extra={"house": house_id, "job": job_id, "outcome": outcome, "reason": reason},
    )
