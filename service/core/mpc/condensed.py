"""The fast path's QP of one model version, the states eliminated (see the package)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.core.horizon import HorizonInputs
from service.core.model import DiscreteModel
from service.core.mpc.settings import MPCSettings

FloatArray = NDArray[np.float64]

Solution = tuple[FloatArray | None, str]
"""The heating in kW (None without one), and the status."""


@dataclass(frozen=True, slots=True)
class CondensedQP:
    """The fast path's QP of one model version (the package's docstring): ``Ti = Ti⁰ + Γ Qh``.

    ``gamma`` (N, N) is ``Γ``, in K per kW; the free response ``Ti⁰`` (°C)
    is ``Φ x0 + Ψ vec(d)``, with ``d`` the (N, 3) disturbances row by row,
    kept as its generators: ``phi`` (N, 2), the rows ``C Fᵏ`` (k = 1..N), and
    ``impulse_dist`` (N, 3), ``C Fᵏ G_d`` (k = 0..N−1). ``Ψ`` is lower
    block-Toeplitz in them, so ``Ψ vec(d)`` is a causal convolution, and
    the (N, 3N) matrix (220 kB at N = 96, most of a house's memory) is
    never stored. ``cost_per_kw`` is ``s dt``, and ``soft_rho`` the ``ρ``
    of DAQP's soft comfort rows.
    """

    gamma: FloatArray
    phi: FloatArray
    impulse_dist: FloatArray
    cost_per_kw: float
    soft_rho: float
    q_max_kw: float

    @staticmethod
    def of(model: DiscreteModel, settings: MPCSettings) -> CondensedQP:
        """``Γ``, ``Φ`` and ``Ψ`` from the powers ``C Fᵏ`` of the discrete model."""
        n = settings.horizon
        powers = np.empty((n + 1, 2))  # C Fᵏ, k = 0..N
        row = np.array([1.0, 0.0])
        for k in range(n + 1):
            powers[k] = row
            row = row @ model.F
        impulse_heat = powers[:n] @ model.G[:, 1]  # h[k] = C Fᵏ G_h
        impulse_dist = powers[:n] @ model.G[:, [0, 2, 3]]  # C Fᵏ G_d, (N, 3)
        lag = np.arange(n)[:, None] - np.arange(n)[None, :]
        causal = lag >= 0
        gamma = np.where(causal, impulse_heat[np.maximum(lag, 0)], 0.0)
        scale = settings.objective_scale
        return CondensedQP(
            gamma=gamma,
            phi=powers[1:].copy(),
            impulse_dist=impulse_dist,
            cost_per_kw=scale * settings.dt_h,
            soft_rho=1.0 / (2.0 * scale * settings.comfort_weight),
            q_max_kw=settings.q_max_w / 1000.0,
        )

    def free_response(self, x0: FloatArray, disturbances: FloatArray) -> FloatArray:
        """``Ti⁰`` (N,): the indoor temperature at the end of each slot without heating.

        ``Ti⁰[k] = C Fᵏ⁺¹ x0 + Σⱼ Σ_{m≤k} C Fᵏ⁻ᵐ G_d[:, j] d[m, j]``.
        """
        n = self.phi.shape[0]
        response = self.phi @ x0
        for j in range(self.impulse_dist.shape[1]):
            response += np.convolve(self.impulse_dist[:, j], disturbances[:, j])[:n]
        return response


def heat_limit_kw(inputs: HorizonInputs, settings: MPCSettings) -> FloatArray:
    """``Qmax`` of each slot (kW, shape (N,)): the heat source's limit where the inputs carry
    one (a heat pump's, at each slot's outdoor temperature), never above ``q_max_w``."""
    q_max_kw = settings.q_max_w / 1000.0
    if inputs.q_heat_max_w is None:
        return np.full(settings.horizon, q_max_kw)
    return np.minimum(inputs.q_heat_max_w / 1000.0, q_max_kw)
