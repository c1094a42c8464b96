import pytest

from service.core.mpc import MPC
from service.core.step import ModelVersion
from service.sim.rc_plant import EXAMPLE_HOUSE


@pytest.fixture(scope="module")
def version():
    """The example house's model as version 3, with its MPC."""
    return ModelVersion.of(3, EXAMPLE_HOUSE, MPC(EXAMPLE_HOUSE, version=3))
