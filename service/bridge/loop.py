"""One slot after another: read the house, report to the service, apply the command.

The same loop whatever the house side is (Home Assistant, an MQTT broker): a
:class:`HouseSide` reads the sensors, applies an :class:`~.devices.Action`
and shows heatmpc's state where the user looks. Per slot:

1. the readings of the slot's start (indoor averaged over the sensors that are
   available, outdoor, and the heat the device drew over the slot before);
2. the samples to the service (kept until acknowledged), the weather forecast
   every hour;
3. the slot's command, signed, within ``wait_s``; checked as a gateway checks
   it (:func:`service.bus.commands.check_command`) and for this slot only;
4. the device's action (:class:`~.devices.Device`), applied; heatmpc's state shown.

The device's own setting is captured when the bridge first takes over and kept
in ``state_file``, so that a restarted bridge still restores the user's setting
and not its own; it is restored on the fail-safe and when the bridge stops.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections import Counter
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Protocol
from zoneinfo import ZoneInfo

from service.bridge.devices import Action, Device
from service.bridge.link import Link, ServiceRefusedError, ServiceUnavailableError
from service.bus.commands import RefusedCommandError, check_command
from service.schemas.bus import CommandMessage
from service.schemas.common import from_s, to_s

log = logging.getLogger(__name__)

SLOT_S = 900


async def wall_slots() -> AsyncIterator[int]:
    """The start of each quarter hour of the wall clock, as it comes (the current one first)."""
    while True:
        slot_s = int(time.time()) // SLOT_S * SLOT_S
        yield slot_s
        await asyncio.sleep(max(slot_s + SLOT_S - time.time(), 0.0) + 1.0)


async def next_slot(
    slots: AsyncIterator[int], stopping: asyncio.Event, idle_s: float | None
) -> int | None:
    """The next of ``slots``, or ``None`` once ``stopping`` is set or none came for ``idle_s``.

    The end of ``slots`` (``StopAsyncIteration``: a subscription gone) is the caller's.
    """
    coming = asyncio.ensure_future(anext(slots))
    stop = asyncio.ensure_future(stopping.wait())
    done, _ = await asyncio.wait(
        {coming, stop}, timeout=idle_s, return_when=asyncio.FIRST_COMPLETED
    )
    stop.cancel()
    if coming not in done:
        coming.cancel()
        return None
    return coming.result()


class HouseUnavailableError(RuntimeError):
    """The house's side (Home Assistant, the broker) cannot be reached now."""


@dataclass(frozen=True, slots=True)
class Readings:
    """A slot's start: °C (converted), and the device's power now, W, if a sensor says."""

    t_in_c: float | None
    t_out_c: float | None
    power_w: float | None = None


FAHRENHEIT = ("°F", "F", "℉")


def reading(value: Any, unit: str | None) -> float | None:
    """A sensor's value as a number in °C or W (°F, K and kW converted by ``unit``), or
    ``None`` when it is not one: text that is no number (``unavailable``), non-finite, a bool.
    """
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        return None
    try:
        number = float(value)
    except ValueError:
        return None
    if not math.isfinite(number):
        return None
    if unit in FAHRENHEIT:
        return (number - 32.0) * 5.0 / 9.0
    if unit == "K":
        return number - 273.15
    if unit == "kW":
        return number * 1000.0
    return number


class HouseSide(Protocol):
    async def read(self) -> Readings: ...

    async def forecast(self) -> list[dict[str, Any]] | None:
        """Forecast points of the service's ``POST …/forecasts`` (``time``, ``t_out_c``…)."""
        ...

    async def capture(self) -> dict[str, Any]:
        """The device's own setting now, as :meth:`apply` restores it."""
        ...

    async def apply(self, action: Action, own: dict[str, Any]) -> None: ...

    async def show(self, entities: dict[str, tuple[Any, dict[str, Any]]]) -> None:
        """heatmpc's state: entity suffix → (state, attributes)."""
        ...


@dataclass
class BridgeStats:
    slots: int = 0
    applied: int = 0
    sources: Counter[str] = field(default_factory=Counter)
    refused: Counter[str] = field(default_factory=Counter)
    last_refusal: str | None = None
    unreachable: int = 0


class Bridge:
    def __init__(
        self,
        side: HouseSide,
        link: Link,
        device: Device,
        *,
        key: bytes,
        wait_s: float = 20.0,
        state_file: Path | None = None,
        time_zone: str = "Europe/Oslo",
    ):
        self.side = side
        self.link = link
        self.device = device
        self.key = key
        self.wait_s = wait_s
        self.state_file = state_file
        self.zone = ZoneInfo(time_zone)
        self.stats = BridgeStats()
        self.own: dict[str, Any] | None = None
        self._previous: dict[str, Any] | None = None  # the last slot's sample, to complete
        self._last_t_out_c: float | None = None
        self._energy_day: tuple[str, float] = ("", 0.0)  # local date, kWh

    @property
    def house(self) -> str:
        return self.link.house

    def log_stop(self) -> None:
        stats = self.stats
        log.info(
            "bridge of %s stops: %d slots, %d commands applied, sources %s, refused %s",
            self.house,
            stats.slots,
            stats.applied,
            dict(stats.sources),
            dict(stats.refused),
        )

    async def take_over(self) -> None:
        """Check the service's house against the device; capture the user's own setting."""
        house = await self.link.house_settings()
        if house is not None:  # a link that can ask (REST): else the device refuses the wrong
            kind, command = self.device.rules.kind, house.get("command", "power")
            wanted = "setpoint" if kind == "climate" else "power"
            if command != wanted:
                raise ValueError(
                    f"house {self.house!r} commands {command}s, and a {kind} device takes "
                    f"{wanted}s: PATCH /api/v1/houses/{self.house} with command={wanted!r}"
                )
            self.zone = ZoneInfo(str(house.get("time_zone", self.zone.key)))
        if self.state_file is not None and self.state_file.exists():
            self.own = json.loads(self.state_file.read_text(encoding="utf-8"))
            log.info("the device's own setting, as captured before: %s", self.own)
            return
        self.own = await self.side.capture()
        if self.state_file is not None:
            self.state_file.parent.mkdir(parents=True, exist_ok=True)
            self.state_file.write_text(json.dumps(self.own), encoding="utf-8")
        log.info("took over the device; its own setting: %s", self.own)

    async def hand_back(self) -> None:
        """The last slot's sample completed and sent; the device's own setting restored."""
        if self.own is None:
            return
        previous = self._previous
        if previous is not None and "q_heat_w" not in previous:
            with contextlib.suppress(HouseUnavailableError):
                power_w = (await self.side.read()).power_w
                if power_w is not None:
                    previous["q_heat_w"] = power_w
        if previous is not None or self.link.outbox:
            try:
                await self.link.send_samples([previous] if previous is not None else [])
            except ServiceUnavailableError as err:
                log.warning("the last samples could not be sent (%s): lost", err)
        await self.side.apply(Action("stopped", restore=True), self.own)
        if self.state_file is not None:
            self.state_file.unlink(missing_ok=True)
        log.info("handed the device back: %s", self.own)

    async def serve_slot(self, slot_s: int) -> Action | None:
        """Serve ``slot_s``; the action applied, or ``None`` when the house was unreachable."""
        assert self.own is not None, "take_over() first"
        self.stats.slots += 1
        try:
            readings = await self.side.read()
        except HouseUnavailableError as err:
            # Nothing to read and nothing to drive: the device keeps what it has, its own
            # thermostat or the last setting; the next slot starts afresh.
            self.stats.unreachable += 1
            log.warning("slot %s: the house is unreachable (%s)", from_s(slot_s), err)
            return None
        await self._report(slot_s, readings)
        command = await self._command(slot_s)
        failed_safe = self.device.failed_safe
        action = self.device.action(command, readings.t_in_c)
        if self.device.failed_safe and not failed_safe:
            log.warning("slot %s: no valid command for two slots: fail-safe", from_s(slot_s))
        elif failed_safe and not self.device.failed_safe:
            log.info("slot %s: commands are back", from_s(slot_s))
        try:
            await self.side.apply(action, self.own)
        except HouseUnavailableError as err:
            self.stats.unreachable += 1
            log.warning("slot %s: the device is unreachable (%s)", from_s(slot_s), err)
            return None
        self.stats.sources[action.source] += 1
        self.stats.applied += action.source in ("command", "setpoint", "manual")
        self._count_energy(slot_s, action, readings)
        with contextlib.suppress(HouseUnavailableError):  # shown again next slot
            await self.side.show(await self._entities(slot_s, action))
        return action

    async def _report(self, slot_s: int, readings: Readings) -> None:
        t_out = readings.t_out_c if readings.t_out_c is not None else self._last_t_out_c
        self._last_t_out_c = t_out
        samples: list[dict[str, Any]] = []
        if self._previous is not None:
            if "q_heat_w" not in self._previous and readings.power_w is not None:
                self._previous["q_heat_w"] = readings.power_w  # what it drew until now
            samples.append(self._previous)
        current: dict[str, Any] | None = None
        if t_out is not None:
            current = {"time": from_s(slot_s).isoformat(), "t_in_c": readings.t_in_c}
            current["t_out_c"] = t_out
            samples.append(current)
        try:
            await self.link.send_samples(samples)
            if slot_s % 3600 == 0 or self.stats.slots == 1:
                points = await self.side.forecast()
                if points:
                    await self.link.send_forecast(points)
        except (ServiceUnavailableError, HouseUnavailableError) as err:
            log.warning("slot %s: samples kept for later: %s", from_s(slot_s), err)
        self._previous = current

    async def _command(self, slot_s: int) -> CommandMessage | None:
        """The first valid command of ``slot_s`` among those that come within ``wait_s``.

        Each is checked as a gateway checks it; one refused, or of another slot, is passed
        over (a forged command cannot keep the real one out).
        """
        try:
            async for payload in self.link.commands(slot_s, self.wait_s):
                command = self._checked(payload)
                if command is None:
                    continue
                if to_s(command.slot) == slot_s and to_s(command.valid_until) > slot_s:
                    return command
        except ServiceUnavailableError as err:
            log.warning("slot %s: the service is unreachable: %s", from_s(slot_s), err)
        return None

    def _checked(self, payload: bytes) -> CommandMessage | None:
        rules = self.device.rules
        try:
            command = check_command(
                payload,
                self.house,
                self.key,
                rules.q_max_w,
                (rules.setpoint_min_c, rules.setpoint_max_c),
            )
            return self.device.accept(command)
        except RefusedCommandError as refused:
            self.stats.refused[refused.reason] += 1
            self.stats.last_refusal = str(refused)
            if self.stats.refused[refused.reason] == 1:
                log.warning("refused a command (%s); counted from now on", refused)
            return None

    def _count_energy(self, slot_s: int, action: Action, readings: Readings) -> None:
        heat_w = action.heat_w
        if self._previous is not None and heat_w is not None:
            self._previous["q_heat_w"] = heat_w  # this slot's sample, sent again completed
        if heat_w is None:
            heat_w = readings.power_w  # the device heats on its own: what it drew before
        day = datetime.fromtimestamp(slot_s, self.zone).date().isoformat()
        today, kwh = self._energy_day
        if day != today:
            kwh = 0.0
        if heat_w is not None and math.isfinite(heat_w):
            kwh += heat_w * SLOT_S / 3.6e6
        self._energy_day = (day, kwh)

    async def _entities(self, slot_s: int, action: Action) -> dict[str, tuple[Any, dict[str, Any]]]:
        try:
            status = await self.link.status()
        except (ServiceUnavailableError, ServiceRefusedError):  # shown all the same
            status = {}
        stats = self.stats
        bridge_attributes = {
            "slot": from_s(slot_s).isoformat(),
            "commands_applied": stats.applied,
            "commands_refused": dict(stats.refused),
            "last_refusal": stats.last_refusal,
            "friendly_name": f"heatmpc {self.house}: bridge",
        }
        entities: dict[str, tuple[Any, dict[str, Any]]] = {
            "bridge": (action.source, bridge_attributes),
            "mode": (
                status.get("mode", "unknown"),
                {"friendly_name": f"heatmpc {self.house}: mode"},
            ),
            "plan_status": (
                status.get("last_status") or "unknown",
                {"friendly_name": f"heatmpc {self.house}: plan"},
            ),
            "error_s": (
                _number(status.get("error_s")),
                {"unit_of_measurement": "K", "friendly_name": f"heatmpc {self.house}: ErrorS"},
            ),
            "energy_today": (
                round(self._energy_day[1], 3),
                {
                    "unit_of_measurement": "kWh",
                    "device_class": "energy",
                    "state_class": "total_increasing",
                    "friendly_name": f"heatmpc {self.house}: energy today",
                },
            ),
            "model_version": (
                status.get("active_version") or "none",
                {"friendly_name": f"heatmpc {self.house}: model version"},
            ),
        }
        if action.setpoint_c is not None:
            entities["setpoint"] = (
                action.setpoint_c,
                {"unit_of_measurement": "°C", "friendly_name": f"heatmpc {self.house}: setpoint"},
            )
        if action.heat_w is not None:
            entities["power"] = (
                round(action.heat_w, 1),
                {"unit_of_measurement": "W", "friendly_name": f"heatmpc {self.house}: power"},
            )
        return entities


def _number(value: Any) -> Any:
    return "unknown" if value is None else value
