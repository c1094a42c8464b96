"""What a house's MPC owns, and what it shares with the other houses of its shape."""

from dataclasses import replace

import numpy as np
import pytest

from service.core.model import EXAMPLE_HOUSE
from service.core.mpc import (
    MPC,
    OPTIMAL,
    SHAPES,
    MPCSettings,
    QPShape,
    ShapeKey,
    representative_inputs,
)


def inputs_at(t_out_c):
    _, inputs = representative_inputs(MPCSettings())
    return replace(inputs, t_out_c=np.full(inputs.slots, t_out_c))


def test_an_mpc_with_a_shape_of_its_own_shares_nothing_with_the_process_default():
    own = QPShape(ShapeKey.of(MPCSettings()))
    mine, default = MPC(EXAMPLE_HOUSE, shape=own), MPC(EXAMPLE_HOUSE)
    assert mine.shape is own and default.shape is SHAPES.of(MPCSettings())
    assert mine.reference is not default.reference
    assert mine.fast._hessian is not default.fast._hessian
    x0 = np.array([18.0, 12.0])
    a, b = mine.solve(x0, inputs_at(-5.0)), default.solve(x0, inputs_at(-5.0))
    assert a.status == b.status == OPTIMAL
    np.testing.assert_allclose(a.q_heat_w, b.q_heat_w, rtol=0, atol=1e-3)


def test_a_house_keeps_its_working_set_whatever_another_house_of_its_shape_solves():
    a = MPC(EXAMPLE_HOUSE)
    b = MPC(replace(EXAMPLE_HOUSE, Ci=3.0), MPCSettings(q_max_w=5000.0))
    assert a.shape is b.shape
    before = a.fast._sense.copy()
    b.solve(np.array([5.0, 2.0]), inputs_at(-30.0))
    np.testing.assert_array_equal(a.fast._sense, before)


def test_a_shape_of_other_settings_is_refused():
    with pytest.raises(ValueError, match="another shape"):
        MPC(EXAMPLE_HOUSE, MPCSettings(horizon=48), shape=SHAPES.of(MPCSettings()))
