"""What every message shares: the strict base, RFC 3339 times, house ids, the batch limit."""

from __future__ import annotations

import math
from datetime import UTC, datetime
from typing import Annotated

from pydantic import AfterValidator, AwareDatetime, BaseModel, BeforeValidator, ConfigDict, Field

from service.io.timeseries import RFC3339

SCHEMA_VERSION = 1
MAX_BATCH = 20_000
"""Samples in one REST batch or Zenoh message at most (``max_batch``), by default."""

HouseId = Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_-]{0,63}$", examples=["house-1"])]


def _finite(value: float | None) -> float | None:
    if value is not None and not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


def _on_grid(moment: datetime) -> datetime:
    utc = moment.astimezone(UTC)
    if utc.second or utc.microsecond or utc.minute % 15:
        raise ValueError("must be on the 15-min grid (:00, :15, :30, :45)")
    return utc


def to_s(moment: datetime) -> int:
    return int(moment.astimezone(UTC).timestamp())


def from_s(seconds: int) -> datetime:
    return datetime.fromtimestamp(int(seconds), tz=UTC)


def _rfc3339_text(value: object) -> object:
    """Times come as RFC 3339 text: not as numbers, which pydantic would read as Unix time.

    A time without its offset passes here for ``AwareDatetime`` to name.
    """
    if isinstance(value, datetime):
        return value
    if not isinstance(value, str) or not RFC3339.match(value):
        raise ValueError("must be an RFC 3339 date-time such as 2025-11-01T00:00:00Z")
    return value


def _in_era(moment: datetime) -> datetime:
    """Between 1970 and 2200 in UTC: a heating record, not year 1 at +08:28."""
    try:
        utc = moment.astimezone(UTC)
    except OverflowError:
        raise ValueError("must be between 1970 and 2200") from None
    if not 1970 <= utc.year <= 2200:
        raise ValueError("must be between 1970 and 2200")
    return utc


Finite = Annotated[float, AfterValidator(_finite)]
Time = Annotated[
    AwareDatetime, Field(strict=False), BeforeValidator(_rfc3339_text), AfterValidator(_in_era)
]
SlotTime = Annotated[Time, AfterValidator(_on_grid)]


class Strict(BaseModel):
    """What clients send: no unknown fields, no infinities, no coercion (``false`` is no number)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
