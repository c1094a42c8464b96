"""The service's settings: command line, ``HEATMPC_…`` environment, config file.

One pydantic-settings class refuses bad configuration at start-up, with the
field and the reason. Precedence: explicit values (the command line) over
the environment over the config file (JSON, ``HEATMPC_CONFIG`` or
``--config``) over the defaults.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal, NamedTuple
from urllib.parse import urlsplit

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from service.schemas.common import MAX_BATCH


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="HEATMPC_", extra="forbid")

    db_url: str = "sqlite:///heatmpc.db"
    db_connect_timeout_s: float = Field(
        30.0,
        ge=0.0,
        le=3600.0,
        description="start-up: how long to wait for the database to answer before giving up",
    )
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    clock: Literal["wall", "sim"] = "wall"
    grace_s: float = Field(60.0, ge=0.0, le=600.0, description="wall clock: wait for a late sample")
    api_token: SecretStr | None = Field(None, description="bearer token of every write")
    read_token: SecretStr | None = Field(
        None, description="bearer token of every read of /api/v1 (the write token also reads)"
    )
    max_body_bytes: int = Field(
        16 * 1024 * 1024, ge=1024, description="larger request bodies are refused with 413"
    )
    zenoh_enabled: bool = True
    zenoh_mode: Literal["peer", "client", "router"] = "peer"
    zenoh_listen: list[str] = Field(default_factory=list)
    zenoh_connect: list[str] = Field(default_factory=list)
    zenoh_prefix: str = "heatmpc"
    zenoh_multicast_scouting: bool = False
    zenoh_config_file: Path | None = Field(
        None, description="Zenoh's own configuration (JSON5): credentials, TLS; the base"
    )
    zenoh_user: str | None = Field(None, description="the service's Zenoh login at the router")
    zenoh_password: SecretStr | None = Field(None, description="its password")
    mqtt_url: str | None = Field(
        None,
        description="the MQTT broker, mqtt://host:port or mqtts://host:port (TLS); unset: no MQTT",
    )
    mqtt_username: str | None = Field(None, description="the service's login at the broker")
    mqtt_password: SecretStr | None = Field(None, description="its password")
    mqtt_ca_file: Path | None = Field(
        None,
        description="mqtts: the CA (PEM) the broker's certificate is checked against "
        "(unset: the system's)",
    )
    mqtt_prefix: str | None = Field(
        None, description="the topics' prefix, {prefix}/{house}/…; unset: zenoh_prefix"
    )
    mqtt_discovery_prefix: str | None = Field(
        "homeassistant",
        description="Home Assistant MQTT discovery's prefix; null or empty: no discovery",
    )
    mqtt_client_id: str | None = Field(
        None, max_length=64, description="the MQTT client id (unset: heatmpc-service-<random>)"
    )
    command_secret: SecretStr | None = Field(
        None,
        min_length=32,
        description="signs every command; a gateway holds its house's key derived from it "
        "(heatmpc gateway-key). Unset: a key of this run only, which no gateway holds",
    )
    job_workers: int = Field(1, ge=1, le=32)
    sim_job_wait_s: float = Field(
        0.0,
        ge=0.0,
        le=3600.0,
        description="sim clock: how long a house's step waits for its open re-identification "
        "to end, as a wall-clock slot would hold it (0: it does not wait)",
    )
    job_lease_s: int = Field(
        30, ge=3, le=600, description="replicas: a claimed job passes on this long after"
    )
    step_lease_s: int = Field(
        60, ge=3, le=600, description="replicas: a claimed step passes on this long after"
    )
    max_batch: int = Field(MAX_BATCH, ge=1, description="samples per REST batch or Zenoh message")
    mpc_resident_houses: int | None = Field(
        None, ge=0, description="houses whose MPC keeps its solver workspace (None: all)"
    )
    mpc_time_limit_s: float = Field(
        2.0, gt=0.0, le=60.0, description="past it the solve stops and the safe command goes out"
    )
    sensor_spike_k: float = Field(
        3.0, gt=0.0, description="a reading this far from prediction and last reading is a spike"
    )
    sensor_silent_limit_s: float = Field(
        3600.0,
        ge=900.0,
        description="without a believed indoor reading for longer, the safe command goes out",
    )

    @field_validator("zenoh_prefix")
    @classmethod
    def _prefix(cls, value: str) -> str:
        if (
            not value
            or any(c in value for c in "*$#?")
            or value.startswith("/")
            or value.endswith("/")
        ):
            raise ValueError("a key prefix without wildcards or leading/trailing '/'")
        return value

    @field_validator("mqtt_prefix", "mqtt_discovery_prefix")
    @classmethod
    def _topic_prefix(cls, value: str | None) -> str | None:
        if value is None or value == "":
            return None
        if any(c in value for c in "+#\0") or value.startswith(("/", "$")) or value.endswith("/"):
            raise ValueError(
                "a topic prefix without wildcards (+, #), a leading '/' or '$', or a trailing '/'"
            )
        return value

    @field_validator("mqtt_url")
    @classmethod
    def _mqtt_url(cls, value: str | None) -> str | None:
        if value is not None:
            mqtt_endpoint(value)  # raises with the reason
        return value

    @property
    def mqtt_topic_prefix(self) -> str:
        """The MQTT topics' prefix: ``mqtt_prefix``, else ``zenoh_prefix``."""
        return self.mqtt_prefix if self.mqtt_prefix is not None else self.zenoh_prefix

    @model_validator(mode="after")
    def _mqtt(self) -> Settings:
        if self.mqtt_url is None:
            return self
        if self.mqtt_password is not None and not self.mqtt_username:
            raise ValueError("mqtt_password needs an mqtt_username")
        if self.mqtt_ca_file is not None:
            if not mqtt_endpoint(self.mqtt_url).tls:
                raise ValueError("mqtt_ca_file is for a TLS broker: an mqtts:// mqtt_url")
            if not self.mqtt_ca_file.is_file():
                raise ValueError(f"mqtt_ca_file {self.mqtt_ca_file}: no such file")
        return self

    @model_validator(mode="after")
    def _tokens(self) -> Settings:
        if self.read_token is not None and self.api_token is None:
            raise ValueError("read_token needs an api_token: else anyone could write")
        return self

    @field_validator("db_url")
    @classmethod
    def _db_url(cls, value: str) -> str:
        if "://" not in value:
            raise ValueError("a SQLAlchemy URL such as sqlite:///heatmpc.db")
        return value


class MqttEndpoint(NamedTuple):
    host: str
    port: int
    tls: bool


MQTT_PORTS = {"mqtt": 1883, "mqtts": 8883}


def mqtt_endpoint(url: str) -> MqttEndpoint:
    """``mqtt://host[:1883]`` or ``mqtts://host[:8883]`` (TLS); anything else is refused."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as err:
        raise ValueError(f"an MQTT URL such as mqtt://127.0.0.1:1883: {err}") from None
    if parts.scheme not in MQTT_PORTS:
        raise ValueError("an MQTT URL: mqtt://host:port, or mqtts://host:port for TLS")
    if not parts.hostname:
        raise ValueError("an MQTT URL names its host: mqtt://host:port")
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        raise ValueError(
            "an MQTT URL is mqtt(s)://host:port alone: the login is mqtt_username/mqtt_password"
        )
    if port == 0:
        raise ValueError("an MQTT URL's port is 1…65535")
    return MqttEndpoint(parts.hostname, port or MQTT_PORTS[parts.scheme], parts.scheme == "mqtts")


def load_settings(config_file: Path | None = None, **overrides: Any) -> Settings:
    """Settings from ``config_file`` (JSON), the environment and ``overrides`` (highest)."""
    import os

    path = config_file or (
        Path(os.environ["HEATMPC_CONFIG"]) if "HEATMPC_CONFIG" in os.environ else None
    )
    file_values: dict[str, Any] = {}
    if path is not None:
        file_values = json.loads(Path(path).read_text(encoding="utf-8"))
        if not isinstance(file_values, dict):
            raise ValueError(f"{path}: expected a JSON object of settings")
    env = Settings()  # the environment over defaults
    merged = {**file_values, **{k: getattr(env, k) for k in env.model_fields_set}}
    merged.update({k: v for k, v in overrides.items() if v is not None})
    return Settings(**merged)
