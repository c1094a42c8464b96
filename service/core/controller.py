"""One house's controller: everything a slot needs besides the step, decided in one place.

For slot k of a house, from its settings (:class:`HouseConfig`) and what its
controller carries (:class:`ControllerState`)::

    relearn_due(k) → relearn (the back-off of both limits, from the house's record)
    horizon_inputs(k): weather, band, prices known by then, both back-offs, the peak so far,
                      the heat source's COP and limit per slot
    step(k):          service.core.step.control_step → (state, decision)
    adopt(version):   a re-identification's accepted set becomes the active version

:func:`horizon_inputs`, :func:`relearn_due`, :func:`relearn`, :func:`adopt`,
:func:`refit_seed` and :func:`step` are the rules (the power a command is expected to draw is
the decision's own, :attr:`~service.core.step.Decision.expected_w`); two adapters feed them
and have none of their own: the in-process closed loop
(:mod:`service.core.closed_loop`), which keeps the state in memory, and the
service (:mod:`service.control`), which keeps each owned house's state
resident between slots and stores what it must survive (the steps, the
back-off of each version) so that it can rebuild it after a restart, a
takeover or a new version.

When the back-off is learned (the same rule for both adapters): after the
step of slot k, for slot k+1, from the house's record up to and including
slot k, when :func:`relearn_due` says so for slot k+1 (daily at the house's
own phase, :attr:`HouseConfig.phase_s`, and at once for a new version);
and before a step whose margins are not its version's (a version adopted
between two slots). The service learns after publishing the slot's
command, never between a reading and its command.

The prices of the horizon: those the adapter knows for each slot (NaN
where none), and with :attr:`HouseConfig.price_publish_hour` only those a
day-ahead market has published by slot k (:func:`~service.core.prices.known_until_s`);
none finite is no price at all (the paper's least energy).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from service.core.backoff import (
    Backoff,
    BackoffSettings,
    learned,
    prior_backoff,
    with_predecessor,
)
from service.core.backoff import relearn_due as period_passed
from service.core.comfort import ComfortSchedule, Override
from service.core.gains import GainsProfile
from service.core.heat_source import RESISTANCE, HeatSource
from service.core.horizon import Forecast, HorizonInputs, build_inputs, slot_starts
from service.core.prices import known_until_s
from service.core.series import SLOT_S, Series
from service.core.step import (
    Decision,
    HouseState,
    ModelVersion,
    StepRules,
    control_step,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
DAY_S = 86400


def phase_of(house_id: str) -> int:
    """A house's own slot of the day for the daily learning: a fleet spreads over the day."""
    return (zlib.crc32(house_id.encode()) % (DAY_S // SLOT_S)) * SLOT_S


@dataclass(frozen=True, slots=True)
class HouseConfig:
    """A house's settings, as its controller reads them.

    ``backoff`` None is the paper's band (no margins); its ``upper`` learns
    the upper limit's margin too. ``peak_weight_per_kw`` None: no peak term.
    ``price_publish_hour`` None: every price the adapter holds is known.
    """

    rules: StepRules = field(default_factory=StepRules)
    horizon_slots: int = 96
    time_zone: str = "Europe/Oslo"
    schedule: ComfortSchedule = field(default_factory=ComfortSchedule)
    gains: GainsProfile = field(default_factory=GainsProfile)
    backoff: BackoffSettings | None = None
    peak_weight_per_kw: float | None = None
    price_publish_hour: int | None = None
    phase_s: int = 0
    """The slot of the day (UTC seconds after midnight) of the daily learning."""
    heat_source: HeatSource = RESISTANCE
    """What heats the house (:mod:`service.core.heat_source`): a heat pump's COP and limit
    at each slot's forecast outdoor temperature go into the horizon."""

    def __post_init__(self) -> None:
        if self.horizon_slots < 1:
            raise ValueError(f"horizon_slots: expected ≥ 1, got {self.horizon_slots}")
        if not 0 <= self.phase_s < DAY_S or self.phase_s % SLOT_S:
            raise ValueError(f"phase_s: expected a slot start within a day, got {self.phase_s}")


@dataclass(frozen=True, slots=True)
class Margins:
    """The back-offs in force: of the lower limit and of the upper one (None: off), learned
    for ``version`` at ``learned_s`` (the slot they were learned for)."""

    lower: Backoff
    upper: Backoff | None
    version: int
    learned_s: int


@dataclass(frozen=True, slots=True)
class ControllerState:
    """What a house's controller carries from one slot to the next.

    ``step`` is the step's own state; ``margins`` the back-offs in force
    (None: none learned yet, or the back-off off); ``predecessor`` the
    margins in force when the active version was adopted, and
    ``fitted_until_s`` the end of that version's fit data (UTC seconds,
    exclusive; None for a version not fitted to the house's record).
    """

    step: HouseState = field(default_factory=HouseState)
    margins: Margins | None = None
    predecessor: Margins | None = None
    fitted_until_s: int | None = None


def prior(config: HouseConfig, version: int, slot_s: int) -> Margins | None:
    """The documented prior of both margins, as learned for ``version`` at ``slot_s``; None
    with the back-off off. A house starts with it: it learns at its phase, not at once."""
    s = config.backoff
    if s is None:
        return None
    b = Backoff(prior_backoff(config.horizon_slots, s))
    return Margins(b, b if s.upper else None, version, slot_s)


def relearn_due(config: HouseConfig, state: ControllerState, version: int, slot_s: int) -> bool:
    """Whether the margins are to be learned for slot ``slot_s``: a boundary of the period
    passed since they were learned (from the house's phase), or they are another version's."""
    s, m = config.backoff, state.margins
    if s is None:
        return False
    if m is None or m.version != version:
        return True
    if m.lower.by_lead_k.shape[0] != config.horizon_slots or (m.upper is None) == s.upper:
        return True  # a new horizon, or the upper margin switched on or off
    return period_passed(
        slot_s,
        s,
        version=version,
        learned_version=m.version,
        learned_s=m.learned_s,
        phase_s=config.phase_s,
    )


def relearn(
    config: HouseConfig,
    state: ControllerState,
    version: ModelVersion,
    record: Series | None,
    slot_s: int,
) -> ControllerState:
    """The margins of ``version`` learned for slot ``slot_s`` from ``record``, the house's
    record of the ``history_days`` before it (:func:`~service.core.backoff.learned`),
    floored by the predecessor's while that history overlaps the version's fit data
    (:func:`~service.core.backoff.with_predecessor`)."""
    s = config.backoff
    if s is None:
        return replace(state, margins=None)
    before = state.predecessor

    def margin(warm: bool, floor: Backoff | None) -> Backoff:
        found = learned(version.params, record, config.horizon_slots, s, warm=warm)
        if floor is not None and floor.by_lead_k.shape != found.by_lead_k.shape:
            floor = None  # learned for another horizon
        return with_predecessor(
            found, floor, now_s=slot_s, fitted_until_s=state.fitted_until_s, settings=s
        )

    lower = margin(False, None if before is None else before.lower)
    upper = margin(True, None if before is None else before.upper) if s.upper else None
    return replace(state, margins=Margins(lower, upper, version.version, slot_s))


def adopt(
    state: ControllerState, x_pred: FloatArray | None, fitted_until_s: int | None
) -> ControllerState:
    """A new version takes over: its state ``x[k|k−1]`` (None: from the next reading), the
    margins in force become its predecessor's floor, ``fitted_until_s`` the end of its fit."""
    pair = None if x_pred is None else (float(x_pred[0]), float(x_pred[1]))
    return replace(
        state,
        step=replace(state.step, x_pred=pair),
        predecessor=state.margins,
        fitted_until_s=fitted_until_s,
    )


def horizon_inputs(
    config: HouseConfig,
    state: ControllerState,
    slot_s: int,
    *,
    forecast: Forecast | None = None,
    history: Series | None = None,
    overrides: tuple[Override, ...] | list[Override] = (),
    price_per_kwh: FloatArray | None = None,
    hour_used_kwh: float = 0.0,
) -> HorizonInputs:
    """The horizon of slot ``slot_s``: the forecast (else persistence from ``history``), the
    band with its overrides, the gains, the prices known by then, the margins in force (the
    prior when none are learned), the peak term with the heat of the hour so far, and a
    heat pump's COP and thermal limit at each slot's outdoor temperature.

    ``price_per_kwh``: the prices the adapter holds for the horizon's slots (shape
    (N,), NaN where none), or None. ``hour_used_kwh``: :func:`hour_used_kwh`.
    """
    n = config.horizon_slots
    inputs = build_inputs(
        slot_s,
        n,
        time_zone=config.time_zone,
        schedule=config.schedule,
        overrides=overrides,
        forecast=forecast,
        history=history,
        gains=config.gains,
    )
    price = None
    if price_per_kwh is not None:
        price = np.array(price_per_kwh, dtype=float)
        if config.price_publish_hour is not None:
            until = known_until_s(slot_s, config.time_zone, config.price_publish_hour)
            price[slot_starts(slot_s, n) >= until] = np.nan
        if not np.isfinite(price).any():
            price = None
    margins = state.margins if config.backoff is not None else None  # off: the paper's band
    if config.backoff is not None and (margins is None or margins.lower.by_lead_k.shape[0] != n):
        margins = prior(config, 0, slot_s)
    backoff_k = backoff_up_k = None
    if margins is not None:
        backoff_k = margins.lower.for_horizon(slot_s)
        if margins.upper is not None and config.backoff is not None and config.backoff.upper:
            backoff_up_k = margins.upper.for_horizon(slot_s)
    source = config.heat_source
    return replace(
        inputs,
        cop=source.cop_at(inputs.t_out_c) if source.is_heat_pump else None,
        q_heat_max_w=source.limit_w(inputs.t_out_c, config.rules.q_max_w)
        if source.is_heat_pump
        else None,
        price_per_kwh=price,
        backoff_k=backoff_k,
        backoff_up_k=backoff_up_k,
        peak_weight_per_kw=config.peak_weight_per_kw,
        peak_hour_used_kwh=hour_used_kwh if config.peak_weight_per_kw is not None else 0.0,
    )


def hour_used_kwh(slot_s: int, time_s: IntArray, q_heat_w: FloatArray) -> float:
    """The heat of slot ``slot_s``'s clock hour (UTC) before it (kWh): what the peak term's
    first hour holds already. ``time_s``, ``q_heat_w``: the house's slots and their power."""
    hour_s = slot_s // 3600 * 3600
    before = (time_s >= hour_s) & (time_s < slot_s)
    return float(np.asarray(q_heat_w)[before].sum()) * SLOT_S / 3600 / 1000


def refit_seed(previous: int, base: int = 0) -> int:
    """The seed of a house's re-identification: ``base`` plus the number of re-identifications
    the house ran before it, so that the same house on the same record fits the same set
    whichever adapter runs it."""
    return base + previous


def step(
    config: HouseConfig,
    state: ControllerState,
    reading_c: float,
    inputs: HorizonInputs,
    version: ModelVersion,
    rules: StepRules | None = None,
) -> tuple[ControllerState, Decision]:
    """The slot's decision (:func:`~service.core.step.control_step`) under the house's rules,
    or ``rules`` where the adapter runs the house otherwise (a warm-up under a thermostat)."""
    after, decision = control_step(
        state.step, reading_c, inputs, version, config.rules if rules is None else rules
    )
    return replace(state, step=after), decision
