"""The Zenoh payloads: the REST bodies of one house each, by the rules of REST, and the command."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, Field

from service.schemas.common import SCHEMA_VERSION, HouseId
from service.schemas.house import Mode
from service.schemas.rest import ForecastIn, PricesIn, SampleBatch


class MeasurementMessage(SampleBatch):
    """Zenoh ``{prefix}/{house}/measurements``: a batch of one house, by the rules of REST."""

    schema_version: Literal[1] = 1
    house: HouseId


class ForecastMessage(ForecastIn):
    """Zenoh ``{prefix}/{house}/forecast``: a forecast by the rules of REST."""

    schema_version: Literal[1] = 1
    house: HouseId


class PriceMessage(PricesIn):
    """Zenoh ``{prefix}/{house}/prices``: prices by the rules of REST."""

    schema_version: Literal[1] = 1
    house: HouseId


BusMessage = MeasurementMessage | ForecastMessage | PriceMessage
"""A decoded Zenoh message of one house."""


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
