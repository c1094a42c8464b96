import numpy as np
import pytest

from service.sim.prbs import prbs


@pytest.mark.parametrize("order", [5, 6, 7, 8, 9, 10])
def test_prbs_is_a_maximum_length_sequence(order):
    period = 2**order - 1
    bits = prbs(2 * period, order=order, clock=1)
    np.testing.assert_array_equal(bits[:period], bits[period:])
    assert bits[:period].sum() == 2 ** (order - 1)  # one more 1 than 0s
    assert not any(
        np.array_equal(bits[:period], np.roll(bits[:period], s)) for s in range(1, period)
    )


def test_prbs_holds_each_bit_for_the_clock():
    bits = prbs(40, order=5, clock=4)
    assert (bits.reshape(10, 4) == bits.reshape(10, 4)[:, :1]).all()
