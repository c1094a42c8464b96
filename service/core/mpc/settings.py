"""The MPC's settings, its constants and the statuses a solve ends with (see the package)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

PAPER_L_W: Final = 1e8
"""The paper's discomfort penalty, on heating in watts and slack in kelvin."""
SLACK_UNIT_K: Final = 0.1
"""The reference's slack unit, kelvin."""
HEATING_REGULARISATION: Final = 1e-6
"""``δ`` of the fast path: ½ δ ‖Qh‖² in the scaled objective, Qh in kW."""

OPTIMAL = "optimal"
INACCURATE = "inaccurate"
TIME_LIMIT = "time_limit"
FAILED = "solver_failed"
SAFE_COMMAND = "safe_command"
"""Fallback flag: the command is :func:`fallback_power_w`, not an optimum."""


@dataclass(frozen=True, slots=True)
class MPCSettings:
    horizon: int = 96
    dt_h: float = 0.25
    q_max_w: float = 3220.0
    penalty_l_w: float = PAPER_L_W
    time_limit_s: float = 2.0
    tolerance: float = 1e-8
    """Clarabel's gap and feasibility tolerances, on the reference path."""
    regularisation: float = HEATING_REGULARISATION
    """``δ`` of the fast path (the package's docstring)."""
    resident: bool = True
    """The fast path keeps its DAQP workspace (some 190 kB at N = 96) from step to step;
    without, it keeps only the working set and sets the workspace up at each solve
    (about 1.5 ms more, :class:`FastSolver`)."""

    @property
    def comfort_weight(self) -> float:
        """``L`` in this module's units: kWh per K² per slot."""
        return self.penalty_l_w * self.dt_h / 1000.0

    @property
    def objective_scale(self) -> float:
        """``s = 1 / (Qmax dt N)``: the most energy a horizon can use weighs one."""
        return 1.0 / (self.q_max_w / 1000.0 * self.dt_h * self.horizon)
