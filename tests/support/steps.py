"""The control step run slot after slot, as the service runs it for a house."""

from typing import Any

from service.core.series import SLOT_S
from service.core.step import HouseState, ModelVersion, StepRules, control_step
from tests.support.horizons import START, inputs_at


def run(
    version: ModelVersion,
    rules: StepRules,
    readings: list[Any],
    *,
    state: HouseState | None = None,
    start: int = START,
) -> tuple[HouseState, list[Any]]:
    """Step ``readings`` one slot after another, applying each command as planned."""
    state = state or HouseState(x_pred=(20.5, 15.0))
    decisions = []
    for k, y in enumerate(readings):
        inputs = inputs_at(start + k * SLOT_S)
        state, decision = control_step(state, y, inputs, version, rules)
        decisions.append(decision)
    return state, decisions
