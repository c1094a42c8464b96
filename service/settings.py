"""The service's settings: command line, ``HEATMPC_…`` environment, config file.

One pydantic-settings class refuses bad configuration at start-up, with the
field and the reason. Precedence: explicit values (the command line) over
the environment over the config file (JSON, ``HEATMPC_CONFIG`` or
``--config``) over the defaults.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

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
