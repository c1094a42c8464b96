"""A back-off of the lower comfort limit learned from the house's own errors.

The paper's MPC plans to the exact edge of the band, so every prediction
that comes out warmer than the house is a cold room. A chance constraint
asks instead that ``P(Ti[j] ≥ T_low[j]) ≥ q`` at each lead time ``j``; with
the open-loop error ``e_h = Ti_predicted − Ti_measured`` at lead time ``h``
(positive: the house came out colder than predicted) it is met by planning to

    T_low[j] + b[j + 1],   b[h] = max(0, Q_q(e_h)),   h = 1..N

with ``Q_q`` the empirical ``q``-quantile (default 95 %) of the errors at
lead ``h``. The errors are those of adaptation's scorer
(:mod:`service.core.adaptation`): over a :class:`Series` of the house's own
records, from every slot the version's predictor (filtered up to that slot)
runs open loop through the applied inputs, and each measured slot of the
next ``N`` is compared with it (:class:`~service.core.identify.PredictionError`,
``multi_step``, stride 1).

With too little history (fewer than ``min_starts`` start points with a
measurement at a lead time), the documented prior

    b[h] = min(prior_cap_k, prior_k_per_sqrt_slot · √h)

holds at that lead: 0.05 K·√h capped at 0.5 K, an error that grows like a
random walk to about 0.5 K a day ahead, the size of the 24-h RMSE of the fits on
the emulated house. The back-off shrinks as the model proves itself, and
costs little energy on a good model.

A quantile pooled over every start time dilutes an error that comes once
a day at one moment: on the heavy brick house, the 3R2C model over-predicts
the slot after the morning warm-up pulse by 0.3 K every day, while the
pooled back-off at short leads is 0.1 K. So a second margin is learned by
the time of day of the target slot: ``c[s]``, the ``q``-quantile of the
errors at the short leads (1..``clock_leads``, 2 h) of the targets that end
slot ``s`` of the day (UTC, 96 slots), and the back-off of a horizon is

    b[j] = max(b_lead[j + 1], c[slot of the day at the end of slot j])

each a quantile of the errors under a condition the slot meets, so the
chance constraint holds under both (:class:`Backoff`). With fewer than
``min_clock_errors`` errors at a time of day, ``c`` is 0 there. The moment
of that error moves by a slot from day to day with the weather (the pulse
ends when the house is warm), so each slot takes the largest margin of its
neighbours, ``c[s] = max(c_q[s − w], …, c_q[s + w])`` with ``w =
clock_window`` (1), circular over midnight. With each slot's own quantile,
the cold rooms left over two winter months of the beyond experiment sat at
07:00 and 07:15 (the first two slots of the day's band); the window took
0.20 of the passive house's 0.30 Kh there and 0.15 of the brick house's
0.35 Kh, for 0.4 % and 0.1 % more energy.

A new version is fitted to the last days of the same record the margins
are learned from, and the fit minimises its error there: its errors on the
days it was fitted to are smaller than those it will make. So while the
history (the last ``history_days`` before ``t``) still overlaps the data
the version was fitted to (up to ``t_fit``), the margins of the version it
replaced stay a floor (``keep_predecessor``, :func:`with_predecessor`):

    b = max(b_learned, b_predecessor)   while   t − history_days < t_fit

elementwise over both margins; after that, only the version's own
out-of-sample errors count. The closed loop and the service share the rule.

The other tail guards the upper limit, with ``upper`` (off by default):
the same margins of the warm errors ``measured − predicted``, by which the
plan lowers ``T_up`` (:attr:`~service.core.horizon.HorizonInputs.t_up_effective_c`).
A plan that stores heat against a price runs the radiators flat out, and
the upper limit is then where its errors show.

The margin is capped at ``cap_k`` (2 K): a model that far off is for the
adaptation rule to replace, not for the comfort band to absorb.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.core.identify import IdentificationError, PredictionError, estimate_te0
from service.core.model import Params3R2C
from service.core.series import SLOT_S, Series

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class BackoffSettings:
    """How the back-off is learned: the quantile, the prior, how much history."""

    quantile: float = 0.95
    min_starts: int = 96
    prior_k_per_sqrt_slot: float = 0.05
    prior_cap_k: float = 0.5
    cap_k: float = 2.0
    history_days: float = 7.0
    """The records it learns from: the last ``history_days`` (the closed loop's)."""
    update_every_h: float = 24.0
    """How often the closed loop learns it again from its records."""
    by_clock: bool = True
    """Learn the time-of-day margin ``c`` too (module docstring)."""
    upper: bool = False
    """Learn a margin of the upper limit from the warm errors too."""
    clock_leads: int = 8
    min_clock_errors: int = 28
    clock_window: int = 1
    """The time-of-day margin of slot ``s``: the largest of slots ``s ± clock_window``."""
    keep_predecessor: bool = True
    """The replaced version's margins a floor while the history overlaps the new one's fit
    data (:func:`with_predecessor`)."""

    def __post_init__(self) -> None:
        if not 0.5 <= self.quantile < 1.0:
            raise ValueError(f"quantile: expected in [0.5, 1), got {self.quantile}")
        if self.min_starts < 1 or self.history_days <= 0 or self.update_every_h <= 0:
            raise ValueError("min_starts, history_days and update_every_h must be positive")
        if self.clock_window < 0:
            raise ValueError("clock_window must not be negative")
        if not 0 <= self.prior_cap_k <= self.cap_k:
            raise ValueError("prior_cap_k must lie between 0 and cap_k")


def prior_backoff(horizon: int, settings: BackoffSettings) -> FloatArray:
    """The prior ``b[h]`` (K), h = 1..horizon, shape (horizon,)."""
    lead = np.arange(1, horizon + 1, dtype=float)
    return np.asarray(
        np.minimum(settings.prior_cap_k, settings.prior_k_per_sqrt_slot * np.sqrt(lead))
    )


SLOTS_PER_DAY = 86400 // SLOT_S


def relearn_due(
    now_s: int,
    settings: BackoffSettings,
    *,
    version: int,
    learned_version: int | None,
    learned_s: int | None,
    phase_s: int = 0,
) -> bool:
    """Learn the back-off again at ``now_s``: never learned, learned for another version, or a
    boundary of the period (``update_every_h``, from ``phase_s``) passed since ``learned_s``.

    The closed loop and the service share this rule. The closed loop's phase
    is the end of its warm-up; the service gives each house a phase of its own
    so that a fleet's houses learn spread over the day, not all in one slot.
    """
    if learned_s is None or learned_version != version:
        return True
    every = max(SLOT_S, round(settings.update_every_h * 3600 / SLOT_S) * SLOT_S)
    return (now_s - phase_s) // every > (learned_s - phase_s) // every


@dataclass(frozen=True, slots=True)
class Backoff:
    """The margins learned: by lead time ``b_lead`` (N,), and by time of day ``c`` (96,)."""

    by_lead_k: FloatArray
    by_clock_k: FloatArray | None = None

    def for_horizon(self, start_s: int) -> FloatArray:
        """``b[j]`` of the horizon from ``start_s`` (module docstring), shape (N,)."""
        if self.by_clock_k is None:
            return self.by_lead_k
        n = self.by_lead_k.shape[0]
        ends = start_s + SLOT_S * np.arange(1, n + 1, dtype=np.int64)
        clock = self.by_clock_k[(ends // SLOT_S) % SLOTS_PER_DAY]
        return np.asarray(np.maximum(self.by_lead_k, clock))


def lead_time_errors(
    params: Params3R2C, series: Series, horizon: int, te0_c: float | None = None
) -> tuple[FloatArray, NDArray[np.int64], NDArray[np.int64]]:
    """Open-loop errors ``predicted − measured`` (K), their lead times (1..horizon) and the
    times of their targets (UTC seconds, the slot's start whose reading is compared).

    From every slot of ``series`` (stride 1) the predictor of ``params``,
    started at the first row with the envelope at ``te0_c`` (estimated from
    ``series`` when None), runs ``horizon`` slots without correction; only
    measured slots count. Empty arrays when the series is shorter than the horizon.
    """
    empty = np.empty(0, dtype=np.int64)
    try:
        errors = PredictionError(series, horizon=horizon, stride=1)
    except IdentificationError:  # no indoor measurement at all
        return np.empty(0), empty, empty
    if not errors.has_horizon:
        return np.empty(0), empty, empty
    te0 = estimate_te0(params, series) if te0_c is None else te0_c
    theta = np.r_[params.vector(), params.gain, te0]
    measured_minus_predicted = errors.errors(theta, "multi_step")
    # The errors come row by row of the (start, lead) windows where a measurement is.
    row, column = np.nonzero(errors.window_mask)
    target = series.time_s[errors.window_index[row, column]].astype(np.int64)
    return -measured_minus_predicted, column.astype(np.int64) + 1, target


def learned_backoff(
    params: Params3R2C,
    series: Series | None,
    horizon: int,
    settings: BackoffSettings | None = None,
) -> FloatArray:
    """``b[h]`` (K, shape (horizon,)): the ``q``-quantile of the cold errors at each lead.

    Leads with fewer than ``min_starts`` errors take the prior; every value
    lies in ``[0, cap_k]``.
    """
    return learned(params, series, horizon, settings).by_lead_k


def learned(
    params: Params3R2C,
    series: Series | None,
    horizon: int,
    settings: BackoffSettings | None = None,
    *,
    warm: bool = False,
) -> Backoff:
    """Both margins of the module docstring from ``series``; the prior without history.

    Of the cold errors (the lower limit's), or with ``warm`` of the warm ones.
    """
    s = settings or BackoffSettings()
    out = prior_backoff(horizon, s)
    if series is None or len(series) <= horizon:
        return Backoff(out)
    cold, lead, target_s = lead_time_errors(params, series, horizon)
    if cold.size == 0:
        return Backoff(out)
    if warm:
        cold = -cold
    clock = _by_clock(cold, lead, target_s, s) if s.by_clock else None
    order = np.argsort(lead, kind="stable")
    cold, lead = cold[order], lead[order]
    bounds = np.searchsorted(lead, np.arange(1, horizon + 2))
    for h in range(horizon):
        at_lead = cold[bounds[h] : bounds[h + 1]]
        if at_lead.size >= s.min_starts:
            out[h] = float(np.quantile(at_lead, s.quantile))
    return Backoff(np.clip(out, 0.0, s.cap_k), clock)


def floored(backoff: Backoff, floor: Backoff | None) -> Backoff:
    """``max(backoff, floor)`` elementwise over both margins; a missing ``c`` counts as 0.

    The lead margins must have the same length (the same horizon).
    """
    if floor is None:
        return backoff
    if floor.by_lead_k.shape != backoff.by_lead_k.shape:
        raise ValueError(
            f"floor: expected {backoff.by_lead_k.shape[0]} lead times, "
            f"got {floor.by_lead_k.shape[0]}"
        )
    lead = np.maximum(backoff.by_lead_k, floor.by_lead_k)
    if backoff.by_clock_k is None or floor.by_clock_k is None:
        clock = backoff.by_clock_k if floor.by_clock_k is None else floor.by_clock_k
    else:
        clock = np.maximum(backoff.by_clock_k, floor.by_clock_k)
    return Backoff(np.asarray(lead), None if clock is None else np.asarray(clock))


def with_predecessor(
    backoff: Backoff,
    predecessor: Backoff | None,
    *,
    now_s: int,
    fitted_until_s: int | None,
    settings: BackoffSettings,
) -> Backoff:
    """``backoff`` learned at ``now_s``, floored by the replaced version's ``predecessor``
    while ``now_s − history_days < fitted_until_s`` (module docstring).

    ``fitted_until_s`` is the end of the data the version was fitted to (UTC
    seconds, exclusive); None for a version not fitted to the house's record
    (a default or an upload), which has no floor; so has one with no
    ``predecessor`` or with ``keep_predecessor`` off.
    """
    if not settings.keep_predecessor or predecessor is None or fitted_until_s is None:
        return backoff
    if now_s - round(settings.history_days * 86400) >= fitted_until_s:
        return backoff
    return floored(backoff, predecessor)


def _by_clock(
    cold: FloatArray, lead: NDArray[np.int64], target_s: NDArray[np.int64], s: BackoffSettings
) -> FloatArray:
    """``c`` (96,): the quantile of the short-lead errors by the target's slot of the day.

    A reading at a slot's start is the temperature at the end of the slot
    before, where the band of that slot applies: ``c`` is indexed by that instant.
    """
    short = lead <= s.clock_leads
    slot = (target_s[short] // SLOT_S) % SLOTS_PER_DAY
    values = cold[short]
    out = np.zeros(SLOTS_PER_DAY)
    for c in range(SLOTS_PER_DAY):
        at = values[slot == c]
        if at.size >= s.min_clock_errors:
            out[c] = float(np.quantile(at, s.quantile))
    # c[s] = max over c_q[s - w .. s + w], circular over midnight.
    out = np.max([np.roll(out, shift) for shift in range(-s.clock_window, s.clock_window + 1)], 0)
    return np.asarray(np.clip(out, 0.0, s.cap_k))
