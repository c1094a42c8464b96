"""``heatmpc ha``: the bridge beside Home Assistant, over its WebSocket API.

The house side of :class:`~service.bridge.loop.Bridge` on Home Assistant: the
sensors are entities (°F converted by their ``unit_of_measurement``; an entity
``unavailable`` or ``unknown`` is left out of the average), the forecast is the
weather entity's hourly one (``weather.get_forecasts``), the device is a
``climate`` (``climate.set_temperature``), a ``number``/``input_number`` in W
(``set_value``) or a ``switch``/``input_boolean`` (on from the slot's start for
the duty cycle's seconds, then off). heatmpc's state shows as ``sensor``
entities ``sensor.heatmpc_<house>_<what>`` (mode, setpoint or power, plan,
ErrorS, energy today, model version, and the bridge's own: what served the slot).

Slots are the wall clock's, at each quarter hour; a simulated house (the demo)
names a clock entity instead, whose state is the simulated slot's start.
Home Assistant away (restarting, say): the slot goes without the bridge (the
device keeps its setting), the bridge reconnects and the next slot is served.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
from collections.abc import AsyncIterator
from datetime import datetime
from typing import Any

from service.bridge.config import HaBridgeConfig
from service.bridge.devices import Action, Device
from service.bridge.ha_client import EntityState, HomeAssistant, HomeAssistantError
from service.bridge.link import ServiceLink
from service.bridge.loop import (
    SLOT_S,
    Bridge,
    HouseUnavailableError,
    Readings,
    next_slot,
    reading,
    wall_slots,
)
from service.bus.commands import load_key
from service.io.timeseries import parse_time
from service.schemas.common import from_s

log = logging.getLogger(__name__)


def _reading(entity: EntityState | None) -> float | None:
    """An entity's value now, converted by its ``unit_of_measurement``, if it has one."""
    if entity is None:
        return None
    return reading(entity.state, entity.attributes.get("unit_of_measurement"))


MISSING = ("unavailable", "unknown", "none", "")


class HomeAssistantSide:
    """The house as Home Assistant sees it, through its connection (replaced on loss)."""

    def __init__(self, config: HaBridgeConfig, client: HomeAssistant | None = None):
        self.config = config
        self._client = client
        self.house = config.service.house
        self._switch_off: asyncio.Task[None] | None = None

    @property
    def client(self) -> HomeAssistant:
        if self._client is None or not self._client.connected:
            raise HouseUnavailableError("Home Assistant: not connected")
        return self._client

    @client.setter
    def client(self, client: HomeAssistant | None) -> None:
        self._client = client

    def _unavailable(self, err: Exception) -> HouseUnavailableError:
        return HouseUnavailableError(f"Home Assistant: {err}")

    async def read(self) -> Readings:
        sensors = self.config.sensors
        try:
            states = await self.client.states()
        except HomeAssistantError as err:
            raise self._unavailable(err) from err
        indoor = [_reading(states.get(entity)) for entity in sensors.indoor]
        present = [t for t in indoor if t is not None]
        t_in = sum(present) / len(present) if present else None
        t_out = None
        if sensors.outdoor is not None:
            t_out = _reading(states.get(sensors.outdoor))
        if t_out is None and sensors.weather is not None:
            weather = states.get(sensors.weather)
            if weather is not None and weather.state.lower() not in MISSING:
                unit = weather.attributes.get("temperature_unit")
                t_out = reading(weather.attributes.get("temperature"), unit)
        power = _reading(states.get(sensors.power)) if sensors.power else None
        return Readings(t_in, t_out, power if power is not None and power >= 0 else None)

    async def forecast(self) -> list[dict[str, Any]] | None:
        weather = self.config.sensors.weather
        if weather is None:
            return None
        try:
            rows = await self.client.forecast(weather, "hourly")
            state = await self.client.state(weather)
        except HomeAssistantError as err:
            log.warning("the forecast of %s: %s", weather, err)
            return None
        unit = state.attributes.get("temperature_unit") if state is not None else None
        points = []
        for row in rows:
            value = reading(row.get("temperature"), unit)
            when = row.get("datetime")
            if value is None or not isinstance(when, str):
                continue
            try:
                moment = datetime.fromisoformat(when)
            except ValueError:
                continue
            points.append({"time": moment.isoformat(), "t_out_c": value})
        return points or None

    async def capture(self) -> dict[str, Any]:
        device = self.config.device
        try:
            state = await self.client.state(device.entity)
        except HomeAssistantError as err:
            raise self._unavailable(err) from err
        if state is None or state.state.lower() in MISSING:
            raise HouseUnavailableError(f"{device.entity} is not available to take over")
        if device.kind == "climate":
            return {"temperature": state.attributes.get("temperature")}
        if device.kind == "number":
            return {"value": float(state.state)}
        return {"on": state.state == "on"}

    async def apply(self, action: Action, own: dict[str, Any]) -> None:
        device = self.config.device
        domain = device.entity.partition(".")[0]
        target = {"entity_id": device.entity}
        try:
            if device.kind == "climate":
                setpoint = own.get("temperature") if action.restore else action.setpoint_c
                if setpoint is not None:
                    await self.client.call_service(
                        "climate", "set_temperature", {"temperature": setpoint}, target=target
                    )
            elif device.kind == "number":
                value = own.get("value") if action.restore else action.power_w
                if value is not None:
                    await self.client.call_service(
                        domain, "set_value", {"value": value}, target=target
                    )
            else:
                await self._switch(domain, target, action, own)
        except HomeAssistantError as err:
            raise self._unavailable(err) from err

    async def _switch(
        self, domain: str, target: dict[str, Any], action: Action, own: dict[str, Any]
    ) -> None:
        if self._switch_off is not None:
            self._switch_off.cancel()
            self._switch_off = None
        on = bool(own.get("on")) if action.restore else (action.on_s or 0.0) > 0.0
        await self.client.call_service(domain, "turn_on" if on else "turn_off", target=target)
        if not action.restore and on and (action.on_s or 0.0) < SLOT_S:
            self._switch_off = asyncio.create_task(self._off_after(domain, target, action.on_s))

    async def _off_after(self, domain: str, target: dict[str, Any], on_s: float | None) -> None:
        await asyncio.sleep(on_s or 0.0)
        with contextlib.suppress(HomeAssistantError):  # away: the next slot sets it anew
            await self.client.call_service(domain, "turn_off", target=target)

    async def show(self, entities: dict[str, tuple[Any, dict[str, Any]]]) -> None:
        client = self.client
        try:
            await asyncio.gather(
                *(
                    client.set_state(f"sensor.heatmpc_{self.house}_{suffix}", str(state), values)
                    for suffix, (state, values) in entities.items()
                )
            )
        except HomeAssistantError as err:
            raise self._unavailable(err) from err


async def clock_slots(client: HomeAssistant, entity: str) -> AsyncIterator[int]:
    """A simulated house's slots: each new state of its clock entity (RFC 3339)."""
    last = None
    current = await client.state(entity)
    if current is not None and current.state.lower() not in MISSING:
        last = parse_time(current.state)
        yield last
    async for state in client.watch([entity]):
        if state.state.lower() in MISSING:
            continue
        slot_s = parse_time(state.state)
        if last is None or slot_s > last:
            last = slot_s
            yield slot_s


async def run_bridge(config: HaBridgeConfig, *, stop_after_idle_s: float | None = None) -> int:
    """Serve slots until stopped (SIGTERM, SIGINT, or idle), then hand the device back.

    A Home Assistant that goes away is reconnected to (1 s … 30 s apart); the slots it
    missed went without the bridge (the device kept its setting). A house whose service
    settings do not suit the device (``ValueError``) stops the bridge before it drives it.
    """
    key = load_key(config.service.key_file)
    token = config.service_token()
    link = ServiceLink(
        config.service.url,
        config.service.house,
        token.get_secret_value() if token else None,
        timeout_s=config.service.timeout_s,
    )
    stopping = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stopping.set)
    side = HomeAssistantSide(config)
    bridge = Bridge(
        side,
        link,
        Device(config.device),
        key=key,
        wait_s=config.service.wait_s,
        state_file=config.state_file,
    )
    client: HomeAssistant | None = None
    try:
        while not stopping.is_set():
            client = await _connect(config, stopping)
            if client is None:
                break
            side.client = client
            try:
                if bridge.own is None:
                    await bridge.take_over()
                await _serve(bridge, client, config, stopping, stop_after_idle_s)
            except (HomeAssistantError, HouseUnavailableError) as err:
                log.warning("Home Assistant: %s: reconnecting", err)
                await client.close()
                client = None
                continue
            break
        if bridge.own is not None:
            if client is None or not client.connected:
                client = await _connect(config, asyncio.Event(), attempts=3)
            if client is not None:
                side.client = client
                with contextlib.suppress(HomeAssistantError, HouseUnavailableError):
                    await bridge.hand_back()
    finally:
        if client is not None:
            await client.close()
        await link.close()
    bridge.log_stop()
    return 0


async def _connect(
    config: HaBridgeConfig, stopping: asyncio.Event, attempts: int | None = None
) -> HomeAssistant | None:
    """A connection to Home Assistant, retried with back-off (1 s … 30 s) until stopped."""
    delay, tried = 1.0, 0
    token = config.ha_token().get_secret_value()
    while not stopping.is_set():
        try:
            return await HomeAssistant.connect(config.home_assistant.url, token)
        except HomeAssistantError as err:
            tried += 1
            if attempts is not None and tried >= attempts:
                return None
            log.log(logging.WARNING if tried == 1 else logging.DEBUG, "Home Assistant: %s", err)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stopping.wait(), delay)
        delay = min(delay * 2, 30.0)
    return None


async def _serve(
    bridge: Bridge,
    client: HomeAssistant,
    config: HaBridgeConfig,
    stopping: asyncio.Event,
    stop_after_idle_s: float | None,
) -> None:
    simulation = config.simulation
    slots = clock_slots(client, simulation.clock_entity) if simulation else wall_slots()
    served: int | None = None
    while not stopping.is_set():
        try:
            slot_s = await next_slot(slots, stopping, stop_after_idle_s)
        except StopAsyncIteration:
            raise HomeAssistantError("the clock entity's subscription ended") from None
        if slot_s is None:
            return  # stopped, or idle for too long
        if served is not None and slot_s <= served:
            continue
        served = slot_s
        action = await bridge.serve_slot(slot_s)
        log.debug("slot %s: %s", from_s(slot_s), action)
        if action is None:  # Home Assistant went away mid-slot: a new connection
            raise HomeAssistantError("unreachable during a slot")
