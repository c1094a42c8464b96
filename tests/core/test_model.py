import numpy as np
import pytest
from scipy.linalg import expm

from service.core.model import (
    PLAUSIBLE,
    ParameterError,
    Params3R2C,
    discretise_batch,
    output_powers_batch,
)
from service.sim.rc_plant import EXAMPLE_HOUSE

HOUSE = dict(Ci=1.5, Ce=12.0, UAie=0.5, UAea=0.05, UAinf=0.02, Ai=3.0, Ae=1.0)


def zoh_reference(params: Params3R2C, dt_h: float) -> tuple[np.ndarray, np.ndarray]:
    """Van Loan: exp([[A, B], [0, 0]] dt) = [[F, G], [0, I]]."""
    A, B = params.continuous()
    M = np.zeros((6, 6))
    M[:2, :2] = A
    M[:2, 2:] = B
    E = expm(M * dt_h)
    return E[:2, :2], E[:2, 2:]


@pytest.mark.parametrize("dt_h", [1 / 60, 0.25, 1.0, 24.0])
def test_discretisation_matches_the_matrix_exponential(dt_h):
    rng = np.random.default_rng(7)
    for _ in range(20):
        values = {
            name: float(np.exp(rng.uniform(np.log(max(lo, 1e-2)), np.log(hi / 2))))
            for name, (lo, hi) in PLAUSIBLE.items()
        }
        params = Params3R2C(**values, K=(0.0, 0.0))
        F_ref, G_ref = zoh_reference(params, dt_h)
        model = params.discretise(dt_h)
        np.testing.assert_allclose(model.F, F_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(model.G, G_ref, rtol=1e-9, atol=1e-12)


def test_steady_state_is_the_rc_network_in_equilibrium():
    params = Params3R2C(**HOUSE)
    ta, qh_kw = -5.0, 1.5
    x = params.steady_state(np.array([ta, qh_kw, 0.0, 0.0]))
    ua_total = HOUSE["UAinf"] + HOUSE["UAie"] * HOUSE["UAea"] / (HOUSE["UAie"] + HOUSE["UAea"])
    ti = ta + qh_kw / ua_total
    te = (HOUSE["UAie"] * ti + HOUSE["UAea"] * ta) / (HOUSE["UAie"] + HOUSE["UAea"])
    np.testing.assert_allclose(x, [ti, te], rtol=1e-12)
    # The discrete model settles there too: x = F x + G u at the equilibrium.
    model = params.discretise()
    u = np.array([ta, qh_kw, 0.0, 0.0])
    np.testing.assert_allclose(model.F @ x + model.G @ u, x, rtol=1e-12)
    states = model.simulate(np.array([20.0, 10.0]), np.tile(u, (96 * 120, 1)))
    np.testing.assert_allclose(states[-1], x, atol=1e-3)


def test_solar_gain_enters_through_the_effective_apertures():
    params = Params3R2C(**HOUSE)
    x = params.steady_state(np.array([0.0, 0.0, 0.0, 1000.0]))  # 1 kW/m² of sun, nothing else
    x_heat = params.steady_state(np.array([0.0, (HOUSE["Ai"] + HOUSE["Ae"]) / 1.0, 0.0, 0.0]))
    assert x[0] > 0
    assert x[0] < x_heat[0]  # sun on the envelope loses part of its heat outdoors first


def test_time_constants_are_those_of_the_network():
    fast, slow = Params3R2C(**HOUSE).time_constants_h()
    A, _ = Params3R2C(**HOUSE).continuous()
    expected = sorted(-1.0 / np.linalg.eigvals(A))
    assert fast == pytest.approx(expected[0])
    assert slow == pytest.approx(expected[1])
    assert fast < 5 < 100 < slow


def test_output_powers_are_rows_of_matrix_powers():
    params = Params3R2C(**HOUSE)
    F = params.discretise().F
    powers = output_powers_batch(params.vector()[None, :], 0.25, 96)[0]
    for h in (1, 2, 10, 96):
        np.testing.assert_allclose(powers[h - 1], np.linalg.matrix_power(F, h)[0], rtol=1e-11)


def test_batch_discretisation_agrees_row_by_row():
    thetas = np.array([EXAMPLE_HOUSE.vector(), Params3R2C(**{**HOUSE, "Ce": 80.0}).vector()])
    F, G = discretise_batch(thetas, 0.25)
    for p, theta in enumerate(thetas):
        model = Params3R2C.from_vector(theta).discretise()
        np.testing.assert_array_equal(F[p], model.F)
        np.testing.assert_array_equal(G[p], model.G)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"Ci": 0.0}, "Ci: must be positive"),
        ({"UAea": -0.1}, "UAea: must be positive"),
        ({"Ai": -1.0}, "Ai: an aperture cannot be negative"),
        ({"Ce": 5000.0}, "Ce: 5000 kWh/K is outside the plausible range"),
        ({"UAinf": float("nan")}, "UAinf: must be finite"),
    ],
)
def test_unphysical_parameters_are_refused_by_name(change, message):
    with pytest.raises(ParameterError, match=message):
        Params3R2C(**{**HOUSE, **change})


def test_an_unstable_predictor_is_refused():
    with pytest.raises(ParameterError, match="K: .* makes the predictor unstable"):
        Params3R2C(**HOUSE, K=(2.5, 0.0))


def test_a_set_without_gain_gets_the_default_noise_models_gain():
    params = Params3R2C(**HOUSE)
    assert params.K is not None
    k1, k2 = params.K
    assert 0 < k1 < 1 and abs(k2) < k1


def test_a_parameter_set_is_immutable():
    params = Params3R2C(**HOUSE)
    with pytest.raises(AttributeError):
        params.Ci = 2.0  # type: ignore[misc]
    changed = params.with_values(Ai=5.0)
    assert changed.Ai == 5.0 and params.Ai == 3.0 and changed.K == params.K
