"""What a slot's command becomes on the device a home has (pure: no I/O).

Three kinds, as Home Assistant and MQTT devices are:

- ``climate`` (a thermostatic radiator valve, a heat pump's room thermostat): it
  takes setpoints. The house's ``command`` setting is ``setpoint``; the plan's
  target goes to the device, whose own thermostat heats.
- ``number`` (a power input in W: an electric radiator's or a heat pump's limit):
  the plan's power.
- ``switch`` (a relay, a smart plug): the plan's power as a duty cycle
  (:class:`~service.core.local_control.DutyCycle`), on from the slot's start.

A slot without a valid command holds the last action for one slot; then the
device's fail-safe: its own setting restored as it was before heatmpc took
over, or, for a ``number`` or ``switch`` set so, an on/off thermostat at
``fail_safe_setpoint_c``. A ``manual`` command (the house set to manual in the
service) is its setpoint: the device's own for a ``climate``, the on/off
thermostat's for the others.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from service.bridge.config import DeviceRules
from service.bus.commands import FailSafe, RefusedCommandError, Served, is_mpc_setpoint
from service.core.local_control import DutyCycle, OnOffThermostat
from service.schemas.bus import CommandMessage

SLOT_S = 900.0


@dataclass(frozen=True, slots=True)
class Action:
    """What the device does over one slot; ``source`` says why.

    Exactly one of ``setpoint_c`` (climate), ``power_w`` (number), ``on_s`` (switch: seconds
    on from the slot's start) or ``restore`` is set; ``heat_w`` is the slot's mean power
    when the bridge knows it (not for a device heating to a setpoint on its own).
    """

    source: str
    setpoint_c: float | None = None
    power_w: float | None = None
    on_s: float | None = None
    restore: bool = False
    heat_w: float | None = None


@dataclass
class DeviceState:
    """What a device's rule carries from slot to slot."""

    slots: FailSafe = field(default_factory=FailSafe)
    last: Action | None = None
    carry_s: float = 0.0
    heating: bool = False


class Device:
    """The rule of one device: a slot's checked command (or none) to its action."""

    def __init__(self, rules: DeviceRules):
        self.rules = rules
        self.duty = DutyCycle(SLOT_S, rules.min_on_s, rules.min_off_s)
        self.thermostat = OnOffThermostat()
        self.state = DeviceState()

    def accept(self, command: CommandMessage) -> CommandMessage:
        """``command`` if this kind of device can follow it, else refused (as a gateway would).

        A ``climate`` device takes setpoints only; a ``number`` or ``switch`` takes powers
        and ``manual`` setpoints.
        """
        if self.rules.kind == "climate":
            if command.mode == "mpc" and not is_mpc_setpoint(command):
                raise RefusedCommandError(
                    "not for this device",
                    "a climate device takes setpoints: set the house's command to setpoint",
                )
        elif is_mpc_setpoint(command):
            raise RefusedCommandError(
                "not for this device",
                f"a {self.rules.kind} device takes powers: set the house's command to power",
            )
        return command

    @property
    def failed_safe(self) -> bool:
        return self.state.slots.failed_safe

    def action(self, command: CommandMessage | None, t_in_c: float | None) -> Action:
        """The action of a slot: its valid ``command``, or ``None`` (none came, or refused)."""
        state = self.state
        served: Served = state.slots.served(command is not None)
        if command is not None:
            action = self._follow(command, t_in_c)
            state.last = action
            return action
        if served == "hold" and state.last is not None:
            return self._hold(state.last)
        return self._fail_safe(t_in_c)

    def _follow(self, command: CommandMessage, t_in_c: float | None) -> Action:
        rules = self.rules
        if command.mode == "manual":
            assert command.setpoint_c is not None  # checked: a manual command has one
            if rules.kind == "climate":
                return Action("manual", setpoint_c=self._on_step(command.setpoint_c))
            return self._thermostat("manual", command.setpoint_c, t_in_c)
        if rules.kind == "climate":
            assert command.setpoint_c is not None  # accepted: an MPC setpoint
            return Action("setpoint", setpoint_c=self._on_step(command.setpoint_c))
        power = float(command.q_heat_w or 0.0)
        if rules.kind == "number":
            return Action("command", power_w=power, heat_w=power)
        on_s, self.state.carry_s = self.duty.on_s(power, rules.q_max_w, self.state.carry_s)
        return Action("command", on_s=on_s, heat_w=rules.q_max_w * on_s / SLOT_S)

    def _on_step(self, setpoint_c: float) -> float:
        """``setpoint_c`` rounded up to the device's step, within its range."""
        step, rules = self.rules.setpoint_step_c, self.rules
        stepped = math.ceil(round(setpoint_c / step, 9)) * step
        if stepped > rules.setpoint_max_c:
            stepped = math.floor(round(rules.setpoint_max_c / step, 9)) * step
        return round(max(stepped, rules.setpoint_min_c), 6)

    def _hold(self, last: Action) -> Action:
        if last.on_s is not None:  # the same power again, through the duty cycle
            assert last.heat_w is not None
            on_s, self.state.carry_s = self.duty.on_s(
                last.heat_w, self.rules.q_max_w, self.state.carry_s
            )
            return replace(
                last, source="hold", on_s=on_s, heat_w=self.rules.q_max_w * on_s / SLOT_S
            )
        return replace(last, source="hold")

    def _fail_safe(self, t_in_c: float | None) -> Action:
        self.state.carry_s = 0.0
        if self.rules.fail_safe == "restore":
            return Action("fail-safe", restore=True)
        return self._thermostat("fail-safe", self.rules.fail_safe_setpoint_c, t_in_c)

    def _thermostat(self, source: str, setpoint_c: float, t_in_c: float | None) -> Action:
        """On/off at ``setpoint_c`` (its deadband around it), for a whole slot."""
        state, q_max = self.state, self.rules.q_max_w
        if t_in_c is not None:
            low = setpoint_c - self.thermostat.offset_k
            state.heating = self.thermostat.step(state.heating, t_in_c, low)
        heat = q_max if state.heating else 0.0
        if self.rules.kind == "number":
            return Action(source, power_w=heat, heat_w=heat)
        return Action(source, on_s=SLOT_S if state.heating else 0.0, heat_w=heat)
