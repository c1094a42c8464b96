"""The REST API's bodies: what clients send (``…In``, strict) and what the service answers."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from service.core.series import SLOT_S
from service.schemas.common import Finite, SlotTime, Strict, Time, to_s
from service.schemas.house import Strategy

PRICE_MIN, PRICE_MAX = -100.0, 1000.0
"""A price of a kWh (in the house's currency) within which a market or tariff stays."""
MAX_PRICE_SLOTS = 31 * 96
"""The 15-min slots one price batch may cover at most: a month."""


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
        None,
        description="the plan's highest mean power over a clock hour, kW (electric, for a heat "
        "pump)",
    )
    p_elec_w: list[float] | None = Field(
        None, description="a heat pump's electric power in each slot (W): the heat over its COP"
    )
    electricity_kwh: float | None = Field(
        None,
        description="a heat pump's electricity over the horizon (kWh); null: resistance, "
        "whose electricity is energy_kwh",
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
    mqtt: bool | None = Field(None, description="whether the MQTT broker is connected (null: off)")
    clock: str | None = None
    houses: int | None = None
    jobs_queued: int | None = None
    alarms: list[str] | None = None
    dropped: dict[str, int] | None = Field(
        None, description="bus payloads dropped since start, by reason"
    )


class ErrorOut(BaseModel):
    detail: Any
