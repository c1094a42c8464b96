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
``holdout_tolerance`` (10 %) above the active set; a candidate with a
physical estimate at a bound of its search
(:func:`~service.core.identify.bound_problems`: an aperture of 1e-35 m² is
the search pressed against zero, not an estimate) gets no tolerance, it
must be no worse on the held-out day. Refusing such a candidate outright
kept the true model out: a full re-fit of the drifting example house puts
``Ae`` at zero, and so does a partial re-fit of a house without sun
(``Ai`` = 0), both better than the active set on the held-out day.
"Predicts" is the RMSE of
the open-loop predictions over the ErrorS window from every slot, the state
carried through the whole window by each set's own predictor. The tolerance
is the noise of a one-day score: on the example house, the true parameters
scored up to 17 % worse than a wrong set on a cloudy held-out day, while
two equally good sets differed by up to 6 %; a strict "better on the day"
rejected true improvements as often as it kept out bad fits. Otherwise the
candidate is kept as a rejected version with the reason.

After a job ends, accepted or rejected, the ErrorS window restarts empty:
the errors it held were made by a model that is no longer the one in force
(accepted), or they are the same data that just failed to give a better
model (rejected), so a new request needs ``window`` fresh steps of evidence.
A partially adaptive controller whose error stays high therefore re-fits at
most every 3 hours, as the paper's did "continuously".
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from typing import Final, Literal

import numpy as np
from numpy.typing import NDArray

from service.core.identify import (
    OBJECTIVES,
    Identification,
    IdentificationError,
    Objective,
    PredictionError,
    bound_problems,
    estimate_te0,
    identify,
)
from service.core.model import DiscreteModel, Params3R2C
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


def reidentify(
    settings: AdaptationSettings, active: Params3R2C, data: Series, *, seed: int = 0
) -> Reidentification:
    """Fit a candidate on ``data`` (the training window) and judge it against ``active``."""
    holdout = round(settings.holdout_days * SLOTS_PER_DAY)
    fit_part = data.slice(0, len(data) - holdout)
    window = (int(data.time_s[0]), int(data.time_s[-1]) + 900)
    only = ["Ai"] if settings.strategy == "partial" else None
    try:
        candidate = identify(
            fit_part,
            objective=settings.objective,
            horizon=settings.window,
            stride=1,
            only=only,
            init=active,
            seed=seed,
        )
    except IdentificationError as err:
        return Reidentification(None, Verdict(False, f"rejected: no fit ({err})"), *window)
    verdict = judge(
        active, candidate, data, len(fit_part), settings.window, settings.holdout_tolerance
    )
    return Reidentification(candidate, verdict, *window)


def heat_response_k(params: Params3R2C, slots: int = 12) -> float:
    """The model's response to heat: ``Ti``'s rise after ``slots`` slots of 1 kW from rest (K).

    ``Σ_{j<slots} (F^j G)[Ti, Qh]`` of the discretised model: what the MPC
    expects an hour's heating to do, the heater's gain as the plan sees it
    (12 slots: the ErrorS window, 3 h).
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
) -> Verdict:
    """Accept ``candidate`` if it beats ``active`` on ``data[:split]`` and holds up on the rest.

    The score on each part is the RMSE of ``window``-step open-loop
    predictions from every slot; on the held-out part the candidate may be
    worse by ``tolerance`` (a fraction) at most (see the module doc). A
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
        self.fitted = PredictionError(data.slice(0, split), horizon=window, stride=1)
        self.held_out = PredictionError(data, horizon=window, stride=1, score_from=split)

    def scores(self, params: Params3R2C, te0_c: float) -> tuple[float, float]:
        theta = np.r_[params.vector(), params.gain, te0_c]
        return (
            self.fitted.rmse(theta, "multi_step"),
            self.held_out.rmse(theta, "multi_step"),
        )
