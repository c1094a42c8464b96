"""Two-stage identification of the 3R2C model, as the paper's routine.

The unknowns are the seven physical parameters, the noise model that gives
the Kalman gain, and the unmeasured envelope temperature ``Te0`` at the first
sample. The predictor is evaluated at::

    θ = [Ci, Ce, UAie, UAea, UAinf, Ai, Ae, K1, K2, Te0]

``K`` is not searched freely: it is the steady-state Kalman gain of the
model under process noise of standard deviations ``σ_Ti``, ``σ_Te`` per step
relative to the sensor's, as in the stochastic grey-box models of
Kristensen et al. (2004). A free ``K`` lets a one-step fit lean on the gain:
on the example house every one-step fit with a free gain (or with a
correlated noise) put a pole of ``F − K C`` at 1 and a sign-flipped ``K2``,
an envelope that integrates past errors, and predicted up to 3.6 times
worse a day ahead; a gain that comes from a noise model is always a stable,
proper filter for the model it belongs to.

Each ``σ`` is searched as ``10⁻⁴ · sinh(w)`` with ``w`` in ``[−14, 14]``:
logarithmic over six decades, linear through zero. One-step fits want no
noise on the indoor node (the emulated houses', the example house's), which
the earlier search of the variances on a log scale from 10⁻³ could only
reach at its lower end: every fit ended there, at a bound. Zero is now
inside. A fit of the open-loop error may want the other limit, the reading
taken in whole at the start of each prediction (``σ_Ti`` without end): at
``σ_Ti = 60`` the predictor takes in 99.97 % of it, the limit in all but
name, so the gain's ends are reported (``at_bounds``) but are no reason to
refuse a fit (:func:`bound_problems` names the physical parameters only).

Stage one is a particle swarm over a bounded box (capacities and
conductances searched on a log scale, the rest linearly, all mapped to
``[0, 1]``); stage two polishes its best particle with a trust-region
least-squares fit of the prediction errors (``scipy.optimize.least_squares``).
Both minimise the RMSE of paper eq. 1, ``f(θ) = sqrt(Σ ||y_k − ŷ_k(θ)||² / N)``,
of one of two predictions:

``one_step``
    ``ŷ_k = Ti[k|k−1]``, the innovation-form predictor's one-step prediction
    (what MATLAB's ``greyest`` minimises).
``multi_step``
    open-loop predictions over ``horizon`` steps: from the filtered state
    ``x[s|s]`` at start points ``s`` every ``stride`` slots, the model runs
    with the recorded inputs and no correction for ``horizon`` steps. A
    re-identification fits this over the ErrorS window from every slot, the
    error its acceptance judges (:mod:`service.core.adaptation`).

The fit reports the one-step, the 3-hour (12 steps from every slot) and the
24-hour figure, whatever it minimised. The open-loop predictions of all
start points come from one simulation: with ``xd`` the deterministic response
from a zero state, ``x̂[s+h] = xd[s+h] + Fʰ (x[s|s] − xd[s])``, so that the
``S × H`` errors are one gather and one small matrix product.

An estimate within :data:`BOUND_TOLERANCE` of its search range from a bound
is named in the fit's ``at_bounds``; a physical one also in
:func:`bound_problems`, with its value and the bound: the optimum was at
or beyond the edge, so that value is not an estimate, and a
re-identification accepts such a candidate only if the data prove the bound,
else holds those parameters at the parent's
(:func:`service.core.adaptation.bound_proof`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Final, Literal

import numpy as np
from numpy.typing import NDArray

from service.core.kalman import SeriesFilter, filtered_states
from service.core.lsim import lsim2
from service.core.model import (
    C_OUT,
    DEFAULT_MEASUREMENT_STD_C,
    DT_H,
    PHYSICAL,
    UNITS,
    DiscreteModel,
    ParameterError,
    Params3R2C,
    discretise_batch,
    output_powers_batch,
    process_noise_cov,
    steady_state_gain_batch,
)
from service.core.pso import particle_swarm
from service.core.series import Series

FloatArray = NDArray[np.float64]
Objective = Literal["one_step", "multi_step"]
OBJECTIVES: Final = ("one_step", "multi_step")

THETA: Final = (*PHYSICAL, "K1", "K2", "Te0")
"""The layout of θ."""
GAIN: Final = ("sigma_Ti", "sigma_Te")
"""The gain's unknowns: the process noise's standard deviations per step on each node.

Relative to the sensor's, ``Q = diag(σ_Ti², σ_Te²)``; each is searched as
:data:`NOISE_SCALE` ``· sinh(w)``, ``w`` in a symmetric box, so that zero
(no noise on a node) is inside the search, not at its end.
"""
NOISE_SCALE: Final = 1e-4
"""Where the noise factors' search turns from linear (around zero) to logarithmic."""

HORIZON: Final = 96
STRIDE: Final = 4
HORIZON_3H: Final = 12
"""The 3-hour figure of every fit: open-loop errors over 12 steps from every slot."""
BOUND_TOLERANCE: Final = 1e-3
"""How near a bound (a share of the searched range) an estimate counts as at it."""
MIN_DAYS: Final = 2.0
DIFF_STEP: Final = 1e-5
"""Finite-difference step of the polish's Jacobian, in the unit box."""
PENALTY_C: Final = 1e3
"""The RMSE given to a parameter vector whose predictor is unstable."""

# The search box: (low, high, log scale). Inside the plausible ranges of
# model.PLAUSIBLE, narrowed to where houses are, so that the swarm spends
# its evaluations well.
SEARCH_BOX: Final[dict[str, tuple[float, float, bool]]] = {
    "Ci": (0.05, 20.0, True),
    "Ce": (0.5, 500.0, True),
    "UAie": (0.005, 10.0, True),
    "UAea": (0.005, 5.0, True),
    "UAinf": (5e-4, 1.0, True),
    "Ai": (0.0, 30.0, False),
    "Ae": (0.0, 30.0, False),
    # sinh(±14) · 1e-4 = ±60: the noise's range, signed (see GAIN).
    "sigma_Ti": (-14.0, 14.0, False),
    "sigma_Te": (-14.0, 14.0, False),
}
TE0_MARGIN_C: Final = 3.0


class IdentificationError(ValueError):
    """The data or the options cannot give a parameter set."""


@dataclass(frozen=True, slots=True)
class FitRecord:
    """How a parameter set was obtained and how well it predicts its training data."""

    objective: str
    horizon_slots: int
    """The open-loop horizon of a ``multi_step`` objective (its stride is ``stride_slots``)."""
    stride_slots: int
    rmse_one_step_c: float
    rmse_3h_c: float
    rmse_24h_c: float
    samples: int
    estimated: tuple[str, ...]
    at_bounds: tuple[str, ...]
    te0_c: float
    noise_std: tuple[float, float] | None
    """``σ_Ti, σ_Te`` of the noise model whose gain was fitted (``None``: held)."""
    predictor_det: float
    """``det(F − K C)``: the product of the one-step predictor's poles."""
    predictor_trace: float
    """``tr(F − K C)``: the sum of its poles."""
    predictor_radius: float
    """The spectral radius of ``F − K C`` (below 1: the predictor forgets its errors)."""
    pso_iterations: int
    pso_evaluations: int
    polish_evaluations: int
    time_s: float
    seed: int

    def as_dict(self) -> dict[str, object]:
        out = {
            k: (None if isinstance(v, float) and not np.isfinite(v) else v)
            for k, v in asdict(self).items()
        }
        out["estimated"] = list(self.estimated)
        out["at_bounds"] = list(self.at_bounds)
        out["noise_std"] = None if self.noise_std is None else [abs(v) for v in self.noise_std]
        return out


@dataclass(frozen=True, slots=True)
class Identification:
    params: Params3R2C
    fit: FitRecord


class PredictionError:
    """The prediction errors of parameter vectors θ (see the module doc) on one series."""

    def __init__(
        self,
        series: Series,
        *,
        horizon: int = HORIZON,
        stride: int = STRIDE,
        dt_h: float = DT_H,
        score_from: int = 0,
    ):
        self.y = series.y
        self.u = series.u
        self.dt_h = dt_h
        self.horizon = horizon
        observed = np.isfinite(self.y)
        if not observed.any():
            raise IdentificationError("t_in_c: the data has no indoor measurement")
        self.ti0 = float(self.y[np.flatnonzero(observed)[0]])
        # Errors are scored from ``score_from`` on; the rows before only bring the state there.
        self.observed_index = np.flatnonzero(observed[score_from:]) + score_from
        n = self.y.shape[0]
        self.starts = np.arange(score_from, max(n - horizon, score_from), stride)
        self.window_index = self.starts[:, None] + np.arange(1, horizon + 1)
        self.window_mask = observed[self.window_index]
        self.y_windows = self.y[self.window_index]
        self.filter = SeriesFilter(self.y, self.u)

    @property
    def has_horizon(self) -> bool:
        return bool(self.window_mask.any())

    def size(self, kind: Objective) -> int:
        """The number of errors an evaluation yields."""
        return int(self.observed_index.size if kind == "one_step" else self.window_mask.sum())

    def errors(self, theta: FloatArray, kind: Objective) -> FloatArray:
        """The error vector of one θ (10,): one-step innovations or open-loop window errors."""
        return np.asarray(self.errors_batch(theta[None, :], kind)[0])

    def errors_batch(self, thetas: FloatArray, kind: Objective) -> FloatArray:
        """Error vectors of every row of ``thetas`` (P, 10), shape (P, n); discretised at once.

        An unstable predictor gets errors of :data:`PENALTY_C` throughout.
        """
        F, G, K, stable, powers = self._prepare(thetas, kind)
        out = np.full((thetas.shape[0], self.size(kind)), PENALTY_C)
        for p in np.flatnonzero(stable):
            out[p] = self._errors(F[p], G[p], K[p], float(thetas[p, 9]), powers, int(p), kind)
        return out

    def rmse(self, theta: FloatArray, kind: Objective) -> float:
        return float(self.rmse_batch(theta[None, :], kind)[0])

    def rmse_batch(self, thetas: FloatArray, kind: Objective) -> FloatArray:
        """RMSE of every row of ``thetas`` (P, 10), shape (P,)."""
        return np.asarray(np.sqrt(np.mean(np.square(self.errors_batch(thetas, kind)), axis=1)))

    def _prepare(
        self, thetas: FloatArray, kind: Objective
    ) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_], FloatArray | None]:
        F, G = discretise_batch(thetas[:, :7], self.dt_h)
        K = thetas[:, 7:9]
        stable = _spectral_radius(F - K[:, :, None] * C_OUT) < 1.0
        powers = (
            output_powers_batch(thetas[:, :7], self.dt_h, self.horizon)
            if kind == "multi_step"
            else None
        )
        return F, G, K, stable, powers

    def _errors(
        self,
        F: FloatArray,
        G: FloatArray,
        K: FloatArray,
        te0: float,
        powers: FloatArray | None,
        row: int,
        kind: Objective,
    ) -> FloatArray:
        model = DiscreteModel(F=F, G=G, K=K, dt_h=self.dt_h)
        result = self.filter.run(model, np.array([self.ti0, te0]))
        if kind == "one_step":
            return result.innovations[self.observed_index]
        assert powers is not None
        x_start = filtered_states(model, result)[self.starts]
        xd = lsim2(F, G, np.zeros(2), self.u)
        predicted = xd[self.window_index, 0] + (x_start - xd[self.starts]) @ powers[row].T
        errors: FloatArray = (self.y_windows - predicted)[self.window_mask]
        return errors


def _spectral_radius(M: FloatArray) -> FloatArray:
    return np.asarray(np.abs(np.linalg.eigvals(M)).max(axis=-1))


class _Box:
    """The map between the unit box and the free unknowns, by name."""

    def __init__(
        self, names: Sequence[str], low: FloatArray, high: FloatArray, log: NDArray[np.bool_]
    ):
        self.names = tuple(names)
        self.log = log
        self.low = np.where(log, np.log(np.where(log, low, 1.0)), low)
        self.span = np.where(log, np.log(np.where(log, high, 1.0)), high) - self.low

    def decode(self, z: FloatArray) -> FloatArray:
        w = self.low + z * self.span
        return np.asarray(np.where(self.log, np.exp(w), w))

    def encode(self, values: FloatArray) -> FloatArray:
        w = np.where(self.log, np.log(np.maximum(values, 1e-300)), values)
        return np.asarray(np.clip((w - self.low) / self.span, 0.0, 1.0))


class _Unknowns:
    """Builds θ rows from the free unknowns, the held values filling the rest."""

    def __init__(
        self, free: Sequence[str], base_theta: FloatArray, base_noise: FloatArray, dt_h: float
    ):
        self.free = tuple(free)
        self.base_theta = base_theta
        self.base_noise = base_noise
        self.dt_h = dt_h
        self.theta_slots = [(i, THETA.index(n)) for i, n in enumerate(free) if n in THETA]
        self.noise_slots = [(i, GAIN.index(n)) for i, n in enumerate(free) if n in GAIN]

    @property
    def fits_gain(self) -> bool:
        return bool(self.noise_slots)

    def noise(self, values: FloatArray) -> FloatArray:
        """The searched noise coordinates (P, 2) of rows of free values (P, d)."""
        w = np.tile(self.base_noise, (values.shape[0], 1))
        for i, j in self.noise_slots:
            w[:, j] = values[:, i]
        return w

    def thetas(self, values: FloatArray) -> FloatArray:
        """θ rows (P, 10) for rows of free values (P, d)."""
        thetas = np.tile(self.base_theta, (values.shape[0], 1))
        for i, j in self.theta_slots:
            thetas[:, j] = values[:, i]
        if self.fits_gain:
            F, _ = discretise_batch(thetas[:, :7], self.dt_h)
            thetas[:, 7:9] = steady_state_gain_batch(F, noise_covariance(self.noise(values)))
        return thetas


def noise_covariance(w: FloatArray) -> FloatArray:
    """``Q = diag(σ²)`` (P, 2, 2) from searched coordinates ``w`` (P, 2)."""
    sigma = NOISE_SCALE * np.sinh(w)
    Q = np.zeros((w.shape[0], 2, 2))
    Q[:, 0, 0] = sigma[:, 0] ** 2
    Q[:, 1, 1] = sigma[:, 1] ** 2
    return Q


def noise_coordinates(Q: FloatArray) -> FloatArray:
    """The searched coordinates (2,) of a diagonal noise covariance (2, 2)."""
    sigma = np.sqrt(np.maximum(np.diag(Q), 0.0))
    return np.asarray(np.arcsinh(sigma / NOISE_SCALE))


def noise_for_gain(params: Params3R2C) -> FloatArray:
    """The searched noise coordinates (2,) whose Kalman gain is nearest ``params``' own.

    A set keeps its gain, not the noise it came from; a re-fit's seed needs
    the noise, so that it starts from the set's own predictor. Fitted sets'
    gains come out exactly; a hand-made gain outside the family, its nearest.
    """
    from scipy.optimize import least_squares

    F, _ = discretise_batch(params.vector()[None, :], params.dt_h)
    target = params.gain
    start = noise_coordinates(process_noise_cov(params) / DEFAULT_MEASUREMENT_STD_C**2)
    low, high = SEARCH_BOX[GAIN[0]][0], SEARCH_BOX[GAIN[0]][1]

    def misfit(w: FloatArray) -> FloatArray:
        Q = noise_covariance(w[None, :])
        return np.asarray(steady_state_gain_batch(F, Q)[0] - target)

    found = least_squares(misfit, np.clip(start, low, high), bounds=(low, high), xtol=1e-12)
    return np.asarray(found.x)


def predictor_coordinates(params: Params3R2C) -> tuple[float, float]:
    """``(det, trace)`` of ``F − K C``: the product and the sum of the predictor's poles."""
    model = params.discretise()
    assert model.K is not None
    M = model.F - np.outer(model.K, C_OUT)
    return float(np.linalg.det(M)), float(np.trace(M))


def predictor_radius(params: Params3R2C) -> float:
    """The spectral radius of ``F − K C``: below 1, the predictor forgets its errors."""
    model = params.discretise()
    assert model.K is not None
    return float(_spectral_radius((model.F - np.outer(model.K, C_OUT))[None])[0])


def identify(
    series: Series,
    *,
    objective: Objective = "one_step",
    only: Sequence[str] | None = None,
    init: Params3R2C | None = None,
    seed: int = 0,
    horizon: int = HORIZON,
    stride: int = STRIDE,
    particles: int | None = None,
    iterations: int | None = None,
) -> Identification:
    """Fit a 3R2C parameter set to ``series`` (at least two days of 15-min slots).

    ``only`` names the parameters to fit (any of the seven, and ``K`` for the
    gain), the rest held at ``init``'s values; ``Te0`` is always estimated.
    ``init`` also seeds the swarm with a particle at its values (its gain
    and the ``Te0`` that suits it: :func:`estimate_te0`), so that a re-fit
    ends no worse than its start on the objective. ``horizon`` and
    ``stride`` shape the ``multi_step`` objective. The same ``seed`` and data
    give the same result, bit for bit.
    """
    started = time.perf_counter()
    if objective not in OBJECTIVES:
        raise IdentificationError(f"objective: expected one of {OBJECTIVES}, got {objective!r}")
    if horizon < 1 or stride < 1:
        raise IdentificationError(
            f"horizon and stride: at least one slot each, got {horizon} and {stride}"
        )
    if len(series) * DT_H < MIN_DAYS * 24:
        raise IdentificationError(
            f"identification needs at least {MIN_DAYS:g} days of 15-min data, "
            f"got {len(series)} rows"
        )
    errors = PredictionError(series, horizon=horizon, stride=stride)
    free = _free_names(only, init)
    base_theta = np.empty(len(THETA))
    base_theta[9] = errors.ti0
    base_noise = np.zeros(len(GAIN))
    seed_values: dict[str, float] = {}
    if init is not None:
        base_theta[:7] = init.vector()
        base_theta[7:9] = init.gain
        base_theta[9] = estimate_te0(init, series)
        base_noise = noise_for_gain(init)
        seed_values = dict(zip(THETA, base_theta, strict=True)) | dict(
            zip(GAIN, base_noise, strict=True)
        )
    unknowns = _Unknowns(free, base_theta, base_noise, DT_H)

    te0_box = (
        float(series.t_out_c.min()) - TE0_MARGIN_C,
        float(np.nanmax(series.y)) + TE0_MARGIN_C,
        False,
    )
    limits = [SEARCH_BOX[n] if n != "Te0" else te0_box for n in free]
    box = _Box(
        free,
        np.array([lim[0] for lim in limits]),
        np.array([lim[1] for lim in limits]),
        np.array([lim[2] for lim in limits]),
    )

    dim = len(free)
    rng = np.random.default_rng(seed)
    swarm = particle_swarm(
        lambda z: errors.rmse_batch(unknowns.thetas(box.decode(z)), objective),
        dim,
        rng,
        particles=particles or min(30, 10 + 2 * dim),
        iterations=iterations or (50 if dim > 3 else 25),
        seeds=box.encode(np.array([seed_values[n] for n in free]))[None, :] if init else None,
    )

    def residuals(z: FloatArray) -> FloatArray:
        return errors.errors(unknowns.thetas(box.decode(z[None, :]))[0], objective)

    def jacobian(z: FloatArray) -> FloatArray:
        # Forward differences, all d points in one batch (one discretisation
        # for all), stepping inward at the upper wall.
        step = np.where(z + DIFF_STEP <= 1.0, DIFF_STEP, -DIFF_STEP)
        points = np.vstack([z[None, :], z[None, :] + np.diag(step)])
        e = errors.errors_batch(unknowns.thetas(box.decode(points)), objective)
        return np.asarray(((e[1:] - e[0]) / step[:, None]).T)

    from scipy.optimize import least_squares  # here: importing scipy.optimize takes a while

    polish = least_squares(
        residuals, swarm.z, jac=jacobian, bounds=(0.0, 1.0), method="trf", x_scale=1.0
    )
    polished_rmse = float(np.sqrt(2.0 * polish.cost / max(polish.fun.size, 1)))
    z_best = polish.x if polished_rmse <= swarm.value else swarm.z
    values = box.decode(z_best[None, :])
    theta = unknowns.thetas(values)[0]
    try:
        params = Params3R2C.from_vector(theta[:7], K=(float(theta[7]), float(theta[8])))
    except ParameterError as err:
        raise IdentificationError(f"the fit is not a usable parameter set: {err}") from err
    at_bounds = tuple(
        name
        for name, z in zip(free, z_best, strict=True)
        if name != "Te0" and (z < BOUND_TOLERANCE or z > 1 - BOUND_TOLERANCE)
    )
    det, trace = predictor_coordinates(params)
    fit = FitRecord(
        objective=objective,
        horizon_slots=horizon,
        stride_slots=stride,
        rmse_one_step_c=errors.rmse(theta, "one_step"),
        rmse_3h_c=_open_loop_rmse(series, theta, HORIZON_3H, 1),
        rmse_24h_c=_open_loop_rmse(series, theta, HORIZON, STRIDE),
        samples=int(errors.observed_index.size),
        estimated=tuple(free),
        at_bounds=at_bounds,
        te0_c=float(theta[9]),
        noise_std=_pair(NOISE_SCALE * np.sinh(unknowns.noise(values)[0]))
        if unknowns.fits_gain
        else None,
        predictor_det=det,
        predictor_trace=trace,
        predictor_radius=predictor_radius(params),
        pso_iterations=swarm.iterations,
        pso_evaluations=swarm.evaluations,
        polish_evaluations=int(polish.nfev + polish.njev * dim),
        time_s=time.perf_counter() - started,
        seed=seed,
    )
    return Identification(params=params, fit=fit)


def _pair(values: FloatArray) -> tuple[float, float]:
    return (float(values[0]), float(values[1]))


def _open_loop_rmse(series: Series, theta: FloatArray, horizon: int, stride: int) -> float:
    errors = PredictionError(series, horizon=horizon, stride=stride)
    return errors.rmse(theta, "multi_step") if errors.has_horizon else float("nan")


def bound_problems(identification: Identification) -> list[str]:
    """The physical estimates at a bound of the search, each with its value and the bound.

    Names from the fit's ``at_bounds``; a set fitted before a parameter's
    range changed is judged on the range of today. The gain's noise is left
    out: its ends are limits of the filter (see the module doc), not values
    the data could not pin down.
    """
    params, fit = identification.params, identification.fit
    problems = []
    for name in fit.at_bounds:
        if name not in PHYSICAL:
            continue
        low, high, _ = SEARCH_BOX[name]
        value = float(getattr(params, name))
        bound, side = (low, "lower") if abs(value - low) <= abs(value - high) else (high, "upper")
        unit = f" {UNITS[name]}" if name in UNITS else ""
        problems.append(f"{name} = {value:.3g}{unit} at the {side} bound {bound:g}{unit}")
    return problems


def _free_names(only: Sequence[str] | None, init: Params3R2C | None) -> list[str]:
    if only is None:
        return [*PHYSICAL, *GAIN, "Te0"]
    if init is None:
        raise IdentificationError(
            "only: fitting a subset needs a starting set (init) for the held parameters"
        )
    allowed = (*PHYSICAL, "K")
    unknown = [n for n in only if n not in allowed]
    if unknown:
        raise IdentificationError(
            f"only: unknown parameter(s) {', '.join(unknown)}; choose among {', '.join(allowed)}"
        )
    if not only:
        raise IdentificationError("only: name at least one parameter to fit")
    free = [n for n in PHYSICAL if n in only]
    if "K" in only:
        free += list(GAIN)
    return [*free, "Te0"]


def estimate_te0(params: Params3R2C, series: Series) -> float:
    """The envelope temperature at the first row that best explains ``series`` for ``params``.

    The ``Te0`` that minimises the one-step RMSE (a bounded scalar search
    between the coldest outdoor and the warmest indoor temperature, with a
    margin): the state the predictor should start from on data it was not
    fitted to.
    """
    errors = PredictionError(series)
    theta = np.r_[params.vector(), params.gain, errors.ti0]
    low = float(series.t_out_c.min()) - TE0_MARGIN_C
    high = float(np.nanmax(series.y)) + TE0_MARGIN_C

    def one_step(te0: float) -> float:
        theta[9] = te0
        return errors.rmse(theta, "one_step")

    from scipy.optimize import minimize_scalar

    return float(minimize_scalar(one_step, bounds=(low, high), method="bounded").x)


def evaluate(
    params: Params3R2C, series: Series, *, te0_c: float | None = None, score_from: int = 0
) -> dict[str, float]:
    """One-step and 24 h-ahead RMSE of a parameter set on ``series``, scored from a row on.

    The predictor starts at the first row with the envelope at ``te0_c`` and
    runs through the series, as the service's would; errors count from row
    ``score_from``, so that the rows before (the training data, say) only
    bring the state estimate to where the service would have it. Without
    ``te0_c`` it is estimated by :func:`estimate_te0` on the rows before
    ``score_from`` (on all rows if 0).
    """
    errors = PredictionError(series, score_from=score_from)
    if te0_c is None:
        te0_c = estimate_te0(params, series.slice(0, score_from) if score_from else series)
    theta = np.r_[params.vector(), params.gain, te0_c]
    return {
        "rmse_one_step_c": errors.rmse(theta, "one_step"),
        "rmse_24h_c": errors.rmse(theta, "multi_step") if errors.has_horizon else float("nan"),
    }
