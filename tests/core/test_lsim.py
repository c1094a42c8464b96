import numpy as np
import pytest

from service.core.lsim import lsim2


def loop(A, B, x0, v):
    xs = [np.asarray(x0, dtype=float)]
    for row in v:
        xs.append(A @ xs[-1] + B @ row)
    return np.array(xs)


@pytest.mark.parametrize("n", [0, 1, 2, 3, 50, 2000])
def test_lsim2_equals_the_plain_recursion(n):
    rng = np.random.default_rng(n)
    A = np.array([[0.9, 0.08], [0.01, 0.995]])
    B = rng.normal(size=(2, 5))
    v = rng.normal(size=(n, 5))
    x0 = np.array([20.0, 12.0])
    np.testing.assert_allclose(lsim2(A, B, x0, v), loop(A, B, x0, v), rtol=1e-11, atol=1e-11)


def test_lsim2_handles_complex_poles():
    A = np.array([[0.6, -0.7], [0.7, 0.6]])  # a rotation, |λ| < 1
    B = np.eye(2)
    v = np.random.default_rng(0).normal(size=(300, 2))
    np.testing.assert_allclose(lsim2(A, B, np.ones(2), v), loop(A, B, np.ones(2), v), atol=1e-11)


def test_lsim2_checks_shapes():
    with pytest.raises(ValueError, match="v must have shape"):
        lsim2(np.eye(2), np.ones((2, 3)), np.zeros(2), np.ones((4, 2)))
