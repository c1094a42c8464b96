"""The Home Assistant client against a real Home Assistant (one instance for the module)."""

import asyncio
import time
from collections.abc import Awaitable, Callable
from datetime import UTC, datetime, timedelta
from typing import TypeVar

import pytest

from service.bridge.ha_client import (
    EntityState,
    HomeAssistant,
    HomeAssistantAuthError,
    HomeAssistantUnavailable,
)
from tests.support.homeassistant import HOUSE

pytestmark = pytest.mark.slow

T = TypeVar("T")


async def eventually(check: Callable[[], Awaitable[T]], timeout_s: float, what: str) -> T:
    """The first truthy value of ``await check()``, polled, or a failure naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        last = await check()
        if last:
            return last
        if time.monotonic() > deadline:
            raise AssertionError(f"waited {timeout_s} s for {what}; last seen: {last!r}")
        await asyncio.sleep(0.05)


def run(homeassistant, test: Callable[[HomeAssistant], Awaitable[None]]) -> None:
    async def connected() -> None:
        async with await HomeAssistant.connect(homeassistant.url, homeassistant.token) as ha:
            await test(ha)

    asyncio.run(connected())


def test_connects_with_the_token_and_refuses_a_wrong_one(homeassistant):
    async def both() -> None:
        async with await HomeAssistant.connect(homeassistant.url, homeassistant.token) as ha:
            assert ha.version == "2025.4.4"
            states = await ha.states()
            assert {HOUSE.climate, HOUSE.heater, HOUSE.heater_power, HOUSE.relay} <= set(states)
        with pytest.raises(HomeAssistantAuthError, match="refused the access token"):
            await HomeAssistant.connect(homeassistant.url, "not-a-token")

    asyncio.run(both())


def test_nothing_listening_is_unavailable_at_once():
    async def nowhere() -> None:
        with pytest.raises(HomeAssistantUnavailable, match="not reachable"):
            await HomeAssistant.connect("http://127.0.0.1:9", "token", timeout_s=2)

    asyncio.run(nowhere())


def test_a_state_set_over_rest_reads_back_over_the_websocket_with_its_unit(homeassistant):
    async def test(ha: HomeAssistant) -> None:
        attributes = {"unit_of_measurement": "°F", "device_class": "temperature"}
        await ha.set_state("sensor.h1_attic_temperature", "68.5", attributes)
        state = (await ha.states())["sensor.h1_attic_temperature"]
        assert state.state == "68.5"
        assert state.attributes["unit_of_measurement"] == "°F"
        assert state.last_updated.tzinfo is not None
        assert abs(state.last_updated - datetime.now(UTC)) < timedelta(minutes=1)
        assert await ha.state("sensor.h1_attic_temperature") == state
        assert await ha.state("sensor.nothing_here") is None

    run(homeassistant, test)


def test_watch_sees_the_state_now_then_a_change(homeassistant):
    async def test(ha: HomeAssistant) -> None:
        await ha.set_state(HOUSE.outdoor, "-3.0", {"unit_of_measurement": "°C"})
        changes = ha.watch([HOUSE.outdoor])
        first = await asyncio.wait_for(anext(changes), 10)
        assert (first.entity_id, first.state) == (HOUSE.outdoor, "-3.0")
        await ha.set_state(HOUSE.outdoor, "-4.5", {"unit_of_measurement": "°C", "humidity": 90})
        second = await asyncio.wait_for(anext(changes), 10)
        assert second.state == "-4.5"
        assert second.attributes == {"unit_of_measurement": "°C", "humidity": 90}
        assert second.last_updated > first.last_updated
        await changes.aclose()

    run(homeassistant, test)


def test_the_generic_thermostat_switches_the_heater_by_its_sensor(homeassistant):
    async def heater(ha: HomeAssistant) -> str:
        state = await ha.state(HOUSE.heater)
        assert state is not None
        return state.state

    async def test(ha: HomeAssistant) -> None:
        await ha.set_state(HOUSE.indoor, "18.0", {"unit_of_measurement": "°C"})
        await ha.call_service(
            "climate", "set_temperature", {"temperature": 21.0}, target={"entity_id": HOUSE.climate}
        )

        async def heating() -> bool:
            return await heater(ha) == "on"

        await eventually(heating, 10, "the heater on below the target")
        climate = await ha.state(HOUSE.climate)
        assert climate is not None and climate.attributes["temperature"] == 21.0
        assert climate.attributes["current_temperature"] == 18.0
        await ha.set_state(HOUSE.indoor, "21.5", {"unit_of_measurement": "°C"})

        async def idle() -> bool:
            return await heater(ha) == "off"

        await eventually(idle, 10, "the heater off above the target")

    run(homeassistant, test)


def test_a_power_a_switch_and_a_forecast(homeassistant):
    async def test(ha: HomeAssistant) -> None:
        await ha.call_service(
            "input_number", "set_value", {"value": 1250}, target={"entity_id": HOUSE.heater_power}
        )
        power = await ha.state(HOUSE.heater_power)
        assert power is not None and float(power.state) == 1250.0
        assert power.attributes["unit_of_measurement"] == "W"
        assert power.attributes["max"] == HOUSE.q_max_w

        for service, expected in (("turn_on", "on"), ("turn_off", "off")):
            await ha.call_service("switch", service, target={"entity_id": HOUSE.relay})

            async def switched(expected: str = expected) -> EntityState | None:
                state = await ha.state(HOUSE.relay)
                return state if state is not None and state.state == expected else None

            await eventually(switched, 10, f"{HOUSE.relay} {expected}")

        start = datetime(2026, 1, 10, 12, tzinfo=UTC)
        hours = [
            {"datetime": (start + timedelta(hours=k)).isoformat(), "temperature": -5.0 + k}
            for k in range(3)
        ]
        await ha.set_state(HOUSE.outdoor, "-5.0", {"unit_of_measurement": "°C", "forecast": hours})

        async def forecast() -> list[dict[str, object]]:
            return await ha.forecast(HOUSE.weather)

        found = await eventually(forecast, 10, "the hourly forecast")
        assert [f["temperature"] for f in found] == [-5.0, -4.0, -3.0]
        assert [datetime.fromisoformat(str(f["datetime"])) for f in found] == [
            start + timedelta(hours=k) for k in range(3)
        ]

    run(homeassistant, test)


def test_a_restart_fails_what_is_pending_and_a_new_connection_works(homeassistant):
    async def test() -> None:
        ha = await HomeAssistant.connect(homeassistant.url, homeassistant.token)
        changes = ha.watch([HOUSE.heater])
        await asyncio.wait_for(anext(changes), 10)
        pending = asyncio.ensure_future(anext(changes))
        await asyncio.to_thread(homeassistant.stop)
        with pytest.raises(HomeAssistantUnavailable):
            await asyncio.wait_for(pending, 10)
        with pytest.raises(HomeAssistantUnavailable):
            await ha.states()
        with pytest.raises(HomeAssistantUnavailable):
            await ha.set_state(HOUSE.indoor, "20.0", {})
        assert not ha.connected
        await ha.close()
        with pytest.raises(HomeAssistantUnavailable, match="not reachable"):
            await HomeAssistant.connect(homeassistant.url, homeassistant.token, timeout_s=2)

        await asyncio.to_thread(homeassistant.start)
        async with await HomeAssistant.connect(homeassistant.url, homeassistant.token) as again:
            assert HOUSE.climate in await again.states()

    asyncio.run(test())


def test_a_killed_home_assistant_fails_what_is_pending_at_once(homeassistant):
    async def test() -> None:
        ha = await HomeAssistant.connect(homeassistant.url, homeassistant.token)
        changes = ha.watch([HOUSE.heater])
        await asyncio.wait_for(anext(changes), 10)
        pending = asyncio.ensure_future(anext(changes))
        await asyncio.to_thread(homeassistant.kill)
        with pytest.raises(HomeAssistantUnavailable):
            await asyncio.wait_for(pending, 10)
        with pytest.raises(HomeAssistantUnavailable):
            await ha.call_service("input_boolean", "turn_on", target={"entity_id": HOUSE.heater})
        await ha.close()
        await asyncio.to_thread(homeassistant.start)

    asyncio.run(test())
