"""The 3R2C grey-box model of a house (paper Table 1 and Figure 3).

States ``x = [Ti, Te]`` in °C, inputs ``u = [Ta, Qh, Qint, Isol]`` in
°C, kW, kW and W/m², time in hours::

    Ci dTi/dt = UAie (Te − Ti) + UAinf (Ta − Ti) + Qh + Qint + Ai·Isol/1000
    Ce dTe/dt = UAie (Ti − Te) + UAea (Ta − Te)            + Ae·Isol/1000

    y = Ti = C x,  C = [1, 0]

``Ci, Ce`` in kWh/K, ``UAie, UAea, UAinf`` in kW/K, ``Ai, Ae`` in m². The
model is discretised by exact zero-order hold: over a step of ``dt_h`` hours
the inputs hold their value, ``x[k+1] = F x[k] + G u[k]`` with
``F = exp(A dt)`` and ``G = A⁻¹ (F − I) B``.

The conductance matrix of an RC network is symmetric negative definite and
the capacities are positive, so ``A`` has two real, distinct, negative
eigenvalues whenever ``UAie > 0``. The exponential then has the closed form of
Sylvester's formula, which this module evaluates for many parameter sets at
once (the identification's hot path) without a general matrix exponential.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar, Final

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

PHYSICAL: Final = ("Ci", "Ce", "UAie", "UAea", "UAinf", "Ai", "Ae")
"""The seven physical parameters, in the paper's order."""

UNITS: Final = {
    "Ci": "kWh/K",
    "Ce": "kWh/K",
    "UAie": "kW/K",
    "UAea": "kW/K",
    "UAinf": "kW/K",
    "Ai": "m2",
    "Ae": "m2",
    "K": "1",
}

INPUTS: Final = ("Ta", "Qh", "Qint", "Isol")
"""Model inputs, in the column order of ``u``: °C, kW, kW, W/m²."""

DT_H: Final = 0.25
"""The slot length of the service and of the paper, in hours."""

C_OUT: Final = np.array([1.0, 0.0])

# Plausible ranges of a dwelling, from a small flat to a large leaky house.
# A value outside is refused as not physical; identification searches inside.
#   Ci: indoor air alone of 50 m² is 0.05 kWh/K; air, furniture and inner
#       linings of a large house rarely exceed 30 kWh/K.
#   Ce: the envelope's effective mass: timber frame a few kWh/K, heavy
#       masonry a few hundred.
#   UA: a passive house totals about 0.05 kW/K, an old leaky house 1 kW/K;
#       the envelope's inner and outer conductances are larger, up to 10 kW/K.
#   Ai, Ae: effective solar apertures; a glazed facade of a large house gives
#       tens of m²; zero is allowed (a house whose windows are shaded).
PLAUSIBLE: Final[dict[str, tuple[float, float]]] = {
    "Ci": (0.02, 50.0),
    "Ce": (0.2, 1000.0),
    "UAie": (0.002, 20.0),
    "UAea": (0.002, 20.0),
    "UAinf": (1e-4, 2.0),
    "Ai": (0.0, 60.0),
    "Ae": (0.0, 60.0),
}

# Default noise model, for a parameter set written without a Kalman gain:
# unmeasured heat flows into each node (occupants, doors, cooking indoors;
# wind and sun on the facades for the envelope), white over a step, of
# 0.3 kW standard deviation each, and the indoor sensor's noise (0.1 K).
DEFAULT_DISTURBANCE_KW: Final = (0.3, 0.3)
DEFAULT_MEASUREMENT_STD_C: Final = 0.1


class ParameterError(ValueError):
    """A parameter set that is not physical, or not a usable predictor."""


@dataclass(frozen=True, slots=True)
class Params3R2C:
    """One parameter set of the 3R2C model, with its steady-state Kalman gain.

    ``K`` is the innovation gain of ``x[k+1] = F x[k] + G u[k] + K e[k]`` at
    the step ``dt_h``; ``None`` derives it from the default noise model.
    Instances are validated on construction: a set that exists is physical.
    """

    Ci: float
    Ce: float
    UAie: float
    UAea: float
    UAinf: float
    Ai: float
    Ae: float
    K: tuple[float, float] | None = None
    dt_h: float = DT_H

    def __post_init__(self) -> None:
        for name in PHYSICAL:
            value = getattr(self, name)
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise ParameterError(f"{name}: expected a number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if not (math.isfinite(self.dt_h) and self.dt_h > 0):
            raise ParameterError(f"dt_h: must be a positive number of hours, got {self.dt_h!r}")
        check_physical(self.vector())
        if self.K is None:
            object.__setattr__(self, "K", derived_gain(self))
        else:
            k = tuple(float(v) for v in self.K)
            if len(k) != 2 or not all(math.isfinite(v) for v in k):
                raise ParameterError(f"K: expected two finite numbers, got {self.K!r}")
            object.__setattr__(self, "K", k)
        check_predictor(self)

    @property
    def gain(self) -> FloatArray:
        """The Kalman gain as an array of shape (2,)."""
        assert self.K is not None
        return np.array(self.K)

    def vector(self) -> FloatArray:
        """The seven physical parameters, shape (7,), in :data:`PHYSICAL` order."""
        return np.array([getattr(self, n) for n in PHYSICAL])

    @classmethod
    def from_vector(
        cls, theta: FloatArray, K: tuple[float, float] | None = None, dt_h: float = DT_H
    ) -> Params3R2C:
        values = dict(zip(PHYSICAL, (float(v) for v in theta), strict=True))
        return cls(**values, K=K, dt_h=dt_h)

    def with_values(self, **changes: float) -> Params3R2C:
        """A copy with some physical parameters changed and the gain kept."""
        unknown = set(changes) - set(PHYSICAL)
        if unknown:
            raise ParameterError(f"{', '.join(sorted(unknown))}: not a physical parameter")
        return Params3R2C.from_vector(
            np.array([changes.get(n, getattr(self, n)) for n in PHYSICAL]), K=self.K, dt_h=self.dt_h
        )

    def as_dict(self) -> dict[str, float | list[float]]:
        out: dict[str, float | list[float]] = {n: getattr(self, n) for n in PHYSICAL}
        out["K"] = [float(v) for v in self.gain]
        out["dt_h"] = self.dt_h
        return out

    def continuous(self) -> tuple[FloatArray, FloatArray]:
        """``(A, B)`` of ``dx/dt = A x + B u``, shapes (2, 2) and (2, 4), per hour."""
        A, B = continuous_batch(self.vector()[None, :])
        return A[0], B[0]

    def discretise(self, dt_h: float | None = None) -> DiscreteModel:
        """The exact zero-order-hold model over ``dt_h`` hours (default: the set's)."""
        dt = self.dt_h if dt_h is None else dt_h
        F, G = discretise_batch(self.vector()[None, :], dt)
        K = self.gain if self.K is not None and dt == self.dt_h else None
        return DiscreteModel(F=F[0], G=G[0], K=K, dt_h=dt)

    def time_constants_h(self) -> tuple[float, float]:
        """The two time constants ``−1/λ`` of the network, fast first, in hours."""
        lam = eigenvalues_batch(self.vector()[None, :])[0]
        return (-1.0 / lam[1], -1.0 / lam[0])

    def steady_state(self, u: FloatArray) -> FloatArray:
        """The equilibrium ``x = −A⁻¹ B u`` under constant inputs ``u`` (4,)."""
        A, B = self.continuous()
        return np.asarray(np.linalg.solve(A, -B @ np.asarray(u, dtype=float)))


@dataclass(frozen=True)
class DiscreteModel:
    """``x[k+1] = F x[k] + G u[k] (+ K e[k])``, ``y = C x``, at step ``dt_h``."""

    F: FloatArray
    G: FloatArray
    K: FloatArray | None
    dt_h: float

    C: ClassVar[FloatArray] = C_OUT

    @cached_property
    def filter_gain(self) -> FloatArray:
        """``F⁻¹ K``: the share of an innovation taken into the state at once.

        The filtered state after the measurement of step k is
        ``x[k|k] = x[k|k−1] + F⁻¹ K e[k]``, so that ``F x[k|k] + G u[k]`` is the
        innovation-form prediction.
        """
        if self.K is None:
            raise ParameterError(
                "this discretisation has no Kalman gain (dt differs from the set's)"
            )
        return np.asarray(np.linalg.solve(self.F, self.K))

    def simulate(self, x0: FloatArray, u: FloatArray) -> FloatArray:
        """Open-loop states ``x[0..N]``, shape (N+1, 2), from ``x0`` under ``u`` (N, 4)."""
        from service.core.lsim import lsim2

        return lsim2(self.F, self.G, np.asarray(x0, dtype=float), np.asarray(u, dtype=float))


def check_physical(theta: FloatArray) -> None:
    """Raise :class:`ParameterError` naming the first parameter outside its range."""
    for name, value in zip(PHYSICAL, theta, strict=True):
        low, high = PLAUSIBLE[name]
        if not math.isfinite(value):
            raise ParameterError(f"{name}: must be finite, got {value!r}")
        if name in ("Ai", "Ae"):
            if value < 0:
                raise ParameterError(f"{name}: an aperture cannot be negative, got {value:g} m2")
        elif value <= 0:
            raise ParameterError(
                f"{name}: must be positive, got {value:g} {UNITS[name]} "
                "(a capacity or conductance of zero or less is not physical)"
            )
        if not low <= value <= high:
            raise ParameterError(
                f"{name}: {value:g} {UNITS[name]} is outside the plausible range "
                f"[{low:g}, {high:g}] for a dwelling"
            )


def check_predictor(params: Params3R2C) -> None:
    """Refuse a gain with which the one-step predictor ``F − K C`` is unstable."""
    model = params.discretise()
    assert model.K is not None
    radius = float(np.max(np.abs(np.linalg.eigvals(model.F - np.outer(model.K, C_OUT)))))
    if not radius < 1.0:
        raise ParameterError(
            f"K: {list(params.gain)} makes the predictor unstable "
            f"(spectral radius of F - K C is {radius:.4f}, must be below 1)"
        )


def steady_state_gain(F: FloatArray, C: FloatArray, Q: FloatArray, R: float) -> FloatArray:
    """The steady-state Kalman predictor gain of ``x⁺ = F x + w``, ``y = C x + v``.

    With ``w ~ N(0, Q)`` and ``v ~ N(0, R)``, ``P`` solves the discrete
    algebraic Riccati equation ``P = F P Fᵀ − F P Cᵀ (C P Cᵀ + R)⁻¹ C P Fᵀ + Q``
    and ``K = F P Cᵀ (C P Cᵀ + R)⁻¹``, shape (n,).
    """
    from scipy.linalg import solve_discrete_are

    F = np.atleast_2d(np.asarray(F, dtype=float))
    Cm = np.atleast_2d(np.asarray(C, dtype=float))
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    P = solve_discrete_are(F.T, Cm.T, Q, np.array([[R]]))
    S = float((Cm @ P @ Cm.T)[0, 0]) + R
    return np.asarray((F @ P @ Cm.T)[:, 0] / S)


def steady_state_gain_batch(F: FloatArray, Q: FloatArray, R: float = 1.0) -> FloatArray:
    """Steady-state predictor gains of many 2-state models with ``y = Ti``, shape (P, 2).

    ``F`` (P, 2, 2) and ``Q`` (P, 2, 2). The Riccati equation of
    :func:`steady_state_gain` is solved by the structure-preserving doubling
    algorithm (Chu et al., 2004) on the dual system ``(Fᵀ, Cᵀ)``::

        A₀ = Fᵀ, G₀ = Cᵀ R⁻¹ C, H₀ = Q
        W = (I + G H)⁻¹,  A ← A W A,  G ← G + A W G Aᵀ,  H ← H + Aᵀ H W A

    ``H`` converges quadratically to ``P``; 2 × 2 inverses are written out.
    """
    A = np.swapaxes(F, 1, 2).copy()
    Gm = np.zeros_like(F)
    Gm[:, 0, 0] = 1.0 / R
    H = np.array(Q, dtype=float, copy=True)
    eye = np.eye(2)
    for _ in range(40):
        M = eye + Gm @ H
        det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
        W = np.empty_like(M)
        W[:, 0, 0] = M[:, 1, 1]
        W[:, 0, 1] = -M[:, 0, 1]
        W[:, 1, 0] = -M[:, 1, 0]
        W[:, 1, 1] = M[:, 0, 0]
        W /= det[:, None, None]
        A_T = np.swapaxes(A, 1, 2)
        H_next = H + A_T @ H @ W @ A
        Gm = Gm + A @ W @ Gm @ A_T
        A = A @ W @ A
        done = np.abs(H_next - H).max() <= 1e-13 * max(1.0, float(np.abs(H_next).max()))
        H = H_next
        if done:
            break
    P = H
    return np.asarray((F @ P[:, :, :1])[:, :, 0] / (P[:, 0, 0] + R)[:, None])


def process_noise_cov(
    params: Params3R2C, disturbance_kw: tuple[float, float] = DEFAULT_DISTURBANCE_KW
) -> FloatArray:
    """State-noise covariance per step, (2, 2), of heat-flow disturbances on the two nodes.

    A heat flow of standard deviation ``σ`` kW held over a step of ``dt``
    hours moves a node of capacity ``C`` by ``σ dt / C`` kelvin.
    """
    std = np.array(disturbance_kw) * params.dt_h / np.array([params.Ci, params.Ce])
    return np.diag(std**2)


def derived_gain(params: Params3R2C) -> tuple[float, float]:
    """``K`` from the default noise model (see the module constants)."""
    model = params.discretise()
    k = steady_state_gain(model.F, C_OUT, process_noise_cov(params), DEFAULT_MEASUREMENT_STD_C**2)
    return (float(k[0]), float(k[1]))


# --- batched, closed-form matrices (shapes carry a leading batch axis P) ---


def continuous_batch(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``A`` (P, 2, 2) and ``B`` (P, 2, 4) for parameter rows ``theta`` (P, 7)."""
    Ci, Ce, UAie, UAea, UAinf, Ai, Ae = np.moveaxis(np.asarray(theta, dtype=float), -1, 0)
    P = Ci.shape[0]
    A = np.empty((P, 2, 2))
    A[:, 0, 0] = -(UAie + UAinf) / Ci
    A[:, 0, 1] = UAie / Ci
    A[:, 1, 0] = UAie / Ce
    A[:, 1, 1] = -(UAie + UAea) / Ce
    B = np.zeros((P, 2, 4))
    B[:, 0, 0] = UAinf / Ci
    B[:, 0, 1] = 1.0 / Ci
    B[:, 0, 2] = 1.0 / Ci
    B[:, 0, 3] = Ai / (1000.0 * Ci)
    B[:, 1, 0] = UAea / Ce
    B[:, 1, 3] = Ae / (1000.0 * Ce)
    return A, B


def eigenvalues_batch(theta: FloatArray) -> FloatArray:
    """The eigenvalues ``λ1 > λ2`` of ``A`` (both real and negative), shape (P, 2)."""
    A, _ = continuous_batch(theta)
    return _eig(A)


def _eig(A: FloatArray) -> FloatArray:
    a, b, c, d = A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1]
    half_tr = 0.5 * (a + d)
    # (a−d)² + 4bc > 0 because bc = UAie²/(Ci Ce) > 0: real, distinct roots.
    half_gap = 0.5 * np.sqrt((a - d) ** 2 + 4.0 * b * c)
    return np.stack([half_tr + half_gap, half_tr - half_gap], axis=-1)


def _sylvester(lam: FloatArray, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(α − 1, β)`` with ``exp(A t) = α I + β A``, for ``lam`` (P, 2) and times ``t`` (..., P).

    Sylvester's formula with ``λ1 > λ2``::

        β = (e^{λ1 t} − e^{λ2 t}) / (λ1 − λ2),   α = (λ1 e^{λ2 t} − λ2 e^{λ1 t}) / (λ1 − λ2)

    written through ``expm1`` so that slow envelopes (``λ t`` near zero) and
    near-equal roots keep full precision.
    """
    l1, l2 = lam[:, 0], lam[:, 1]
    gap = l1 - l2
    # e^{λ1 t} − e^{λ2 t} = −e^{λ1 t} expm1(−(λ1 − λ2) t): no overflow for fast roots.
    beta = -np.exp(l1 * t) * np.expm1(-gap * t) / gap
    alpha_m1 = (l1 * np.expm1(l2 * t) - l2 * np.expm1(l1 * t)) / gap
    return alpha_m1, beta


def discretise_batch(theta: FloatArray, dt_h: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order hold of many parameter sets: ``F`` (P, 2, 2), ``G`` (P, 2, 4).

    ``F = exp(A dt) = α I + β A`` (see :func:`_sylvester`) and
    ``G = A⁻¹ (F − I) B = ((α − 1) A⁻¹ + β I) B``.
    """
    A, B = continuous_batch(theta)
    alpha_m1, beta = _sylvester(_eig(A), np.asarray(dt_h, dtype=float))
    eye = np.eye(2)
    F = (alpha_m1 + 1.0)[:, None, None] * eye + beta[:, None, None] * A
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    A_inv = np.empty_like(A)
    A_inv[:, 0, 0] = A[:, 1, 1]
    A_inv[:, 0, 1] = -A[:, 0, 1]
    A_inv[:, 1, 0] = -A[:, 1, 0]
    A_inv[:, 1, 1] = A[:, 0, 0]
    A_inv /= det[:, None, None]
    G = (alpha_m1[:, None, None] * A_inv + beta[:, None, None] * eye) @ B
    return F, G


def output_powers_batch(theta: FloatArray, dt_h: float, horizon: int) -> FloatArray:
    """``C Fʰ`` for h = 1..horizon, shape (P, horizon, 2): the free response of ``Ti``.

    ``Fʰ = exp(A h dt)``, so each power is Sylvester's formula at ``t = h dt``
    and ``C Fʰ = [α + β a11, β a12]``; no repeated products.
    """
    A, _ = continuous_batch(theta)
    t = dt_h * np.arange(1, horizon + 1, dtype=float)[:, None]
    alpha_m1, beta = _sylvester(_eig(A), t)
    out = np.empty((A.shape[0], horizon, 2))
    out[:, :, 0] = (alpha_m1 + 1.0 + beta * A[:, 0, 0]).T
    out[:, :, 1] = (beta * A[:, 0, 1]).T
    return out


EXAMPLE_HOUSE: Final = Params3R2C(Ci=1.5, Ce=12.0, UAie=0.5, UAea=0.05, UAinf=0.02, Ai=3.0, Ae=1.0)
"""A passive timber house of about 160 m²: 0.065 kW/K of heat loss in all. A new house's
model until it is identified, and the house that the simulator and the benches run."""
