"""The safe command: what a house gets when no optimum is at hand."""

from __future__ import annotations

import numpy as np

from service.core.horizon import HorizonInputs
from service.core.model import Params3R2C


def fallback_power_w(
    params: Params3R2C, t_in_c: float, inputs: HorizonInputs, q_max_w: float
) -> float:
    """The safe command when no optimum is at hand: hold the lower limit plus 0.5 K.

    Below the band, full power; above its upper limit, none; inside it, or
    when the temperature is unknown, the steady-state power that keeps
    ``T_low + 0.5 K`` against the current outdoor temperature and internal
    gains through the model's total heat loss coefficient (sun ignored, so
    it errs warm).
    """
    low, high = float(inputs.t_low_c[0]), float(inputs.t_up_c[0])
    if t_in_c < low:
        return q_max_w
    if t_in_c > high:
        return 0.0
    ua_total = params.UAinf + params.UAie * params.UAea / (params.UAie + params.UAea)
    need_kw = ua_total * (low + 0.5 - float(inputs.t_out_c[0])) - float(inputs.q_int_w[0]) / 1000
    return float(np.clip(need_kw * 1000.0, 0.0, q_max_w))
