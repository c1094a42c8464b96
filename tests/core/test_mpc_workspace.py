"""The fast path's workspace: resident, or set up at each solve from the working set kept."""

import numpy as np

from service.core.mpc import MPC, MPCSettings
from service.sim.rc_plant import EXAMPLE_HOUSE
from tests.support.horizons import horizon


def test_a_workspace_set_up_from_the_working_set_plans_what_a_resident_one_does():
    resident = MPC(EXAMPLE_HOUSE, MPCSettings(resident=True))
    compact = MPC(EXAMPLE_HOUSE, MPCSettings(resident=False))
    assert compact.fast._model is None  # nothing but the working set kept between solves
    x = np.array([19.0, 12.0])
    for k, t_out in enumerate([-5.0, -4.0, -8.0, 2.0, -12.0, -3.0]):  # a run of steps
        inputs = horizon(t_out, seed=k)
        a, b = resident.solve(x, inputs), compact.solve(x, inputs)
        assert a.status == b.status == "optimal"
        np.testing.assert_allclose(a.q_heat_w, b.q_heat_w, rtol=0, atol=1e-3)
        assert compact.fast._model is None
        x = np.array([float(a.t_in_c[0]), 12.0])
    # What the working set keeps: DAQP's flags of the constraints active in the last solve.
    assert (compact.fast._sense & 1).any()


def test_every_house_of_a_horizon_shares_one_hessian():
    a = MPC(EXAMPLE_HOUSE, MPCSettings())
    b = MPC(EXAMPLE_HOUSE, MPCSettings(q_max_w=5000.0))
    assert a.fast._hessian is b.fast._hessian
    assert MPC(EXAMPLE_HOUSE, MPCSettings(horizon=48)).fast._hessian.shape == (48, 48)
