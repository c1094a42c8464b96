"""A house's settings, defined once: names, types, ranges, defaults and descriptions.

:class:`HouseSettings` is the one definition. The body of ``POST /houses``
(:class:`HouseCreate`) is it with the id; the body of ``PATCH`` (:class:`HouseUpdate`)
is built from it, every field optional with the same range and description;
:data:`NULLABLE_SETTINGS` are those whose ``null`` is a value (off), and
:func:`settings_of` reads them all off a stored house. Adding a setting is
one field here, plus its column (``service.store.models.House``) and its
migration; a test holds the columns to these fields.
"""

from __future__ import annotations

import functools
import types
from typing import TYPE_CHECKING, Annotated, Any, Final, Literal, Union, get_args, get_origin
from zoneinfo import available_timezones

from pydantic import AfterValidator, ConfigDict, Field, create_model, model_validator
from pydantic.fields import FieldInfo

from service.core.heat_source import HeatSource, HeatSourceError, heat_pump_prior
from service.schemas.common import HouseId, Strict

SETPOINT_MIN_C, SETPOINT_MAX_C = 5.0, 28.0
"""A manual setpoint the gateway applies: frost protection to a warm room, nothing hotter."""

Strategy = Literal["lti", "partial", "full"]
ErrorMode = Literal["one_step", "open_loop"]
Mode = Literal["mpc", "shadow", "manual"]
Command = Literal["power", "setpoint"]


@functools.cache
def _zones() -> frozenset[str]:
    return frozenset(available_timezones())


def _time_zone(value: str) -> str:
    """A zone of the tz database by name: not a folder of it (``Europe``), nor a path."""
    if value not in _zones():
        raise ValueError("not an IANA time zone such as Europe/Oslo")
    return value


TimeZone = Annotated[str, Field(max_length=64), AfterValidator(_time_zone)]


Cop = Annotated[float, Field(ge=1.0, le=10.0)]
Celsius = Annotated[float, Field(ge=-40.0, le=40.0)]
PumpKw = Annotated[float, Field(gt=0.0, le=100.0)]


class HeatSourceIn(Strict):
    """What heats the house (docs/design.md, "Heat sources"): electric resistance, or a heat
    pump from its datasheet's points, or the documented prior sized by ``nominal_kw``."""

    kind: Literal["resistance", "heat_pump"] = "resistance"
    t_out_c: list[Celsius] = Field(
        default_factory=list,
        max_length=12,
        description="the datasheet's outdoor temperatures (°C, increasing); empty with "
        "nominal_kw: the prior's",
    )
    cop: list[Cop] = Field(
        default_factory=list, max_length=12, description="the COP at each of t_out_c"
    )
    q_max_kw: list[PumpKw] = Field(
        default_factory=list, max_length=12, description="the most heat (kW) at each of t_out_c"
    )
    nominal_kw: Annotated[float | None, Field(gt=0.0, le=100.0)] = Field(
        None, description="the prior's pump of this heat at A7/W35, where no points are given"
    )
    supply_c: Annotated[float, Field(ge=20.0, le=75.0)] = Field(
        35.0, description="the supply temperature the pump runs at (°C)"
    )
    datasheet_supply_c: Annotated[float, Field(ge=20.0, le=75.0)] = Field(
        35.0, description="the supply temperature of the datasheet's points (°C)"
    )
    cop_scale: Annotated[float, Field(ge=0.6, le=1.4)] = Field(
        1.0, description="the factor on the datasheet's COP, as learned from the meter"
    )

    @model_validator(mode="after")
    def _a_source(self) -> HeatSourceIn:
        try:
            heat_source_of(self.model_dump())
        except HeatSourceError as err:
            raise ValueError(str(err)) from err
        return self


def heat_source_of(doc: dict[str, Any] | None) -> HeatSource:
    """The core's source of a stored or posted setting (None: resistance); a pump without
    points and with ``nominal_kw`` is the prior (:func:`heat_pump_prior`)."""
    if not doc:
        return HeatSource()
    doc = dict(doc)
    nominal = doc.pop("nominal_kw", None)
    if doc.get("kind") == "heat_pump" and not doc.get("t_out_c"):
        if nominal is None:
            raise HeatSourceError("t_out_c: a heat pump needs its datasheet's points or nominal_kw")
        prior = heat_pump_prior(float(nominal), float(doc.get("supply_c", 35.0)))
        doc |= {"t_out_c": prior.t_out_c, "cop": prior.cop, "q_max_kw": prior.q_max_kw}
    return HeatSource.from_dict(doc)


class HouseSettings(Strict):
    """Everything a house can set; the defaults are the paper's house in Oslo."""

    time_zone: TimeZone = "Europe/Oslo"
    latitude_deg: Annotated[float, Field(ge=-90, le=90)] = 59.94
    longitude_deg: Annotated[float, Field(ge=-180, le=180)] = 10.72
    floor_area_m2: Annotated[float, Field(ge=1, le=10_000)] = 160.0
    q_max_w: Annotated[float, Field(ge=1, le=100_000)] = 3220.0
    mode: Mode = Field(
        "shadow",
        description="mpc, shadow or manual; a new house without one: shadow until its first "
        "own accepted identification",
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
    heat_source: HeatSourceIn = Field(
        default_factory=HeatSourceIn,
        description="what heats the house: resistance (COP 1, q_max_w) or a heat pump, whose "
        "COP and limit at each slot's outdoor temperature the MPC plans on (its objective: "
        "electricity)",
    )


class HouseCreate(HouseSettings):
    id: HouseId


def _nullable(annotation: Any) -> bool:
    return get_origin(annotation) in (Union, types.UnionType) and type(None) in get_args(annotation)


def _optional(name: str, field: FieldInfo) -> tuple[Any, Any]:
    """``name`` as a PATCH field: the setting's type (its range and checks) or null, null by
    default, with the setting's description."""
    annotation: Any = field.annotation
    if field.metadata:
        annotation = Annotated[(annotation, *field.metadata)]  # the range and the checks
    return annotation | None, Field(None, description=field.description)


NULLABLE_SETTINGS: Final = frozenset(
    name for name, field in HouseSettings.model_fields.items() if _nullable(field.annotation)
)
"""Settings whose ``null`` in a PATCH means off, not "unchanged"."""

if TYPE_CHECKING:  # its fields are HouseSettings', built below; callers only dump it
    HouseUpdate = Strict
else:
    HouseUpdate = create_model(
        "HouseUpdate",
        __base__=Strict,
        __doc__="Settings to change; a setting left out, or null, stays as it is (except "
        "those whose null is off).",
        __module__=__name__,
        **{name: _optional(name, f) for name, f in HouseSettings.model_fields.items()},
    )


def settings_of(house: object) -> dict[str, Any]:
    """Every setting of a stored house (any object with them as attributes), by name."""
    return {name: getattr(house, name) for name in HouseSettings.model_fields}


class HouseOut(HouseCreate):
    model_config = ConfigDict(strict=False)  # built by the service from its own rows

    active_version: int | None
    shadow_until_identified: bool = Field(
        False, description="in shadow until its first own accepted identification"
    )
