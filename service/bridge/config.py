"""A bridge's configuration file (TOML): the service, the house's entities, the device.

Read whole at start and refused with the field's path when anything is wrong
(:func:`load_config`), before anything connects. Secrets (the service's token,
Home Assistant's token) come from the file or, better, from the environment
variables the file names (``token_env``), so that the file can be shared.

The Home Assistant bridge's file::

    [service]
    url = "http://127.0.0.1:8000"
    house = "home"
    token_env = "HEATMPC_API_TOKEN"        # the service's write token
    key_file = "/config/heatmpc/home.key"  # the house's command key (heatmpc gateway-key)

    [home_assistant]
    url = "http://127.0.0.1:8123"
    token_env = "HA_TOKEN"                 # a long-lived access token

    [sensors]
    indoor = ["sensor.living_room_temperature", "sensor.kitchen_temperature"]
    outdoor = "sensor.outdoor_temperature" # or leave it out and name a weather entity
    weather = "weather.home"               # its hourly forecast goes to the service
    power = "sensor.heater_power"          # optional: what the device drew, W or kW

    [device]
    kind = "climate"                       # climate | number | switch
    entity = "climate.living_room"
    q_max_w = 3000
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationError, model_validator

from service.schemas.house import SETPOINT_MAX_C, SETPOINT_MIN_C, HouseCreate
from service.settings import mqtt_endpoint

M = TypeVar("M", bound=BaseModel)
DeviceKind = Literal["climate", "number", "switch"]
DEVICE_KINDS: tuple[DeviceKind, ...] = ("climate", "number", "switch")


class ConfigError(ValueError):
    """A bridge's file that cannot be used: the message names the field."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _secret(value: SecretStr | None, env: str | None, what: str) -> SecretStr | None:
    if value is not None and value.get_secret_value():
        return value
    if env is None:
        return None
    if not os.environ.get(env):
        raise ConfigError(f"{what}.token_env: the environment variable {env} is not set")
    return SecretStr(os.environ[env])


class ServiceLink(Strict):
    """The heatmpc service the bridge reports to and takes commands from."""

    url: str = "http://127.0.0.1:8000"
    house: Annotated[str, Field(description="the house's id, as in the service")]
    token: SecretStr | None = None
    token_env: str | None = None
    key_file: Path | None = Field(
        None, description="the house's command key (hex); else HEATMPC_GATEWAY_KEY"
    )
    wait_s: Annotated[float, Field(gt=0, le=600)] = 20.0
    """How long a slot waits for its command before it is served without one."""
    timeout_s: Annotated[float, Field(gt=0, le=120)] = 10.0

    @model_validator(mode="after")
    def _house_id(self) -> ServiceLink:
        HouseCreate(id=self.house)  # the service's own rule for an id
        return self


class HomeAssistantLink(Strict):
    url: str = "http://127.0.0.1:8123"
    token: SecretStr | None = None
    token_env: str | None = "HA_TOKEN"


class Sensors(Strict):
    """Home Assistant entities: several indoor sensors are averaged (the available ones)."""

    indoor: Annotated[list[str], Field(min_length=1)]
    outdoor: str | None = None
    weather: str | None = None
    power: str | None = None

    @model_validator(mode="after")
    def _outdoor(self) -> Sensors:
        if self.outdoor is None and self.weather is None:
            raise ValueError("name an outdoor sensor (outdoor) or a weather entity (weather)")
        return self


class DeviceRules(Strict):
    """The device heatmpc drives, and its limits: what a gateway of it would refuse."""

    kind: DeviceKind
    q_max_w: Annotated[float, Field(gt=0, le=100_000)] = 3220.0
    setpoint_min_c: Annotated[float, Field(ge=SETPOINT_MIN_C, le=SETPOINT_MAX_C)] = SETPOINT_MIN_C
    setpoint_max_c: Annotated[float, Field(ge=SETPOINT_MIN_C, le=SETPOINT_MAX_C)] = SETPOINT_MAX_C
    setpoint_step_c: Annotated[float, Field(gt=0, le=1)] = 0.5
    """The device's setpoint step (a radiator valve's is often 0.5 K): the plan's target is
    rounded up to it, never down below the comfort it plans for."""
    min_on_s: Annotated[float, Field(ge=0, le=900)] = 120.0
    min_off_s: Annotated[float, Field(ge=0, le=900)] = 120.0
    fail_safe: Literal["restore", "thermostat"] = "restore"
    """Without commands: the device's own setting as it was before heatmpc took over, or
    (a relay or a power input, which has no thermostat of its own) an on/off thermostat."""
    fail_safe_setpoint_c: Annotated[float, Field(ge=SETPOINT_MIN_C, le=SETPOINT_MAX_C)] = 20.0

    @model_validator(mode="after")
    def _limits(self) -> DeviceRules:
        if self.setpoint_min_c >= self.setpoint_max_c:
            raise ValueError("setpoint_min_c must be below setpoint_max_c")
        if self.min_on_s + self.min_off_s > 900:
            raise ValueError("min_on_s + min_off_s must fit in a 15-min slot (900 s)")
        if self.kind == "climate" and self.fail_safe == "thermostat":
            raise ValueError("a climate device has a thermostat of its own: fail_safe = restore")
        return self


class HaDevice(DeviceRules):
    entity: str

    @model_validator(mode="after")
    def _domain(self) -> HaDevice:
        domain = self.entity.partition(".")[0]
        allowed = {
            "climate": ("climate",),
            "number": ("number", "input_number"),
            "switch": ("switch", "input_boolean"),
        }[self.kind]
        if domain not in allowed:
            raise ValueError(f"a {self.kind} device is an entity of {' or '.join(allowed)}")
        return self


class Simulation(Strict):
    """A simulated house only: its slots are a clock entity's, not the wall's."""

    clock_entity: str


class HaBridgeConfig(Strict):
    service: ServiceLink
    home_assistant: HomeAssistantLink = HomeAssistantLink()
    sensors: Sensors
    device: HaDevice
    simulation: Simulation | None = None
    state_file: Path | None = None
    """Where the device's own setting is kept while heatmpc holds it (a restarted bridge
    restores the user's, not its own); none: in memory."""

    def service_token(self) -> SecretStr | None:
        return _secret(self.service.token, self.service.token_env, "service")

    def ha_token(self) -> SecretStr:
        token = _secret(self.home_assistant.token, self.home_assistant.token_env, "home_assistant")
        if token is None:
            raise ConfigError("home_assistant: a token (token, or token_env) is needed")
        return token


class Broker(Strict):
    """The MQTT broker the devices and heatmpc's service meet on."""

    url: str = "mqtt://127.0.0.1:1883"
    username: str | None = None
    password: SecretStr | None = None
    password_env: str | None = None
    ca_file: Path | None = None
    prefix: str = "heatmpc"
    """heatmpc's topics (``{prefix}/{house}/…``), as the service's ``mqtt_prefix``."""
    discovery_prefix: str | None = "homeassistant"

    @model_validator(mode="after")
    def _url(self) -> Broker:
        mqtt_endpoint(self.url)  # refused here, with the service's own rule
        return self

    def secret(self) -> SecretStr | None:
        return _secret(self.password, self.password_env, "broker")


class HouseLink(Strict):
    """The house as the service knows it: its id, and the key its commands are signed with."""

    house: Annotated[str, Field(description="the house's id, as in the service")]
    key_file: Path | None = None
    wait_s: Annotated[float, Field(gt=0, le=600)] = 20.0

    @model_validator(mode="after")
    def _house_id(self) -> HouseLink:
        HouseCreate(id=self.house)
        return self


class Reading(Strict):
    """A sensor on the broker: its topic, the JSON field that holds the value (none: the whole
    payload is the number, as a Shelly's or Tasmota's is), and its unit."""

    topic: str
    field: str | None = None
    unit: Literal["°C", "°F", "K", "W", "kW"] | None = None


class MqttSensors(Strict):
    indoor: Annotated[list[Reading], Field(min_length=1)]
    outdoor: Reading
    power: Reading | None = None


Template = Literal["zigbee2mqtt", "shelly", "tasmota", "topic"]


class MqttDevice(DeviceRules):
    """The device's topics: from a template and its name, or spelled out (``topic``)."""

    template: Template
    name: str | None = None
    """zigbee2mqtt's friendly name, a Shelly's id (``shellyplug-s-ABC123``), Tasmota's topic."""
    command_topic: str | None = None
    state_topic: str | None = None
    state_field: str | None = None
    payload: str = "{value}"
    """``topic`` template: the command's payload, ``{value}`` the setpoint or power."""
    payload_on: str = "ON"
    payload_off: str = "OFF"

    @model_validator(mode="after")
    def _topics(self) -> MqttDevice:
        if self.template == "topic":
            if not self.command_topic:
                raise ValueError("the topic template needs command_topic")
        elif not self.name:
            raise ValueError(f"the {self.template} template needs the device's name")
        if self.template in ("shelly", "tasmota") and self.kind != "switch":
            raise ValueError(f"a {self.template} device is a relay: kind = switch")
        return self


class MqttSimulation(Strict):
    """A simulated house only: its slots are a clock topic's (RFC 3339), not the wall's."""

    clock_topic: str


class MqttBridgeConfig(Strict):
    broker: Broker = Broker()
    service: HouseLink
    sensors: MqttSensors
    device: MqttDevice
    simulation: MqttSimulation | None = None
    state_file: Path | None = None


def _document(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: {err.strerror or err}") from err
    try:
        document = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError) as err:
        kind = "JSON" if path.suffix == ".json" else "TOML"
        raise ConfigError(f"{path}: not {kind}: {err}") from err
    if not isinstance(document, dict):
        raise ConfigError(f"{path}: not a table of settings")
    return document


def _validated(model: type[M], path: Path) -> M:
    try:
        return model.model_validate(_document(path))
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(part) for part in first["loc"]) or "(file)"
        raise ConfigError(f"{path}: {where}: {first['msg']}") from err


def load_mqtt_config(path: Path) -> MqttBridgeConfig:
    """The MQTT bridge's file at ``path``, validated (TOML, or JSON for ``.json``)."""
    return _validated(MqttBridgeConfig, path)


def load_config(path: Path) -> HaBridgeConfig:
    """The bridge's file at ``path``, validated; :class:`ConfigError` naming the field.

    TOML, or JSON for a ``.json`` file (a Home Assistant add-on's ``options.json``).
    """
    return _validated(HaBridgeConfig, path)
