"""What a device may apply: the rules every gateway and bridge holds a command to.

A command is applied only if it is signed with its house's key
(:mod:`service.bus.signing`), of that house, and within the device's limits:
an ``mpc`` power finite within ``0…q_max_w``, or a setpoint (the MPC's, for a
device that takes setpoints, or a ``manual`` one) within the device's range,
never wider than 5–28 °C. Anything else is refused, never clamped.

Over slots (:class:`FailSafe`): a slot whose command did not come (or was
refused) holds the last valid one for one slot; from the second such slot on
the device's fail-safe takes over, until commands return. A command of a slot
that is over is never applied.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import ValidationError

from service.bus.signing import SignatureError, canonical, parse_key, verify
from service.schemas.bus import CommandMessage
from service.schemas.house import SETPOINT_MAX_C, SETPOINT_MIN_C

KEY_ENV = "HEATMPC_GATEWAY_KEY"


class RefusedCommandError(ValueError):
    """A command a device does not apply; the message says why."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def check_command(
    payload: bytes,
    house: str,
    key: bytes,
    q_max_w: float,
    setpoints_c: tuple[float, float] = (SETPOINT_MIN_C, SETPOINT_MAX_C),
) -> CommandMessage:
    """The command in ``payload`` if the gateway of ``house`` may apply it; else refused.

    Signed with ``key``, of ``house``, an ``mpc`` power finite within
    ``[0, q_max_w]`` W (or, for a device that takes setpoints, an ``mpc``
    setpoint and no power) or a ``manual`` setpoint, finite within ``setpoints_c``
    (5–28 °C, or a device's narrower range).
    """
    try:
        document = json.loads(payload)
    except (ValueError, RecursionError) as err:
        raise RefusedCommandError("malformed", str(err)) from None
    if not isinstance(document, dict):
        raise RefusedCommandError("malformed", "not a JSON object")
    try:
        canonical(document)
    except SignatureError as err:  # NaN or ±∞ somewhere: never signed by the service
        raise RefusedCommandError("non-finite number", str(err)) from None
    try:
        verify(document, key)
    except SignatureError as err:  # "unsigned" or "wrong signature": the reason itself
        raise RefusedCommandError(str(err)) from None
    try:
        command = CommandMessage.model_validate(document)
    except ValidationError as err:
        raise RefusedCommandError("malformed", str(err.errors()[0]["msg"])) from None
    if command.house != house:
        raise RefusedCommandError("another house", repr(command.house))
    if is_mpc_setpoint(command):
        _check_setpoint(command.setpoint_c, setpoints_c)
    elif command.mode == "mpc":
        power = command.q_heat_w
        if power is None or not math.isfinite(power) or not 0.0 <= power <= q_max_w:
            raise RefusedCommandError("power out of range", f"{power} W, not within 0…{q_max_w} W")
    elif command.mode == "manual":
        _check_setpoint(command.setpoint_c, setpoints_c)
    else:
        raise RefusedCommandError("not a command", f"mode {command.mode}")
    return command


def is_mpc_setpoint(command: CommandMessage) -> bool:
    """An MPC command for a device that takes setpoints: a setpoint and no power."""
    return command.mode == "mpc" and command.q_heat_w is None and command.setpoint_c is not None


def _check_setpoint(setpoint: float | None, setpoints_c: tuple[float, float]) -> None:
    low, high = max(setpoints_c[0], SETPOINT_MIN_C), min(setpoints_c[1], SETPOINT_MAX_C)
    if setpoint is None or not low <= setpoint <= high:
        raise RefusedCommandError(
            "setpoint out of range", f"{setpoint} °C, not within {low}…{high} °C"
        )


def load_key(key_file: Path | None) -> bytes:
    """The house's command key: from ``key_file``, else ``HEATMPC_GATEWAY_KEY`` (hex)."""
    if key_file is not None:
        return parse_key(key_file.read_text(encoding="utf-8"))
    if KEY_ENV in os.environ:
        return parse_key(os.environ[KEY_ENV])
    raise ValueError(
        f"the gateway needs its house's command key: --key-file FILE or {KEY_ENV}, "
        "as printed by `heatmpc gateway-key --house ID` where the service's secret is set"
    )


Served = Literal["command", "hold", "fail-safe"]


@dataclass
class FailSafe:
    """How a device serves slot after slot: its command, a held one, or its fail-safe.

    ``missed`` counts the slots in a row without a valid command.
    """

    hold_slots: int = 1
    missed: int = 0

    def served(self, has_command: bool) -> Served:
        """What this slot is served by, given whether its valid command came."""
        if has_command:
            self.missed = 0
            return "command"
        self.missed += 1
        return "hold" if self.missed <= self.hold_slots else "fail-safe"

    @property
    def failed_safe(self) -> bool:
        """The fail-safe is in charge (since the last slot served)."""
        return self.missed > self.hold_slots
