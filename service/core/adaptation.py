"""The adaptation rule of the paper (Algorithms 1 and 2): ErrorS and re-identification.

ErrorS at step k is the sum of absolute prediction errors of the indoor
temperature over the last ``window`` steps (12, i.e. 3 h); above
``threshold`` (5 K) it asks for a re-identification. Two predictions, as
docs/design.md describes (``open_loop`` is the default):

``one_step``
    ``|y_j − Ti[j|j−1]|``: each sample against the prediction made one step
    before it, with the innovation of that step taken in.
``open_loop``
    the model runs from the filtered state ``x[k−w|k−w]`` through the applied
    inputs, without correction, and each of the next ``w`` samples is
    compared with that run: the error of a 3-hour forecast.

Strategies: ``lti`` never re-fits; ``partial`` re-fits ``Ai`` alone
(Algorithm 1); ``full`` re-fits all seven parameters and the Kalman gain
(Algorithm 2). No update before ``min_history_days`` of operation; one
job at a time; the job trains on the last ``training_days``.

The re-fit minimises what it is judged on (``objective``, ``multi_step`` by
default): the RMSE of the open-loop predictions over the ErrorS window
from every slot of the fitted days, started from the active set (its
values, the noise whose gain is its own, and the envelope temperature that
suits it), so that a candidate is not worse than the active set on the
fitted days (when the active set lies inside the search box). Fitted on the one-step error
instead (the paper's, ``objective="one_step"``), most partial re-fits came
out a hair worse on that score and were rejected (docs/design.md gives the
figures).

Acceptance. A candidate is accepted only if it is physical (a
:class:`~service.core.model.Params3R2C` exists, and it describes a house:
see :func:`physical_problems`) and predicts better than the
active set on the days it was fitted to, and no worse on the last day of the
training window, which the fit does not see (held out), than
``holdout_tolerance`` (10 %) above the active set, and no worse there than
``holdout_floor_k`` (1.0 K) whatever the active set did. "Predicts" is the
RMSE of the open-loop predictions over the ErrorS window from every slot,
the state carried through the whole window by each set's own predictor. The
tolerance is the noise of a one-day score: on the example house, the true
parameters scored up to 17 % worse than a wrong set on a cloudy held-out
day, while two equally good sets differed by up to 6 %; a strict "better on
the day" rejected true improvements as often as it kept out bad fits.

Three rules come before the scores and one after (:func:`reidentify`), for
what a sunny house showed (docs/design.md gives the figures):

- What the data cannot see: with the heating's standard deviation over the
  fitted days below ``min_heating_std_w`` (150 W), the heater's effect is
  not in them, and a full re-fit's ``Ci`` (what sets the response to heat)
  is the swarm's chance; the candidate's response to an hour of 1 kW
  (:func:`heat_response_k`) must then stay within ``heat_response_factor``
  (2) of its parent's, or the fit is made again with ``Ci`` held at the
  parent's (:func:`heat_problem`), refused if even that moves it.
- An estimate at a bound of its search
  (:func:`~service.core.identify.bound_problems`: an aperture of 1e-35 m² is
  the search pressed against zero, not an estimate) must be proved by the
  data (:func:`bound_proof`): the candidate beats its parent on the held-out
  day by ``bound_margin`` (10 %), and the same fit with those parameters held
  at the parent's values is 10 % worse than it there. Unproved, that held fit
  is the candidate. Refusing such candidates outright kept the true model
  out (a house without sun is ``Ai`` = 0; the drifting example house's full
  re-fits put ``Ae`` at zero), and accepting them when no worse let in sets
  with both capacities at their bounds.
- After the scores, the MPC on the candidate (:func:`mpc_problems`): built,
  with its check against the reference, and solved at a few slots of the
  held-out day from the candidate's own states; a failed solve refuses it.

Otherwise the candidate is kept as a rejected version with the reason; the
reason of an accepted one names what the rules held or proved.

After a job ends, accepted or rejected, the ErrorS window restarts empty:
the errors it held were made by a model that is no longer the one in force
(accepted), or they are the same data that just failed to give a better
model (rejected), so a new request needs ``window`` fresh steps of evidence.
A partially adaptive controller whose error stays high therefore re-fits at
most every 3 hours, as the paper's did "continuously".
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from itertools import pairwise
from typing import Final, Literal

import numpy as np
from numpy.typing import NDArray

from service.core.comfort import ComfortSchedule
from service.core.horizon import Forecast, build_inputs
from service.core.identify import (
    GAIN,
    OBJECTIVES,
    Identification,
    IdentificationError,
    Objective,
    PredictionError,
    bound_problems,
    estimate_te0,
    identify,
)
from service.core.kalman import SeriesFilter, filtered_states
from service.core.model import PHYSICAL, DiscreteModel, Params3R2C
from service.core.mpc import FAST_PATH_FAILED, INACCURATE, MPC, OPTIMAL, SAFE_COMMAND, MPCSettings
from service.core.series import Series

FloatArray = NDArray[np.float64]
Strategy = Literal["lti", "partial", "full"]
ErrorMode = Literal["one_step", "open_loop"]
STRATEGIES: Final = ("lti", "partial", "full")
ERROR_MODES: Final = ("one_step", "open_loop")
SLOTS_PER_DAY: Final = 96


@dataclass(frozen=True, slots=True)
class AdaptationSettings:
    strategy: Strategy = "lti"
    error_mode: ErrorMode = "open_loop"
    window: int = 12
    threshold_k: float = 5.0
    min_history_days: float = 7.0
    training_days: float = 7.0
    holdout_days: float = 1.0
    holdout_tolerance: float = 0.10
    objective: Objective = "multi_step"
    """What a re-fit minimises: ``multi_step`` over ``window`` steps from every slot (judged)."""
    holdout_floor_k: float = 1.0
    """The held-out 3-h RMSE (K) above which a candidate is refused, however its parent did."""
    bound_margin: float = 0.10
    """What "clearly" is when the data must prove an estimate at a bound (a share)."""
    min_heating_std_w: float = 150.0
    """The heating's standard deviation over the fitted days (W) below which the heater's
    effect is not seen: the candidate's response to heat is then held to its parent's."""
    heat_response_factor: float = 2.0
    """How far (a factor either way) an unexcited candidate's response to heat may move."""

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy: expected one of {STRATEGIES}, got {self.strategy!r}")
        if self.error_mode not in ERROR_MODES:
            raise ValueError(f"error_mode: expected one of {ERROR_MODES}, got {self.error_mode!r}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective: expected one of {OBJECTIVES}, got {self.objective!r}")
        if self.window < 1 or self.threshold_k <= 0:
            raise ValueError("window must be at least 1 and threshold_k positive")
        if not 0 < self.holdout_days < self.training_days:
            raise ValueError("holdout_days must be positive and shorter than training_days")
        if not self.holdout_floor_k > 0:
            raise ValueError(f"holdout_floor_k: must be positive, got {self.holdout_floor_k!r}")
        if not 0 <= self.bound_margin < 1:
            raise ValueError(f"bound_margin: expected 0 <= margin < 1, got {self.bound_margin!r}")
        if not self.min_heating_std_w >= 0:
            raise ValueError(
                f"min_heating_std_w: must be non-negative, got {self.min_heating_std_w!r}"
            )
        if not self.heat_response_factor > 1:
            raise ValueError(
                f"heat_response_factor: must be above 1, got {self.heat_response_factor!r}"
            )


@dataclass(frozen=True, slots=True)
class StepRecord:
    """What the monitor keeps of a control step: ``y[k]``, ``x[k|k]`` and ``u[k]``."""

    y: float
    x_filt: tuple[float, float]
    u: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class Monitor:
    """The ErrorS window: the last ``window + 1`` control steps, oldest first."""

    records: tuple[StepRecord, ...] = ()

    def push(self, record: StepRecord, window: int) -> Monitor:
        return Monitor(records=(*self.records, record)[-(window + 1) :])

    def error_s(self, model: DiscreteModel, mode: ErrorMode, window: int) -> float | None:
        """ErrorS over the last ``window`` steps (K), or ``None`` until the window is full.

        Steps without a measurement add nothing.
        """
        if len(self.records) < window + 1:
            return None
        records = self.records[-(window + 1) :]
        x = np.array(records[0].x_filt)
        total = 0.0
        for before, now in pairwise(records):
            start = x if mode == "open_loop" else np.array(before.x_filt)
            x = model.F @ start + model.G @ np.array(before.u)
            if np.isfinite(now.y):
                total += abs(now.y - float(x[0]))
        return total


def wants_update(
    settings: AdaptationSettings,
    error_s: float | None,
    history_slots: int,
    job_running: bool,
) -> bool:
    """Algorithms 1 and 2: ask for a re-identification now?"""
    if settings.strategy == "lti" or job_running or error_s is None:
        return False
    if history_slots < settings.min_history_days * SLOTS_PER_DAY:
        return False
    return error_s > settings.threshold_k


@dataclass(frozen=True, slots=True)
class Verdict:
    accepted: bool
    reason: str
    active_scores_c: tuple[float, float] | None = None
    candidate_scores_c: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class Reidentification:
    """A job's outcome: the candidate (if a fit came out) and the verdict on it."""

    candidate: Identification | None
    verdict: Verdict
    training_start_s: int
    training_end_s: int


@dataclass(frozen=True, slots=True)
class MPCCheck:
    """What the MPC check of a candidate needs of its house (:func:`mpc_problems`)."""

    settings: MPCSettings = field(default_factory=MPCSettings)
    time_zone: str = "Europe/Oslo"
    schedule: ComfortSchedule = field(default_factory=ComfortSchedule)
    slots: int = 4
    """Slots of the held-out day solved, evenly spaced; the warmest state's besides."""


def reidentify(
    settings: AdaptationSettings,
    active: Params3R2C,
    data: Series,
    *,
    seed: int = 0,
    check: MPCCheck | None = None,
) -> Reidentification:
    """Fit a candidate on ``data`` (the training window) and judge it against ``active``.

    The one acceptance of both the service's jobs and the in-process loop, in
    order (the module doc gives the reasons): a fit of the days before the
    held-out one; with too little heating on them to see the heater, a
    response to heat held to the parent's (:func:`heat_problem`, re-fitted
    with ``Ci`` at the parent's); an estimate at a bound of the search proved
    by the data or held at the parent's (:func:`bound_proof`); the scores
    (:func:`judge`, the floor included); the MPC on the candidate over its
    held-out day (:func:`mpc_problems`, with ``check``; ``None``: not run).
    """
    holdout = round(settings.holdout_days * SLOTS_PER_DAY)
    fit_part = data.slice(0, len(data) - holdout)
    window = (int(data.time_s[0]), int(data.time_s[-1]) + 900)
    only = ["Ai"] if settings.strategy == "partial" else None

    def fit(names: list[str] | None) -> Identification:
        return identify(
            fit_part,
            objective=settings.objective,
            horizon=settings.window,
            stride=1,
            only=names,
            init=active,
            seed=seed,
        )

    try:
        candidate = fit(only)
    except IdentificationError as err:
        return Reidentification(None, Verdict(False, f"rejected: no fit ({err})"), *window)
    notes: list[str] = []

    def outcome(fitted: Identification | None, verdict: Verdict) -> Reidentification:
        if notes:
            verdict = replace(verdict, reason=verdict.reason + "; " + "; ".join(notes))
        return Reidentification(fitted, verdict, *window)

    scorer = _Scorer(data, len(fit_part), settings.window)
    try:
        unseen = heat_problem(settings, active, candidate, fit_part)
        if unseen is not None and "Ci" in candidate.fit.estimated:
            held_ci = fit([n for n in PHYSICAL if n != "Ci"] + ["K"])
            problem = heat_problem(settings, active, held_ci, fit_part)
            if problem is not None:
                reason = f"rejected: {problem}, with Ci held at the parent's as well"
                return outcome(held_ci, Verdict(False, reason))
            notes.append(f"Ci held at the parent's (the fit had {unseen})")
            candidate = held_ci
        elif unseen is not None:
            return outcome(candidate, Verdict(False, f"rejected: {unseen}"))
        proven, note = bound_proof(settings, active, candidate, scorer, fit)
    except IdentificationError as err:
        return outcome(candidate, Verdict(False, f"rejected: no fit ({err})"))
    if proven is None:
        return outcome(candidate, Verdict(False, f"rejected: {note}"))
    if note:
        notes.insert(0, note)
    candidate = proven
    verdict = judge(
        active,
        candidate,
        data,
        len(fit_part),
        settings.window,
        settings.holdout_tolerance,
        floor_k=settings.holdout_floor_k,
    )
    if verdict.accepted and check is not None:
        failed, solved = mpc_problems(
            candidate.params, candidate.fit.te0_c, data, len(fit_part), check
        )
        if failed:
            verdict = replace(
                verdict, accepted=False, reason="rejected: the MPC on it " + "; ".join(failed)
            )
        else:
            notes.append(f"the MPC on it solved {solved} slots of the held-out day")
    return outcome(candidate, verdict)


def heat_problem(
    settings: AdaptationSettings, active: Params3R2C, candidate: Identification, fitted: Series
) -> str | None:
    """Why the fitted days cannot vouch for the candidate's response to heat, if they cannot.

    The heater is seen in the data only if the heating moves: with its
    standard deviation over the fitted days below ``min_heating_std_w``
    (days of sun with the radiators off, or at a constant power), any
    ``Ci`` explains them alike, and a fit's is the swarm's chance. Then the
    candidate's :func:`heat_response_k` must lie within
    ``heat_response_factor`` of its parent's, which knew the heater.
    """
    std_w = float(np.nanstd(fitted.q_heat_w))
    if std_w >= settings.min_heating_std_w:
        return None
    ratio = heat_response_k(candidate.params) / heat_response_k(active)
    factor = settings.heat_response_factor
    if 1 / factor <= ratio <= factor:
        return None
    return (
        f"a response to heat {ratio:.2f} times the parent's (3 h of 1 kW: "
        f"{heat_response_k(active):.2f} -> {heat_response_k(candidate.params):.2f} K) "
        f"on fitted days whose heating varied by {std_w:.0f} W, below the "
        f"{settings.min_heating_std_w:.0f} W that shows the heater"
    )


def bound_proof(
    settings: AdaptationSettings,
    active: Params3R2C,
    candidate: Identification,
    scorer: _Scorer,
    fit: Callable[[list[str] | None], Identification],
) -> tuple[Identification | None, str]:
    """A candidate with an estimate at a bound: proved by the data, or held at the parent's.

    The data prove the bound when both hold, with ``m`` = ``bound_margin``:
    the candidate beats its parent on the held-out day by ``m`` at least
    (``c ≤ (1 − m) a``), and the same fit with those parameters held at the
    parent's values does clearly worse there (``h ≥ (1 + m) c``): the bound
    is what the unseen day needs, not a direction the fit drifted in. Then
    the candidate goes on to :func:`judge`, the proof in its reason.
    Otherwise that held fit is the candidate (the parent itself when nothing
    else was free), unless it has an estimate at a bound too: refused.
    Returns the candidate to judge (``None``: refused) and the note.
    """
    bounds = bound_problems(candidate)
    if not bounds:
        return candidate, ""
    at = [n for n in candidate.fit.at_bounds if n in PHYSICAL]
    m = settings.bound_margin
    a_held = scorer.scores(active, estimate_te0(active, scorer.fitted_series))[1]
    c_held = scorer.scores(candidate.params, candidate.fit.te0_c)[1]
    free = [n for n in candidate.fit.estimated if n in PHYSICAL and n not in at]
    gain = ["K"] if set(GAIN) & set(candidate.fit.estimated) else []
    held = fit(free + gain) if free else None
    h_held = a_held if held is None else scorer.scores(held.params, held.fit.te0_c)[1]
    named = ", ".join(bounds)
    figures = (
        f"held-out 3-h RMSE {a_held:.3f} K for the parent, {c_held:.3f} K for the fit, "
        f"{h_held:.3f} K with {', '.join(at)} held at the parent's"
    )
    if c_held <= (1 - m) * a_held and h_held >= (1 + m) * c_held:
        return candidate, f"proved by the data: an estimate at a bound ({named}; {figures})"
    unproved = f"an estimate at a bound of the search ({named}) not proved by the data ({figures})"
    if held is None:
        return None, unproved
    again = bound_problems(held)
    if again:
        return None, (
            f"{unproved}, and the fit with {', '.join(at)} held at the parent's is at a bound "
            f"as well ({', '.join(again)})"
        )
    return held, f"{', '.join(at)} held at the parent's ({unproved})"


def mpc_problems(
    params: Params3R2C, te0_c: float, data: Series, split: int, check: MPCCheck
) -> tuple[list[str], int]:
    """The MPC built on ``params`` and solved on its held-out day: what failed, and the solves.

    The build's own check (the representative and the hot case against the
    reference) must pass; then ``check.slots`` slots evenly spaced over the
    held-out part ``data[split:]``, and the one where the set's filtered
    ``Ti`` is highest, are planned from the set's own ``x[k|k]`` (its
    predictor run over ``data`` from ``Te0 = te0_c``) with the recorded
    weather and gains as a perfect forecast (persistence past the data's
    end) and the house's band. A solve fails when its status is neither
    optimal nor inaccurate, or the fast path failed, or the command is the
    safe one; each failure names its slot and status.
    """
    mpc = MPC(params, check.settings)
    problems = []
    if mpc.check_failed is not None:
        problems.append(f"failed its check at build ({mpc.check_failed})")
    model = params.discretise()
    y0 = float(data.y[np.flatnonzero(np.isfinite(data.y))[0]])
    result = SeriesFilter(data.y, data.u).run(model, np.array([y0, te0_c]))
    x_filt = filtered_states(model, result)
    held = np.arange(split, len(data))
    picks = held[np.linspace(0, held.size - 1, max(check.slots, 1)).round().astype(int)]
    warmest = held[int(np.argmax(x_filt[held, 0]))]
    forecast = Forecast(
        time_s=data.time_s, t_out_c=data.t_out_c, ghi_wm2=data.ghi_wm2, q_int_w=None
    )
    slots = sorted({*picks.tolist(), int(warmest)})
    for k in slots:
        start_s = int(data.time_s[k])
        inputs = build_inputs(
            start_s,
            check.settings.horizon,
            time_zone=check.time_zone,
            schedule=check.schedule,
            forecast=forecast,
            history=data,
        )
        inputs = replace(inputs, q_int_w=_recorded(data, start_s, check.settings.horizon))
        plan = mpc.solve(x_filt[k], inputs)
        flags = [f for f in (FAST_PATH_FAILED, SAFE_COMMAND) if f in plan.fallbacks]
        if plan.status not in (OPTIMAL, INACCURATE) or flags:
            at = datetime.fromtimestamp(start_s, tz=UTC).isoformat()
            why = ", ".join(flags) + (f": {plan.detail}" if plan.detail else "")
            problems.append(
                f"failed at {at} (Ti {x_filt[k, 0]:.1f} C): {plan.status}"
                + (f" ({why})" if flags else "")
            )
    return problems, len(slots)


def _recorded(data: Series, start_s: int, slots: int) -> FloatArray:
    """The recorded internal gains over a horizon (W), a day earlier where the data end."""
    index = (start_s - int(data.time_s[0])) // 900 + np.arange(slots)
    last = len(data) - 1
    while (index > last).any():
        index = np.where(index > last, index - SLOTS_PER_DAY, index)
    return np.asarray(data.q_int_w[index], dtype=float)


def heat_response_k(params: Params3R2C, slots: int = 4) -> float:
    """The model's response to heat: ``Ti``'s rise after ``slots`` slots of 1 kW from rest (K).

    ``Σ_{j<slots} (F^j G)[Ti, Qh]`` of the discretised model: what the MPC
    expects an hour's heating to do (4 slots), the heater's gain as the plan
    sees it. Mostly ``1/Ci`` over the first slots; over hours the envelope
    takes the heat in, and a tenth of the example house's ``Ci`` answers an
    hour of heat 3.4 times as much, three hours of it only 1.7 times.
    """
    model = params.discretise()
    column = model.G[:, 1].copy()
    total = 0.0
    for _ in range(slots):
        total += float(column[0])
        column = model.F @ column
    return total


MAX_TIME_CONSTANT_H: Final = 30 * 24.0
UA_RANGE_KW_PER_K: Final = (0.005, 2.0)


def time_constants_h(params: Params3R2C) -> tuple[float, float]:
    """The two time constants of the continuous-time model, fastest first (hours)."""
    p = params
    a = np.array(
        [
            [-(p.UAie + p.UAinf) / p.Ci, p.UAie / p.Ci],
            [p.UAie / p.Ce, -(p.UAie + p.UAea) / p.Ce],
        ]
    )
    fast, slow = sorted(-1.0 / np.linalg.eigvals(a).real)
    return float(fast), float(slow)


def physical_problems(params: Params3R2C) -> list[str]:
    """What makes a parameter set, each value plausible on its own, no house at all.

    A house loses between 5 W/K (a small passive house) and 2 kW/K (a large
    leaky one) in total, and cools towards outdoors within weeks: a slowest
    time constant above 30 days (the example house: 8 days; the emulated
    passive house: 2.5 days) is what a fit gives when the indoor reading does
    not answer to the heating, not a building.
    """
    problems = []
    p = params
    ua = p.UAinf + p.UAie * p.UAea / (p.UAie + p.UAea)
    if not UA_RANGE_KW_PER_K[0] <= ua <= UA_RANGE_KW_PER_K[1]:
        problems.append(f"total heat loss {ua * 1000:.1f} W/K")
    slow = time_constants_h(params)[1]
    if not slow <= MAX_TIME_CONSTANT_H:
        problems.append(f"slowest time constant {slow / 24:.0f} days")
    return problems


def judge(
    active: Params3R2C,
    candidate: Identification,
    data: Series,
    split: int,
    window: int,
    tolerance: float = 0.10,
    *,
    floor_k: float = float("inf"),
) -> Verdict:
    """Accept ``candidate`` if it beats ``active`` on ``data[:split]`` and holds up on the rest.

    The score on each part is the RMSE of ``window``-step open-loop
    predictions from every slot; on the held-out part the candidate may be
    worse by ``tolerance`` (a fraction) at most (see the module doc), and
    above ``floor_k`` (K) it is refused whatever its parent scored there. A
    candidate with a physical estimate at a bound of its search gets no
    tolerance: it must be no worse on the held-out day, and the reason
    names the parameter, its value and the bound either way.
    """
    unphysical = physical_problems(candidate.params)
    if unphysical:
        return Verdict(False, "rejected: unphysical (" + ", ".join(unphysical) + ")")
    scorer = _Scorer(data, split, window)
    active_scores = scorer.scores(active, estimate_te0(active, data.slice(0, split)))
    candidate_scores = scorer.scores(candidate.params, candidate.fit.te0_c)
    (a_fit, a_held), (c_fit, c_held) = active_scores, candidate_scores
    problems = []
    at_bounds = bound_problems(candidate)
    bounds = "an estimate at a bound of the search (" + ", ".join(at_bounds) + ")"
    if not c_fit < a_fit:
        problems.append(f"not better on the fitted days ({a_fit:.3f} -> {c_fit:.3f} K)")
    if at_bounds and not c_held <= a_held:
        problems.append(f"worse on the held-out day ({a_held:.3f} -> {c_held:.3f} K) with {bounds}")
    elif not c_held <= a_held * (1.0 + tolerance):
        problems.append(
            f"worse on the held-out day ({a_held:.3f} -> {c_held:.3f} K, "
            f"more than {tolerance:.0%} above)"
        )
    if not c_held <= floor_k:
        problems.append(f"above the floor on the held-out day ({c_held:.3f} K > {floor_k:g} K)")
    if problems:
        return Verdict(
            False, "rejected: " + " and ".join(problems), active_scores, candidate_scores
        )
    reason = (
        f"accepted: 3-h RMSE {a_fit:.3f} -> {c_fit:.3f} K on the fitted days, "
        f"{a_held:.3f} -> {c_held:.3f} K on the held-out day"
    )
    if at_bounds:
        reason += f", no worse there with {bounds}"
    return Verdict(True, reason, active_scores, candidate_scores)


class _Scorer:
    """RMSE of ``window``-step open-loop predictions on the fitted and held-out parts."""

    def __init__(self, data: Series, split: int, window: int):
        self.fitted_series = data.slice(0, split)
        self.fitted = PredictionError(data.slice(0, split), horizon=window, stride=1)
        self.held_out = PredictionError(data, horizon=window, stride=1, score_from=split)

    def scores(self, params: Params3R2C, te0_c: float) -> tuple[float, float]:
        theta = np.r_[params.vector(), params.gain, te0_c]
        return (
            self.fitted.rmse(theta, "multi_step"),
            self.held_out.rmse(theta, "multi_step"),
        )
