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

from pydantic import AfterValidator, ConfigDict, Field, create_model
from pydantic.fields import FieldInfo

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
