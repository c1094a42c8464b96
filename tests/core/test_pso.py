import numpy as np

from service.core.pso import particle_swarm


def test_swarm_finds_the_minimum_of_a_multimodal_function():
    centre = np.array([0.3, 0.7, 0.55])

    def rastrigin(z):
        w = 10.0 * (z - centre)
        return np.sum(w * w - 2.0 * np.cos(2 * np.pi * w) + 2.0, axis=1)

    result = particle_swarm(rastrigin, 3, np.random.default_rng(0), particles=40, iterations=200)
    np.testing.assert_allclose(result.z, centre, atol=0.02)
    assert result.evaluations == 40 * (result.iterations + 1)


def test_swarm_stays_in_the_box_and_honours_seeds():
    seen = []

    def recorded(z):
        seen.append(z.copy())
        return np.sum((z - 1.2) ** 2, axis=1)  # the optimum lies outside: at the wall

    seed = np.array([[0.9, 0.9]])
    result = particle_swarm(
        recorded, 2, np.random.default_rng(1), particles=8, iterations=30, seeds=seed
    )
    assert all(((s >= 0) & (s <= 1)).all() for s in seen)
    np.testing.assert_array_equal(seen[0][0], seed[0])
    np.testing.assert_allclose(result.z, [1.0, 1.0], atol=1e-6)
