"""The simulated house through Home Assistant: its sensors are entities, its heater one too.

Each slot, in simulated time: write the readings at the slot's start into Home
Assistant (indoor and outdoor temperature, the heater's mean power over the
slot before), then the slot's time into the clock entity; wait until the
bridge says it has served that slot (its ``sensor.heatmpc_<house>_bridge``) or
``timeout_s``; then heat the EnergyPlus house for the slot with what the
device entity says: the heater switch of Home Assistant's own
``generic_thermostat`` (on: full power; a ``climate`` device), or the power of
an ``input_number`` in W (a ``number`` device). Nothing of heatmpc's reaches
the house but through Home Assistant.

Home Assistant away (restarted, say): the house waits for it to be back (up to
``ha_wait_s``) and the slot heats with what the device said last, as a
heater does whose hub is gone.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections import Counter
from datetime import date, timedelta
from pathlib import Path
from typing import Any

from service.bridge.ha_client import HomeAssistant, HomeAssistantError
from service.bridge.ha_instance import HouseEntities
from service.emulator.house import HouseSpec
from service.emulator.plant import EnergyPlusPlant
from service.schemas.common import from_s

log = logging.getLogger(__name__)


async def _write(client: HomeAssistant, entity: str, value: float, unit: str, name: str) -> None:
    attributes = {"unit_of_measurement": unit, "friendly_name": name}
    if unit in ("°C", "°F"):
        attributes["device_class"] = "temperature"
    elif unit == "W":
        attributes["device_class"] = "power"
    await client.set_state(entity, f"{value:.3f}", attributes)


async def _served(client: HomeAssistant, entity: str, slot: str, timeout_s: float) -> str | None:
    """The bridge's source of ``slot`` once it says it served it, or ``None`` at the deadline."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = await client.state(entity)
        if state is not None and state.attributes.get("slot") == slot:
            return state.state
        await asyncio.sleep(0.05)
    return None


async def run_ha_house(
    house: str,
    epw: Path,
    start: date,
    days: int,
    *,
    ha_url: str,
    ha_token: str,
    device: str = "climate",
    timeout_s: float = 30.0,
    ha_wait_s: float = 120.0,
    fahrenheit: bool = False,
    stats_path: Path | None = None,
    spec: HouseSpec | None = None,
) -> dict[str, Any]:
    """Run the house ``days`` days through Home Assistant; its stats (also to ``stats_path``)."""
    plant = EnergyPlusPlant(epw, start, start + timedelta(days=days - 1), spec=spec)
    q_max = plant.spec.q_max_w
    entities = HouseEntities(house, q_max_w=q_max)
    sources: Counter[str] = Counter()
    timeouts, ha_gaps, applied_w = 0, 0, 0.0
    started = time.perf_counter()
    client: HomeAssistant | None = None
    try:
        for _ in range(days * 96):
            m = plant.measure()
            slot = from_s(m.time_s).isoformat()
            while True:  # the slot is written whole, through a live connection
                try:
                    if client is None:
                        client = await _reconnect(ha_url, ha_token, ha_wait_s)
                    t_in, unit = m.t_in_c, "°C"
                    if fahrenheit:  # the indoor sensor's own unit; the weather's is °C
                        t_in, unit = t_in * 9 / 5 + 32, "°F"
                    await _write(client, entities.indoor, t_in, unit, f"{house} indoor")
                    await client.set_state(
                        entities.outdoor,
                        f"{m.t_out_c:.3f}",
                        {
                            "unit_of_measurement": "°C",
                            "device_class": "temperature",
                            "friendly_name": f"{house} outdoor",
                            "forecast": _forecast(plant, m.time_s),
                        },
                    )
                    await _write(client, entities.power, applied_w, "W", f"{house} heater")
                    await client.set_state(entities.clock, slot, {"friendly_name": "clock"})
                    source = await _served(client, entities.bridge, slot, timeout_s)
                    power = await _device_power(client, entities, device, q_max)
                    break
                except HomeAssistantError as err:
                    log.warning("slot %s: Home Assistant away (%s): waiting for it", slot, err)
                    ha_gaps += 1
                    if client is not None:
                        await client.close()
                    client = None
            if source is None:
                timeouts += 1
                source = "no bridge"
            sources[source] += 1
            applied_w = plant.apply(power)
    finally:
        plant.close()
        if client is not None:
            await client.close()
    stats = {
        "start": from_s(plant.start_s).isoformat(),
        "slots": days * 96,
        "sources": dict(sources),
        "commands_applied": sum(sources[s] for s in ("command", "setpoint", "manual")),
        "timeouts": timeouts,
        "ha_gaps": ha_gaps,
        "energy_kwh": plant.applied_kwh,
        "wall_s": time.perf_counter() - started,
    }
    if stats_path is not None:
        stats_path.write_text(json.dumps(stats) + "\n", encoding="utf-8")
    return stats


def _forecast(plant: EnergyPlusPlant, time_s: int) -> list[dict[str, Any]]:
    """The next 48 hours' outdoor temperature (°C), hourly, as a weather entity's forecast."""
    ahead = plant.forecast(time_s, 192)
    return [
        {"datetime": from_s(int(t)).isoformat(), "temperature": float(t_out), "condition": "cloudy"}
        for t, t_out in zip(ahead.time_s[::4], ahead.t_out_c[::4], strict=True)
    ]


async def _device_power(
    client: HomeAssistant, entities: HouseEntities, device: str, q_max_w: float
) -> float:
    """What the heater entity says now, in W: the switch at full power, or the number."""
    if device == "climate":
        heater = await client.state(entities.heater)
        return q_max_w if heater is not None and heater.state == "on" else 0.0
    number = await client.state(entities.heater_power)
    try:
        return min(max(float(number.state), 0.0), q_max_w) if number is not None else 0.0
    except ValueError:
        return 0.0


async def _reconnect(url: str, token: str, wait_s: float) -> HomeAssistant:
    """A connection within ``wait_s``; else the run cannot go on (RuntimeError)."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return await HomeAssistant.connect(url, token)
        except HomeAssistantError as err:
            if time.monotonic() > deadline:
                raise RuntimeError(f"Home Assistant at {url} away for {wait_s:.0f} s") from err
            await asyncio.sleep(0.5)
