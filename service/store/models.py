"""The database schema (SQLAlchemy 2 ORM); Alembic migrations in ``migrations/`` own it.

Times are UTC seconds since the epoch (``*_s``), slots aligned to 15 min,
stored as 64-bit integers (PostgreSQL's ``integer`` ends in January 2038;
SQLite's ``INTEGER`` is 64-bit already, so it stays as it is there).
"""

from __future__ import annotations

from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    false,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from service.schemas.house import HouseSettings

# Seconds since the epoch: BIGINT on PostgreSQL, SQLite's (64-bit) INTEGER there.
Seconds = BigInteger().with_variant(Integer(), "sqlite")

OPEN_JOB = "status IN ('queued', 'running')"
# A house's settings are defined in service.schemas.house: one column each below (a test
# holds them together); the ORM's defaults are theirs, the migrations' server defaults
# what a row stored before the setting existed gets.
_DEFAULTS: dict[str, Any] = HouseSettings().model_dump()
RESISTANCE_JSON = text("""'{"kind": "resistance"}'""")
"""What a house stored before its heat source was a setting gets: resistance, COP 1."""


class Base(DeclarativeBase):
    type_annotation_map: ClassVar[dict[Any, Any]] = {dict[str, Any]: JSON, list[Any]: JSON}


class House(Base):
    __tablename__ = "houses"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    time_zone: Mapped[str] = mapped_column(String(64))
    latitude_deg: Mapped[float] = mapped_column(Float)
    longitude_deg: Mapped[float] = mapped_column(Float)
    floor_area_m2: Mapped[float] = mapped_column(Float)
    q_max_w: Mapped[float] = mapped_column(Float)
    mode: Mapped[str] = mapped_column(String(16))
    manual_setpoint_c: Mapped[float] = mapped_column(Float)
    strategy: Mapped[str] = mapped_column(String(16))
    error_mode: Mapped[str] = mapped_column(String(16))
    error_window: Mapped[int] = mapped_column(Integer)
    error_threshold_k: Mapped[float] = mapped_column(Float)
    horizon_slots: Mapped[int] = mapped_column(Integer, default=_DEFAULTS["horizon_slots"])
    training_days: Mapped[float] = mapped_column(Float, default=_DEFAULTS["training_days"])
    comfort: Mapped[dict[str, Any]] = mapped_column(JSON)
    active_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    # ErrorS counts control steps after this slot only (set when a job ends).
    window_start_s: Mapped[int] = mapped_column(Seconds, default=0)
    created_s: Mapped[int] = mapped_column(Seconds)
    # Created without a mode: shadow until its first own accepted identification.
    shadow_until_identified: Mapped[bool] = mapped_column(
        Boolean, default=False, server_default=false()
    )
    # Beyond the paper (0007): the back-off's quantile (None: the paper's band), the
    # peak term's weight (None: off) and what a command carries (power or setpoint).
    backoff_quantile: Mapped[float | None] = mapped_column(Float, nullable=True)
    peak_weight_per_kw: Mapped[float | None] = mapped_column(Float, nullable=True)
    command: Mapped[str] = mapped_column(
        String(16), default=_DEFAULTS["command"], server_default="power"
    )
    # 0008: learn the upper limit's back-off too (from the warm errors).
    backoff_upper: Mapped[bool] = mapped_column(
        Boolean, default=_DEFAULTS["backoff_upper"], server_default=false()
    )
    # 0010: what heats the house (HeatSourceIn's fields; resistance by default).
    heat_source: Mapped[dict[str, Any]] = mapped_column(
        JSON, default=lambda: dict(_DEFAULTS["heat_source"]), server_default=RESISTANCE_JSON
    )


class Sample(Base):
    __tablename__ = "samples"

    house_id: Mapped[str] = mapped_column(
        ForeignKey("houses.id", ondelete="CASCADE"), primary_key=True
    )
    time_s: Mapped[int] = mapped_column(Seconds, primary_key=True)
    t_in_c: Mapped[float | None] = mapped_column(Float, nullable=True)
    t_out_c: Mapped[float] = mapped_column(Float)
    ghi_wm2: Mapped[float] = mapped_column(Float)
    q_heat_w: Mapped[float | None] = mapped_column(Float, nullable=True)
    q_int_w: Mapped[float | None] = mapped_column(Float, nullable=True)
    received_s: Mapped[int] = mapped_column(Seconds)


class ForecastPoint(Base):
    __tablename__ = "forecasts"

    house_id: Mapped[str] = mapped_column(
        ForeignKey("houses.id", ondelete="CASCADE"), primary_key=True
    )
    time_s: Mapped[int] = mapped_column(Seconds, primary_key=True)
    t_out_c: Mapped[float] = mapped_column(Float)
    ghi_wm2: Mapped[float] = mapped_column(Float)
    q_int_w: Mapped[float | None] = mapped_column(Float, nullable=True)
    issued_s: Mapped[int] = mapped_column(Seconds)


class Override(Base):
    __tablename__ = "overrides"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    house_id: Mapped[str] = mapped_column(ForeignKey("houses.id", ondelete="CASCADE"), index=True)
    start_s: Mapped[int] = mapped_column(Seconds)
    end_s: Mapped[int] = mapped_column(Seconds)
    low_c: Mapped[float] = mapped_column(Float)
    high_c: Mapped[float] = mapped_column(Float)


class ParameterSet(Base):
    __tablename__ = "parameter_sets"
    __table_args__ = (UniqueConstraint("house_id", "version"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    house_id: Mapped[str] = mapped_column(ForeignKey("houses.id", ondelete="CASCADE"), index=True)
    version: Mapped[int] = mapped_column(Integer)
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16))  # accepted | rejected
    parent_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    trigger: Mapped[str] = mapped_column(String(32))  # default | upload | error_s | request
    reason: Mapped[str] = mapped_column(Text, default="")
    training_start_s: Mapped[int | None] = mapped_column(Seconds, nullable=True)
    training_end_s: Mapped[int | None] = mapped_column(Seconds, nullable=True)
    fit: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_s: Mapped[int] = mapped_column(Seconds)
    # 0009: the verdicts of the version's MPC check, by what they hold for (the code's
    # version and the MPC's settings): a takeover builds the MPC without the reference.
    mpc_checks: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)


class ControlStep(Base):
    __tablename__ = "control_steps"

    house_id: Mapped[str] = mapped_column(
        ForeignKey("houses.id", ondelete="CASCADE"), primary_key=True
    )
    slot_s: Mapped[int] = mapped_column(Seconds, primary_key=True)
    t_in_c: Mapped[float | None] = mapped_column(Float, nullable=True)
    predicted_c: Mapped[float | None] = mapped_column(Float, nullable=True)
    error_c: Mapped[float | None] = mapped_column(Float, nullable=True)
    error_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    ti_filt_c: Mapped[float] = mapped_column(Float)
    te_filt_c: Mapped[float] = mapped_column(Float)
    command_w: Mapped[float | None] = mapped_column(Float, nullable=True)
    setpoint_c: Mapped[float | None] = mapped_column(Float, nullable=True)
    """The indoor target sent to a device that takes setpoints (house ``command``)."""
    expected_w: Mapped[float | None] = mapped_column(Float, nullable=True)
    """With a setpoint: the plan's power, what the model assumes until the device reports."""
    mode: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(32))
    # None is SQL NULL (not JSON null), so that "has a plan" is ``plan IS NOT NULL``.
    plan: Mapped[dict[str, Any] | None] = mapped_column(
        JSON(none_as_null=True), nullable=True, deferred=True
    )
    version: Mapped[int] = mapped_column(Integer)
    solve_time_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    created_s: Mapped[int] = mapped_column(Seconds)
    # The verdict on the indoor reading (``ok``, ``missing``, ``spike``, ``stuck``;
    # only ``ok`` readings reach the predictor and identification) and the
    # plan's fallback flags, comma-separated.
    reading: Mapped[str | None] = mapped_column(String(16), nullable=True)
    flags: Mapped[str | None] = mapped_column(String(255), nullable=True)


class Job(Base):
    __tablename__ = "jobs"
    __table_args__ = (
        Index("ix_jobs_status", "status"),
        # One open job per house, enforced by the database against racing requests.
        Index(
            "uq_jobs_open_per_house",
            "house_id",
            unique=True,
            sqlite_where=text(OPEN_JOB),
            postgresql_where=text(OPEN_JOB),
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    house_id: Mapped[str] = mapped_column(ForeignKey("houses.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(String(16))  # identify
    trigger: Mapped[str] = mapped_column(String(32))  # error_s | request
    strategy: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16))  # queued | running | done | failed
    training_start_s: Mapped[int] = mapped_column(Seconds)
    training_end_s: Mapped[int] = mapped_column(Seconds)
    result_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    error: Mapped[str] = mapped_column(Text, default="")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    requested_s: Mapped[int] = mapped_column(Seconds)
    started_s: Mapped[int | None] = mapped_column(Seconds, nullable=True)
    finished_s: Mapped[int | None] = mapped_column(Seconds, nullable=True)
    # The replica that runs the job, and until when its claim holds: a replica renews
    # it while the job runs; one that died leaves it to expire, then to the others.
    claimed_by: Mapped[str | None] = mapped_column(String(64), nullable=True)
    lease_expires_s: Mapped[int | None] = mapped_column(Seconds, nullable=True)


class StepClaim(Base):
    """A replica's claim on a house's control step of one slot, until its lease expires.

    The step itself (``control_steps``) is what says a slot is done; a claim
    only keeps two replicas from computing the same step at once, and passes
    to another replica when its holder stops renewing it.
    """

    __tablename__ = "step_claims"
    __table_args__ = (Index("ix_step_claims_slot_s", "slot_s"),)

    house_id: Mapped[str] = mapped_column(
        ForeignKey("houses.id", ondelete="CASCADE"), primary_key=True
    )
    slot_s: Mapped[int] = mapped_column(Seconds, primary_key=True)
    owner: Mapped[str] = mapped_column(String(64))
    lease_expires_s: Mapped[int] = mapped_column(Seconds)


class Price(Base):
    """A house's price of a kWh over one 15-min slot (a day-ahead market's, or a tariff's)."""

    __tablename__ = "prices"

    house_id: Mapped[str] = mapped_column(
        ForeignKey("houses.id", ondelete="CASCADE"), primary_key=True
    )
    slot_s: Mapped[int] = mapped_column(Seconds, primary_key=True)
    price_per_kwh: Mapped[float] = mapped_column(Float)
    received_s: Mapped[int] = mapped_column(Seconds)


class BackoffRow(Base):
    """The back-off learned for a house's version (service.core.backoff), as of ``learned_s``.

    ``learned_s`` is the slot (data time, not the wall's) up to which it was
    learned; ``by_lead_k`` (N values) and ``by_clock_k`` (96 or None) in K, of the lower
    limit; ``up_by_lead_k`` and ``up_by_clock_k`` likewise of the upper one.
    """

    __tablename__ = "backoffs"

    house_id: Mapped[str] = mapped_column(
        ForeignKey("houses.id", ondelete="CASCADE"), primary_key=True
    )
    version: Mapped[int] = mapped_column(Integer, primary_key=True)
    learned_s: Mapped[int] = mapped_column(Seconds)
    quantile: Mapped[float] = mapped_column(Float)
    by_lead_k: Mapped[list[Any]] = mapped_column(JSON)
    by_clock_k: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    # The upper limit's margins (0008), None when the house learns none.
    up_by_lead_k: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    up_by_clock_k: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    readings: Mapped[int] = mapped_column(Integer)
    created_s: Mapped[int] = mapped_column(Seconds)


class Replica(Base):
    """A live ``heatmpc serve`` on this database, until its lease ends (docs/replicas.md).

    The houses are shared over the replicas whose lease has not ended, by
    rendezvous hashing of the house id; a replica that stops renewing its
    lease leaves its houses to the others.
    """

    __tablename__ = "replicas"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    started_s: Mapped[int] = mapped_column(Seconds)
    lease_expires_s: Mapped[int] = mapped_column(Seconds)
