"""Each house's warm start is its own: what another house solved never moves its plans."""

from dataclasses import replace

import numpy as np

from service.core.model import EXAMPLE_HOUSE
from service.core.mpc import MPC, OPTIMAL, MPCSettings, QPShape, ShapeKey, representative_inputs

OTHER_HOUSE = replace(EXAMPLE_HOUSE, Ci=3.0, UAie=0.3)


def priced_steps(count):
    """``count`` consecutive steps' (x0, inputs): a cooling house, prices that swing."""
    x0, inputs = representative_inputs(MPCSettings())
    n = inputs.slots
    steps = []
    for k in range(count):
        prices = 1.0 + 0.6 * np.sin(2 * np.pi * (np.arange(n) + k) / 96.0)
        steps.append(
            (
                x0 + np.array([0.2 * k, 0.05 * k]),
                replace(inputs, start_s=inputs.start_s + 900 * k, price_per_kwh=prices),
            )
        )
    return steps


def plans(mpc, steps, between=None):
    out = []
    for x0, inputs in steps:
        plan = mpc.solve(x0, inputs)
        assert plan.status == OPTIMAL
        out.append(plan.q_heat_w)
        if between is not None:
            between()
    return out


def test_a_house_plans_bit_for_bit_as_alone_whatever_other_houses_built_and_solved_before():
    steps = priced_steps(8)
    alone = plans(MPC(EXAMPLE_HOUSE, shape=QPShape(ShapeKey.of(MPCSettings()))), steps)

    shared = QPShape(ShapeKey.of(MPCSettings()))
    other = MPC(OTHER_HOUSE, shape=shared)  # built and solved first, in the same shape
    other_steps = iter(priced_steps(9))

    def step_other():
        x0, inputs = next(other_steps)
        other.solve(x0 - 3.0, inputs)

    step_other()
    together = plans(MPC(EXAMPLE_HOUSE, shape=shared), steps, between=step_other)
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_version_built_from_its_stored_verdict_plans_bit_for_bit_as_one_that_checked():
    """A restart or a takeover (the verdict read, no check solved) steps as the first build."""
    steps = priced_steps(6)
    checked = MPC(EXAMPLE_HOUSE, shape=QPShape(ShapeKey.of(MPCSettings())))
    assert checked.checked_now
    again = MPC(EXAMPLE_HOUSE, shape=QPShape(ShapeKey.of(MPCSettings())), verdict=checked.verdict)
    assert not again.checked_now
    for a, b in zip(plans(checked, steps), plans(again, steps), strict=True):
        np.testing.assert_array_equal(a, b)
