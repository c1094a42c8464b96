"""The bridge's slot loop against a real ``heatmpc serve``: a 3R2C house behind a power input.

The house side here is a simulated house in memory (the core's 3R2C plant, its heater a
``number`` device); Home Assistant's own side is tested against a real Home Assistant in
``test_ha.py``.
"""

import asyncio
from typing import Any

import pytest

from service.bridge.config import DeviceRules
from service.bridge.devices import Action, Device
from service.bridge.link import ServiceLink
from service.bridge.loop import Bridge, Readings
from service.bus.signing import house_key
from service.sim.rc_plant import drifting_example_plant
from tests.support.services import COMMAND_SECRET, SERVE_TOKEN, Service

START_S = 1764547200  # 2025-12-01T00:00Z
Q_MAX_W = 3220.0


class PlantSide:
    """A simulated house: a 3R2C plant whose heater is the bridge's ``number`` device."""

    def __init__(self, start_s: int = START_S):
        self.plant = drifting_example_plant(start_s, days=3, drift_after_days=99)
        self.power_w = 500.0  # the user's own setting
        self.applied: list[tuple[str, float]] = []
        self.shown: dict[str, Any] = {}

    async def read(self) -> Readings:
        m = self.plant.measure()
        return Readings(m.t_in_c, m.t_out_c)

    async def forecast(self) -> list[dict[str, Any]] | None:
        return None

    async def capture(self) -> dict[str, Any]:
        return {"value": self.power_w}

    async def apply(self, action: Action, own: dict[str, Any]) -> None:
        self.power_w = own["value"] if action.restore else float(action.power_w or 0.0)
        self.applied.append((action.source, self.power_w))

    async def show(self, entities: dict[str, tuple[Any, dict[str, Any]]]) -> None:
        self.shown = entities

    def heat(self) -> None:
        """The slot goes by with the heater as it is set."""
        self.plant.apply(self.power_w)


def bridge_of(side: PlantSide, url: str, key: bytes, wait_s: float = 10.0) -> Bridge:
    link = ServiceLink(url, "h1", SERVE_TOKEN)
    return Bridge(
        side, link, Device(DeviceRules(kind="number", q_max_w=Q_MAX_W)), key=key, wait_s=wait_s
    )


@pytest.fixture
def service(tmp_path):
    service = Service(
        tmp_path,
        f"sqlite:///{tmp_path / 'heatmpc.db'}",
        env={"HEATMPC_COMMAND_SECRET": COMMAND_SECRET},
    )
    client = service.start()
    client.post(
        "/api/v1/houses", json={"id": "h1", "mode": "mpc", "q_max_w": Q_MAX_W}
    ).raise_for_status()
    yield service, client
    client.close()
    service.stop()


def serve(bridge: Bridge, side: PlantSide, slots: int) -> list[Action | None]:
    async def run() -> list[Action | None]:
        await bridge.take_over()
        actions = []
        for _ in range(slots):
            actions.append(await bridge.serve_slot(side.plant.time_s))
            side.heat()
        await bridge.link.close()
        return actions

    return asyncio.run(run())


@pytest.mark.slow  # a service as a process, its MPC built for the first step
def test_every_slot_is_the_services_command_and_every_sample_is_stored_with_its_heat(service):
    process, client = service
    side = PlantSide()
    bridge = bridge_of(side, process.url, house_key(COMMAND_SECRET.encode(), "h1"))
    actions = serve(bridge, side, 6)
    assert [a.source for a in actions] == ["command"] * 6
    steps = client.get("/api/v1/houses/h1/steps").json()
    assert [s["command_w"] for s in steps] == [a.power_w for a in actions]
    samples = client.get("/api/v1/houses/h1/samples").json()
    assert len(samples) == 6
    # Each slot's sample completed by the heat applied over it (the last one: next slot's).
    assert [s["q_heat_w"] for s in samples[:-1]] == [a.power_w for a in actions[:-1]]
    assert side.shown["bridge"][0] == "command"
    assert side.shown["mode"][0] == "mpc"
    assert side.shown["power"][0] == pytest.approx(actions[-1].power_w, abs=0.05)


@pytest.mark.slow
def test_without_the_service_the_device_holds_a_slot_then_gets_its_own_setting_back(service):
    process, client = service
    side = PlantSide()
    bridge = bridge_of(side, process.url, house_key(COMMAND_SECRET.encode(), "h1"), wait_s=1.0)
    client.close()

    restarted = []

    async def run() -> list[Action | None]:
        await bridge.take_over()
        actions = []
        for k in range(6):
            if k == 2:
                process.kill()
            if k == 5:
                restarted.append(process.start())
                bridge.wait_s = 30.0  # a fresh process builds its MPC first
            actions.append(await bridge.serve_slot(side.plant.time_s))
            side.heat()
        await bridge.link.close()
        return actions

    actions = asyncio.run(run())
    assert [a.source for a in actions] == [
        "command",
        "command",
        "hold",
        "fail-safe",
        "fail-safe",
        "command",
    ]
    assert actions[2].power_w == actions[1].power_w  # held
    assert side.applied[3] == ("fail-safe", 500.0)  # the user's own setting
    # Nothing measured was lost while the service was away: the samples were kept and sent.
    samples = restarted[0].get("/api/v1/houses/h1/samples").json()
    restarted[0].close()
    assert len(samples) == 6


@pytest.mark.slow
def test_a_bridge_with_another_key_applies_nothing(service):
    process, _ = service
    side = PlantSide()
    bridge = bridge_of(side, process.url, house_key(b"another service's secret", "h1"))
    actions = serve(bridge, side, 3)
    assert [a.source for a in actions] == ["fail-safe", "fail-safe", "fail-safe"]
    assert bridge.stats.refused == {"wrong signature": 3}
    assert side.power_w == 500.0


@pytest.mark.slow
def test_a_reading_the_service_refuses_loses_its_own_sample_only(service):
    process, client = service
    side = PlantSide()
    bridge = bridge_of(side, process.url, house_key(COMMAND_SECRET.encode(), "h1"), wait_s=2.0)
    real_read = side.read

    async def faulty() -> Readings:  # a sensor that reads 75 °C once
        readings = await real_read()
        if side.plant.k == 2:
            return Readings(75.0, readings.t_out_c)
        return readings

    side.read = faulty
    actions = serve(bridge, side, 4)
    assert [a.source for a in actions] == ["command", "command", "hold", "command"]
    times = [s["time"] for s in client.get("/api/v1/houses/h1/samples").json()]
    assert len(times) == 3  # slots 0, 1 and 3: the refused row alone is left out
