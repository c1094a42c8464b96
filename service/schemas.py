"""The messages of the service: REST bodies and Zenoh payloads share these models.

Physically possible readings (anything else is refused with the field):
indoor −30…60 °C, outdoor −60…60 °C, global horizontal irradiance 0…1500
W/m², heating 0…100 kW, internal gains 0…50 kW. Times are RFC 3339 with
their offset (converted to UTC), on the 15-min grid for samples.
"""

from __future__ import annotations

import functools
import math
from datetime import UTC, datetime
from typing import Annotated, Any, Literal
from zoneinfo import available_timezones

from fastapi import Query
from pydantic import (
    AfterValidator,
    AwareDatetime,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    field_validator,
)

from service.io.timeseries import RFC3339

SCHEMA_VERSION = 1
SLOT_S = 900
MAX_BATCH = 20_000
"""Samples in one REST batch or Zenoh message at most (``max_batch``), by default."""
SETPOINT_MIN_C, SETPOINT_MAX_C = 5.0, 28.0
"""A manual setpoint the gateway applies: frost protection to a warm room, nothing hotter."""

HouseId = Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_-]{0,63}$", examples=["house-1"])]
Strategy = Literal["lti", "partial", "full"]
ErrorMode = Literal["one_step", "open_loop"]
Mode = Literal["mpc", "shadow", "manual"]
Command = Literal["power", "setpoint"]
PRICE_MIN, PRICE_MAX = -100.0, 1000.0
"""A price of a kWh (in the house's currency) within which a market or tariff stays."""
MAX_PRICE_SLOTS = 31 * 96
"""The 15-min slots one price batch may cover at most: a month."""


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
QueryTime = Annotated[Time | None, Query(description="RFC 3339, with its offset")]


class Strict(BaseModel):
    """What clients send: no unknown fields, no infinities, no coercion (``false`` is no number)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class SampleIn(Strict):
    """One slot's readings; ``q_heat_w`` is the power applied over the slot from ``time``."""

    time: Annotated[
        SlotTime, Field(description="start of the 15-min slot, RFC 3339 with its offset")
    ]
    t_in_c: Annotated[
        float | None,
        Field(ge=-30.0, le=60.0, description="indoor temperature, °C; null: no reading"),
    ] = None
    t_out_c: Annotated[float, Field(ge=-60.0, le=60.0, description="outdoor temperature, °C")]
    ghi_wm2: Annotated[
        float, Field(ge=0.0, le=1500.0, description="global horizontal irradiance, W/m²")
    ] = 0.0
    q_heat_w: Annotated[
        float | None,
        Field(ge=0.0, le=100_000.0, description="heating power applied over the slot, W"),
    ] = None
    q_int_w: Annotated[
        float | None,
        Field(ge=0.0, le=50_000.0, description="internal gains (people, appliances), W"),
    ] = None


def batch_too_long(count: int, limit: int) -> str | None:
    """Why a batch of ``count`` samples is refused under ``limit``, if it is: REST and Zenoh."""
    return f"samples: at most {limit} per batch, got {count}" if count > limit else None


class SampleBatch(Strict):
    samples: list[SampleIn] = Field(min_length=1)

    @field_validator("samples")
    @classmethod
    def _unique_times(cls, samples: list[SampleIn]) -> list[SampleIn]:
        seen: set[datetime] = set()
        for index, sample in enumerate(samples):
            if sample.time in seen:
                raise ValueError(f"samples[{index}]: time {sample.time.isoformat()} repeats")
            seen.add(sample.time)
        return samples


class SampleOut(SampleIn):
    pass


class IngestResult(BaseModel):
    house: str
    stored: int
    first: datetime
    last: datetime


class ForecastPointIn(Strict):
    time: Annotated[Time, Field(description="the instant forecast, RFC 3339 with its offset")]
    t_out_c: Annotated[float, Field(ge=-60.0, le=60.0, description="outdoor temperature, °C")]
    ghi_wm2: Annotated[
        float, Field(ge=0.0, le=1500.0, description="global horizontal irradiance, W/m²")
    ] = 0.0
    q_int_w: Annotated[
        float | None,
        Field(ge=0.0, le=50_000.0, description="internal gains expected, W; null: the profile's"),
    ] = None


class ForecastIn(Strict):
    forecast: list[ForecastPointIn] = Field(min_length=1)

    @field_validator("forecast")
    @classmethod
    def _increasing(cls, points: list[ForecastPointIn]) -> list[ForecastPointIn]:
        for index in range(1, len(points)):
            if points[index].time <= points[index - 1].time:
                raise ValueError(f"forecast[{index}]: times must increase")
        return points


class MeasurementMessage(SampleBatch):
    """Zenoh ``{prefix}/{house}/measurements``: a batch of one house, by the rules of REST."""

    schema_version: Literal[1] = 1
    house: HouseId


class ForecastMessage(ForecastIn):
    """Zenoh ``{prefix}/{house}/forecast``: a forecast by the rules of REST."""

    schema_version: Literal[1] = 1
    house: HouseId


class PriceIn(Strict):
    """A price of a kWh from ``time`` until the next row's time (the last: the spacing before
    it, or one slot alone); negative prices are prices."""

    time: Annotated[
        SlotTime, Field(description="start of the price's period, on the 15-min grid, RFC 3339")
    ]
    price_per_kwh: Annotated[
        float,
        Field(ge=PRICE_MIN, le=PRICE_MAX, description="price of a kWh, in the house's currency"),
    ]


class PricesIn(Strict):
    """Prices for slots ahead (a day-ahead market's day, a tariff); a PUT replaces the range
    from the first row's time to the end of the last's."""

    prices: list[PriceIn] = Field(min_length=1, max_length=MAX_PRICE_SLOTS)


def prices_refused(rows: list[PriceIn]) -> tuple[tuple[str | int, ...], str] | None:
    """Where and why a price batch is refused beyond its rows' own fields, if it is: a time
    that does not increase, or a span past a month. The same for REST and Zenoh."""
    for index in range(1, len(rows)):
        if rows[index].time <= rows[index - 1].time:
            return ("prices", index, "time"), "times must increase"
    times = [to_s(r.time) for r in rows]
    spacing = times[-1] - times[-2] if len(times) > 1 else SLOT_S
    slots = (times[-1] + spacing - times[0]) // SLOT_S
    if slots > MAX_PRICE_SLOTS:
        return ("prices",), f"at most {MAX_PRICE_SLOTS} slots (31 days) per batch, got {slots}"
    return None


def price_slots(rows: list[PriceIn]) -> list[tuple[int, float]]:
    """Each 15-min slot the rows cover with its price: a row holds until the next row's time,
    the last for the spacing before it (one slot when it is alone)."""
    times = [to_s(r.time) for r in rows]
    spacing = times[-1] - times[-2] if len(times) > 1 else SLOT_S
    ends = [*times[1:], times[-1] + spacing]
    return [
        (slot, row.price_per_kwh)
        for row, start, end in zip(rows, times, ends, strict=True)
        for slot in range(start, end, SLOT_S)
    ]


class PricesOut(BaseModel):
    """The house's prices, one row per 15-min slot, as the MPC sees them."""

    house: str
    prices: list[PriceIn]


class BackoffOut(BaseModel):
    """The margin the plan keeps above the lower limit, for the house's active version."""

    house: str
    version: int | None
    source: Literal["off", "prior", "learned"] = Field(
        description="off: no back-off (the paper's band); prior: the documented prior, until "
        "the version has a record to learn from; learned: from the house's own record"
    )
    quantile: float | None
    learned_until: datetime | None = Field(
        None, description="the slot up to which the record was read"
    )
    readings: int = Field(0, description="indoor readings in the record it was learned from")
    by_lead_k: list[float] = Field(description="the margin by lead time, 1..N slots ahead (K)")
    by_clock_k: list[float] | None = Field(
        None, description="the margin by the target's 15-min slot of the day, UTC (K)"
    )


class PriceMessage(PricesIn):
    """Zenoh ``{prefix}/{house}/prices``: prices by the rules of REST."""

    schema_version: Literal[1] = 1
    house: HouseId


BusMessage = MeasurementMessage | ForecastMessage | PriceMessage
"""A decoded Zenoh message of one house."""


@functools.cache
def _zones() -> frozenset[str]:
    return frozenset(available_timezones())


def _time_zone(value: str) -> str:
    """A zone of the tz database by name: not a folder of it (``Europe``), nor a path."""
    if value not in _zones():
        raise ValueError("not an IANA time zone such as Europe/Oslo")
    return value


TimeZone = Annotated[str, Field(max_length=64), AfterValidator(_time_zone)]


class HouseSettings(Strict):
    """Everything a house can set; the defaults are the paper's house in Oslo."""

    time_zone: TimeZone = "Europe/Oslo"
    latitude_deg: Annotated[float, Field(ge=-90, le=90)] = 59.94
    longitude_deg: Annotated[float, Field(ge=-180, le=180)] = 10.72
    floor_area_m2: Annotated[float, Field(ge=1, le=10_000)] = 160.0
    q_max_w: Annotated[float, Field(ge=1, le=100_000)] = 3220.0
    mode: Mode = Field(
        "shadow",
        description="not given: shadow until the house's first own accepted identification",
    )
    manual_setpoint_c: Annotated[float, Field(ge=SETPOINT_MIN_C, le=SETPOINT_MAX_C)] = 21.0
    strategy: Strategy = "lti"
    # Kalman-corrected one-step errors almost never sum past the threshold:
    # an adaptive house adapts on the open-loop error (docs/design.md, ErrorS).
    error_mode: ErrorMode = "open_loop"
    error_window: Annotated[int, Field(ge=1, le=96)] = 12
    error_threshold_k: Annotated[float, Field(ge=0.01, le=100)] = 5.0
    horizon_slots: Annotated[int, Field(ge=4, le=192, description="MPC horizon (15-min slots)")] = (
        96
    )
    training_days: Annotated[
        float, Field(ge=2, le=28, description="days a re-identification trains on")
    ] = 7.0
    backoff_quantile: Annotated[
        float | None,
        Field(
            ge=0.5,
            lt=1.0,
            description="the chance the plan keeps the lower limit: the back-off's quantile of "
            "the model's own errors; null: no back-off (the paper's MPC)",
        ),
    ] = 0.95
    backoff_upper: bool = Field(
        False,
        description="keep a back-off below the upper limit too, from the model's warm errors "
        "(for a plan that stores heat ahead of dear hours)",
    )
    peak_weight_per_kw: Annotated[
        float | None,
        Field(
            ge=0.0,
            le=1000.0,
            description="cost per kW of the horizon's highest hourly mean power; null: no peak "
            "term",
        ),
    ] = None
    command: Command = Field(
        "power",
        description="what a command carries: the plan's power (power), or its indoor target "
        "for the radiators' own thermostat (setpoint)",
    )


class HouseCreate(HouseSettings):
    id: HouseId


class HouseUpdate(Strict):
    time_zone: TimeZone | None = None
    latitude_deg: Annotated[float | None, Field(ge=-90, le=90)] = None
    longitude_deg: Annotated[float | None, Field(ge=-180, le=180)] = None
    floor_area_m2: Annotated[float | None, Field(ge=1, le=10_000)] = None
    q_max_w: Annotated[float | None, Field(ge=1, le=100_000)] = None
    mode: Mode | None = None
    manual_setpoint_c: Annotated[float | None, Field(ge=SETPOINT_MIN_C, le=SETPOINT_MAX_C)] = None
    strategy: Strategy | None = None
    error_mode: ErrorMode | None = None
    error_window: Annotated[int | None, Field(ge=1, le=96)] = None
    error_threshold_k: Annotated[float | None, Field(ge=0.01, le=100)] = None
    horizon_slots: Annotated[int | None, Field(ge=4, le=192)] = None
    training_days: Annotated[float | None, Field(ge=2, le=28)] = None
    backoff_quantile: Annotated[
        float | None, Field(ge=0.5, lt=1.0, description="null: no back-off")
    ] = None
    backoff_upper: bool | None = None
    peak_weight_per_kw: Annotated[
        float | None, Field(ge=0.0, le=1000.0, description="null: no peak term")
    ] = None
    command: Command | None = None


NULLABLE_SETTINGS = frozenset({"backoff_quantile", "peak_weight_per_kw"})
"""Settings whose ``null`` in a PATCH means off, not "unchanged"."""


class HouseOut(HouseCreate):
    model_config = ConfigDict(strict=False)  # built by the service from its own rows

    active_version: int | None
    shadow_until_identified: bool = Field(
        False, description="in shadow until its first own accepted identification"
    )


ClockTime = Annotated[str, Field(pattern=r"^[0-9]{2}:[0-9]{2}$")]


class PeriodIn(Strict):
    start: ClockTime = Field(examples=["23:00"])
    end: ClockTime = Field(examples=["07:00"])
    low_c: Finite
    high_c: Finite
    days: list[Annotated[int, Field(ge=0, le=6)]] = Field(
        default=[0, 1, 2, 3, 4, 5, 6], min_length=1, max_length=7
    )

    @field_validator("days")
    @classmethod
    def _distinct(cls, days: list[int]) -> list[int]:
        if len(set(days)) != len(days):
            raise ValueError("days must be distinct")
        return days


class ComfortIn(Strict):
    """The weekly band in the house's local time; periods replace the base band."""

    low_c: Finite = 20.0
    high_c: Finite = 24.0
    periods: list[PeriodIn] = Field(
        default_factory=lambda: [PeriodIn(start="23:00", end="07:00", low_c=16.0, high_c=24.0)]
    )


class OverrideIn(Strict):
    start: Time
    end: Time
    low_c: Finite
    high_c: Finite


class OverrideOut(OverrideIn):
    id: int


class ParameterSetIn(Strict):
    """A parameter set in the JSON of docs/design.md; ``K`` may be left out.

    Other fields are metadata (``fit``, ``training``, notes), kept as they
    are within bounds of depth and size (:mod:`service.control.houses`).
    """

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)

    Ci: float
    Ce: float
    UAie: float
    UAea: float
    UAinf: float
    Ai: float
    Ae: float
    K: list[float] | None = Field(default=None, min_length=2, max_length=2)


class ParameterSetOut(BaseModel):
    version: int
    status: Literal["accepted", "rejected"]
    active: bool
    parent_version: int | None
    trigger: str
    reason: str
    training_start: datetime | None
    training_end: datetime | None
    params: dict[str, Any]
    fit: dict[str, Any] | None
    created: datetime


class JobRequest(Strict):
    strategy: Strategy | None = Field(
        default=None, description="what to re-fit; default: the house's (full for an lti house)"
    )


class JobOut(BaseModel):
    id: int
    house: str
    kind: str
    trigger: str
    strategy: str
    status: Literal["queued", "running", "done", "failed"]
    training_start: datetime
    training_end: datetime
    result_version: int | None
    error: str
    requested: datetime
    started: datetime | None
    finished: datetime | None


class StepOut(BaseModel):
    slot: datetime
    t_in_c: float | None
    predicted_c: float | None
    error_c: float | None
    error_s: float | None
    command_w: float | None
    setpoint_c: float | None = Field(
        None, description="the indoor target sent to a device that takes setpoints"
    )
    mode: str
    status: str
    version: int
    solve_time_s: float | None
    reading: str | None = Field(
        None, description="the verdict on the indoor reading: ok, missing, spike or stuck"
    )


class PlanOut(BaseModel):
    house: str
    start: datetime
    x0: list[float]
    q_heat_w: list[float]
    t_in_c: list[float]
    t_low_c: list[float]
    t_up_c: list[float]
    status: str
    solve_time_s: float
    energy_kwh: float
    discomfort_kh: float
    parameter_version: int | None = Field(
        description="the parameter-set version the plan was made with (none for an offline plan)"
    )
    fallbacks: list[str]
    t_low_effective_c: list[float] | None = Field(
        None, description="the lower limit the plan held, with the back-off (°C)"
    )
    t_up_effective_c: list[float] | None = Field(
        None, description="the upper limit the plan held, with its back-off (°C)"
    )
    cost: float | None = Field(
        None, description="the plan's cost over the slots with a known price; null: no prices"
    )
    peak_kw: float | None = Field(
        None, description="the plan's highest mean power over a clock hour, kW"
    )


class CommandMessage(BaseModel):
    """Zenoh ``{prefix}/{house}/command``: what the radiators do over one slot."""

    schema_version: int = SCHEMA_VERSION
    house: str
    slot: datetime
    valid_until: datetime
    mode: Mode
    q_heat_w: float | None
    setpoint_c: float | None
    status: str
    parameter_version: int
    signature: str | None = Field(
        None, description="HMAC-SHA256 of the rest of the message with the house's command key"
    )


class StatusOut(BaseModel):
    schema_version: int
    house: str
    mode: str
    active_version: int | None
    last_slot: datetime | None
    last_status: str | None
    reading: str | None = Field(description="the last step's verdict on the indoor reading")
    error_s: float | None
    job: str | None
    alarms: list[str]
    mode_reason: str | None = Field(None, description="why the house is in its mode, if chosen")
    dropped: dict[str, int] = Field(
        default_factory=dict, description="the house's bus payloads dropped, by reason"
    )


class HealthOut(BaseModel):
    """Anonymous callers, with a read token set, get the status alone."""

    status: Literal["ok", "degraded"]
    database: bool | None = None
    zenoh: bool | None = None
    clock: str | None = None
    houses: int | None = None
    jobs_queued: int | None = None
    alarms: list[str] | None = None
    dropped: dict[str, int] | None = Field(
        None, description="bus payloads dropped since start, by reason"
    )


class ErrorOut(BaseModel):
    detail: Any


def sample_rows(series: Any) -> list[dict[str, Any]]:
    """A :class:`~service.core.series.Series` as the samples of a REST batch or Zenoh message."""
    rows = []
    for k in range(len(series)):
        t_in = float(series.t_in_c[k])
        rows.append(
            {
                "time": from_s(int(series.time_s[k])).isoformat(),
                "t_in_c": t_in if math.isfinite(t_in) else None,
                "t_out_c": float(series.t_out_c[k]),
                "ghi_wm2": max(float(series.ghi_wm2[k]), 0.0),
                "q_heat_w": float(series.q_heat_w[k]),
                "q_int_w": float(series.q_int_w[k]),
            }
        )
    return rows


def price_bodies(time_s: Any, price_per_kwh: Any) -> list[dict[str, Any]]:
    """A price series (a :class:`~service.core.prices.PriceSeries`'s arrays) as the bodies of
    ``PUT …/prices``, each within a batch's month: what the demo and the experiment send."""
    bodies: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    first = None
    for t, p in zip(time_s, price_per_kwh, strict=True):
        if first is not None and int(t) - first >= 30 * 86400:
            bodies.append({"prices": rows})
            rows, first = [], None
        first = int(t) if first is None else first
        rows.append({"time": from_s(int(t)).isoformat(), "price_per_kwh": float(p)})
    if rows:
        bodies.append({"prices": rows})
    return bodies
