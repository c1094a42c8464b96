"""Benchmarks of the grey-box core on 7 days of 15-min data from the example house."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from service.bench import Record, record, timings
from service.core.adaptation import AdaptationSettings, Reidentification, reidentify
from service.core.identify import PredictionError, identify
from service.core.kalman import kalman_step
from service.core.model import EXAMPLE_HOUSE
from service.sim.rc_plant import example_series


def bench_objective(runs: int) -> Iterator[Record]:
    """One evaluation of the one-step objective over a week, against the step-by-step loop.

    The baseline runs the service's own one-step predictor, :func:`kalman_step`,
    over the same week in a Python loop: the same numbers, one slot at a time.
    """
    series = example_series(7.0, seed=1)
    theta = np.r_[EXAMPLE_HOUSE.vector(), EXAMPLE_HOUSE.gain, 15.0]
    errors = PredictionError(series)
    model = EXAMPLE_HOUSE.discretise()
    y, u = series.y, series.u

    def loop() -> float:
        x = np.array([y[0], 15.0])
        total = 0.0
        for k in range(y.shape[0]):
            x, e = kalman_step(x, y[k], u[k], model)
            total += e * e
        return float(np.sqrt(total / y.shape[0]))

    ours = errors.rmse(theta, "one_step")
    reference = loop()
    yield record(
        "objective_one_step_7d",
        timings(lambda: errors.rmse(theta, "one_step"), runs * 20),
        timings(loop, max(runs, 3)),
        slots=len(series),
        agreement_c=abs(ours - reference),
    )
    yield record(
        "objective_multi_step_7d",
        timings(lambda: errors.rmse(theta, "multi_step"), runs * 20),
        slots=len(series),
        horizon=errors.horizon,
        windows=int(errors.starts.size),
    )


def bench_identify(runs: int) -> Iterator[Record]:
    """Full two-stage identification, and the partially adaptive ``Ai``-only update."""
    series = example_series(7.0, seed=1)
    fits = []

    def full() -> None:
        fits.append(identify(series, seed=0))

    yield record(
        "identify_full_7d",
        timings(full, runs, warmup=0),
        rmse_one_step_c=fits[-1].fit.rmse_one_step_c,
        rmse_24h_c=fits[-1].fit.rmse_24h_c,
        evaluations=fits[-1].fit.pso_evaluations + fits[-1].fit.polish_evaluations,
    )
    start = EXAMPLE_HOUSE.with_values(Ai=2.0 * EXAMPLE_HOUSE.Ai)
    partial = []
    yield record(
        "identify_ai_only_7d",
        timings(lambda: partial.append(identify(series, only=["Ai"], init=start)), runs, warmup=0),
        true_ai_m2=EXAMPLE_HOUSE.Ai,
        init_ai_m2=start.Ai,
        fitted_ai_m2=partial[-1].params.Ai,
    )


def bench_reidentify(runs: int) -> Iterator[Record]:
    """A re-identification job's work (the fit, then the verdict), with either objective.

    A week of the example house whose sun has changed (``Ai`` 3 → 5 m²),
    re-fitted from the example set: ``partial`` (``Ai``) and ``full``, each
    on the judged 3-h open-loop error and on the one-step error it replaced.
    """
    drifted = EXAMPLE_HOUSE.with_values(Ai=5.0)
    series = example_series(7.0, seed=23, params=drifted)
    for strategy in ("partial", "full"):
        for objective in ("multi_step", "one_step"):
            settings = AdaptationSettings(strategy=strategy, objective=objective)
            jobs: list[Reidentification] = []

            def job(
                settings: AdaptationSettings = settings, jobs: list[Reidentification] = jobs
            ) -> None:
                jobs.append(reidentify(settings, EXAMPLE_HOUSE, series, seed=0))

            times = timings(job, runs, warmup=0)
            verdict = jobs[-1].verdict
            fitted = verdict.candidate_scores_c
            active = verdict.active_scores_c
            yield record(
                f"reidentify_{strategy}_{objective}_7d",
                times,
                accepted=verdict.accepted,
                rmse_3h_fitted_active_c=None if active is None else active[0],
                rmse_3h_fitted_c=None if fitted is None else fitted[0],
                rmse_3h_held_out_active_c=None if active is None else active[1],
                rmse_3h_held_out_c=None if fitted is None else fitted[1],
            )


BENCHES = {
    "objective": bench_objective,
    "identify": bench_identify,
    "reidentify": bench_reidentify,
}
