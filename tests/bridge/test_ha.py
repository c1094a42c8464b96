"""``heatmpc ha`` between a real ``heatmpc serve`` and a real Home Assistant, on the README's file.

One Home Assistant (the house ``home``: a ``generic_thermostat`` on a heater switch, an
``input_number`` in W, a relay, a weather entity) and one service for the module; each test
runs the bridge as a process on the README's configuration (only the two URLs are this
test's, and a clock entity gives the slots) and plays the house itself: it writes the
sensors, then the slot, and waits until the bridge says it served it.
"""

import math
import os
import re
import signal
import subprocess
import tomllib

import httpx
import pytest

from service.bridge.ha_instance import HouseEntities
from service.bus.signing import house_key
from service.core.readings import MISSING
from service.io.timeseries import parse_time
from service.schemas.common import from_s
from tests.docs.test_readme import section
from tests.support.cli import heatmpc_executable
from tests.support.homeassistant import started_instance
from tests.support.services import COMMAND_SECRET, SERVE_TOKEN, Service
from tests.support.waiting import wait_for

pytestmark = pytest.mark.slow  # Home Assistant and the service as processes

HOME = HouseEntities("home", q_max_w=3000.0)
START_S = 1764547200  # 2025-12-01T00:00Z


def readme_files() -> list[dict]:
    """The README's bridge file, then each of its other ``[device]`` blocks in it instead."""
    blocks = re.findall(r"```toml\n(.*?)```", section("With Home Assistant"), re.S)
    first = tomllib.loads(blocks[0])
    return [first] + [{**first, **tomllib.loads(block)} for block in blocks[1:]]


def toml(document: dict) -> str:
    lines = []
    for table, values in document.items():
        lines.append(f"[{table}]")
        for key, value in values.items():
            text = str(value).lower() if isinstance(value, bool) else repr(value)
            lines.append(f"{key} = {text}".replace("'", '"'))
    return "\n".join(lines) + "\n"


class Rig:
    """Home Assistant, the service, and the house played by the test: slots one by one."""

    def __init__(self, ha, service, client, tmp_path):
        self.ha, self.service, self.client, self.tmp_path = ha, service, client, tmp_path
        self.rest = httpx.Client(
            base_url=ha.url, headers={"Authorization": f"Bearer {ha.token}"}, timeout=10
        )
        self.slot_s = START_S
        self.bridges: list[subprocess.Popen] = []
        self.running: list[subprocess.Popen] = []

    def set(self, entity: str, state, **attributes) -> None:
        self.rest.post(
            f"/api/states/{entity}", json={"state": str(state), "attributes": attributes}
        ).raise_for_status()

    def state(self, entity: str) -> dict:
        answer = self.rest.get(f"/api/states/{entity}")
        answer.raise_for_status()
        return answer.json()

    def bridge(self, document: dict, *, key: bytes | None = None) -> subprocess.Popen:
        """``heatmpc ha`` on ``document`` (the README's file), this rig's URLs and clock."""
        key_file = self.tmp_path / f"bridge-{len(self.bridges)}.key"
        key_file.write_text((key or house_key(COMMAND_SECRET.encode(), "home")).hex())
        document = {
            **document,
            "service": {**document["service"], "url": self.service.url, "key_file": str(key_file)},
            "home_assistant": {**document["home_assistant"], "url": self.ha.url},
            "simulation": {"clock_entity": HOME.clock},
        }
        path = self.tmp_path / f"bridge-{len(self.bridges)}.toml"
        path.write_text(toml(document))
        log = open(self.tmp_path / f"bridge-{len(self.bridges)}.log", "ab")  # noqa: SIM115
        env = {**os.environ, "HA_TOKEN": self.ha.token, "HEATMPC_API_TOKEN": SERVE_TOKEN}
        process = subprocess.Popen(
            [heatmpc_executable(), "ha", "--config", str(path)], stdout=log, stderr=log, env=env
        )
        self.bridges.append(process)
        self.running.append(process)
        return process

    def stop(self, process: subprocess.Popen) -> None:
        process.send_signal(signal.SIGTERM)
        assert process.wait(30) == 0
        self.running.remove(process)

    def slot(self, t_in=20.0, unit="°C", t_out=-5.0, *, timeout_s=60.0) -> dict:
        """The house's readings of the next slot, then its time: what the bridge served."""
        at = from_s(self.slot_s).isoformat()
        forecast = [
            {"datetime": from_s(self.slot_s + h * 3600).isoformat(), "temperature": t_out - 1}
            for h in range(48)
        ]
        if t_in == "unavailable":
            self.set(HOME.indoor, "unavailable")
        else:
            self.set(HOME.indoor, t_in, unit_of_measurement=unit, device_class="temperature")
        self.set(HOME.outdoor, t_out, unit_of_measurement="°C", forecast=forecast)
        self.set(HOME.clock, at)
        self.slot_s += 900

        def served():
            for process in self.running:
                assert process.poll() is None, "a bridge stopped"
            state = self.state(HOME.bridge) if self._has(HOME.bridge) else None
            return state if state and state["attributes"].get("slot") == at else None

        return wait_for(served, timeout_s, what=f"the bridge to serve {at}")

    def _has(self, entity: str) -> bool:
        return self.rest.get(f"/api/states/{entity}").status_code == 200

    def command(self) -> dict:
        return self.client.get("/api/v1/houses/home/command").json()

    def samples(self) -> dict[int, dict]:
        rows = self.client.get("/api/v1/houses/home/samples").json()
        return {parse_time(r["time"]): r for r in rows}


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("bridge")
    with started_instance(tmp_path / "homeassistant", (HOME,)) as ha:
        service = Service(
            tmp_path,
            f"sqlite:///{tmp_path / 'heatmpc.db'}",
            env={"HEATMPC_COMMAND_SECRET": COMMAND_SECRET},
        )
        client = service.start()
        created = {"id": "home", "mode": "mpc", "q_max_w": 3000.0, "command": "setpoint"}
        client.post("/api/v1/houses", json=created).raise_for_status()
        rig = Rig(ha, service, client, tmp_path)
        try:
            yield rig
        finally:
            for process in rig.bridges:
                if process.poll() is None:
                    process.kill()
            client.close()
            service.stop()


def on_step(setpoint_c: float) -> float:
    """The plan's setpoint as a device of the README's file takes it: up to 0.5 K."""
    return math.ceil(setpoint_c * 2) / 2


def set_command(rig: Rig, command: str) -> None:
    rig.client.patch("/api/v1/houses/home", json={"command": command}).raise_for_status()


def test_the_readme_bridge_sets_every_slots_setpoint_on_the_climate_entity(rig):
    set_command(rig, "setpoint")
    climate, *_ = readme_files()
    process = rig.bridge(climate)
    served = [rig.slot(t_in) for t_in in (19.0, 19.5, 17.0, 22.5)]
    assert [s["state"] for s in served] == ["setpoint"] * 4
    setpoint = on_step(rig.command()["setpoint_c"])
    assert rig.state(HOME.climate)["attributes"]["temperature"] == setpoint
    # The house's own thermostat heats to that setpoint: 22.5 °C is above any of the plan's.
    assert rig.state(HOME.heater)["state"] == "off"
    assert rig.state("sensor.heatmpc_home_mode")["state"] == "mpc"
    assert float(rig.state("sensor.heatmpc_home_setpoint")["state"]) == setpoint
    assert rig.state("sensor.heatmpc_home_energy_today")["attributes"]["unit_of_measurement"]
    rig.stop(process)
    # Handed back: the user's own setpoint, as it was before heatmpc took over.
    assert rig.state(HOME.climate)["attributes"]["temperature"] == HOME.target_temp_c


def test_an_unavailable_sensor_is_no_reading_and_a_sensor_in_fahrenheit_is_converted(rig):
    set_command(rig, "setpoint")
    process = rig.bridge(readme_files()[0])
    first = rig.slot_s
    rig.slot("unavailable")
    rig.slot(68.0, unit="°F")
    rig.slot(20.0)
    samples = rig.samples()
    assert samples[first]["t_in_c"] is None
    assert samples[first + 900]["t_in_c"] == pytest.approx(20.0)
    steps = {parse_time(s["slot"]): s for s in rig.client.get("/api/v1/houses/home/steps").json()}
    assert steps[first]["reading"] == MISSING
    rig.stop(process)


def test_home_assistant_restarted_mid_run_the_bridge_reconnects_and_nothing_is_lost(rig):
    set_command(rig, "setpoint")
    process = rig.bridge(readme_files()[0])
    first = rig.slot_s
    rig.slot(20.0)
    rig.ha.restart()
    # The clock entity came back without a state: the next slot's is new to the bridge.
    after = rig.slot(20.2, timeout_s=120)
    assert after["state"] == "setpoint"
    rig.slot(20.1)
    samples = rig.samples()
    assert all(first + k * 900 in samples for k in range(3))
    setpoint = on_step(rig.command()["setpoint_c"])
    assert rig.state(HOME.climate)["attributes"]["temperature"] == setpoint
    rig.stop(process)


def test_the_power_input_of_the_readme_gets_each_slots_power(rig):
    set_command(rig, "power")
    _, number, _ = readme_files()
    process = rig.bridge(number)
    for t_in in (18.0, 18.5):
        assert rig.slot(t_in)["state"] == "command"
        power = float(rig.state(HOME.heater_power)["state"])
        assert power == pytest.approx(rig.command()["q_heat_w"], abs=0.5)
    rig.stop(process)


def test_the_relay_of_the_readme_is_on_from_the_slots_start_for_its_duty(rig):
    set_command(rig, "power")
    *_, relay = readme_files()
    process = rig.bridge(relay)
    for t_in in (14.0, 14.2):  # far below the band: the plan heats
        assert rig.slot(t_in)["state"] == "command"
        power = rig.command()["q_heat_w"]
        # On from the slot's start for the duty's seconds: the heat the bridge reports.
        heat = float(rig.state("sensor.heatmpc_home_power")["state"])
        assert heat == pytest.approx(power, abs=3000 * 60 / 900)  # within a rounding
        assert rig.state(HOME.relay)["state"] == ("on" if heat > 0 else "off")
    rig.stop(process)
    assert rig.state(HOME.relay)["state"] == "off"  # handed back: off, as it was


def test_a_command_signed_with_another_key_is_refused_and_the_user_keeps_the_device(rig):
    set_command(rig, "setpoint")
    process = rig.bridge(readme_files()[0], key=house_key(b"another service", "home"))
    served = [rig.slot(20.0), rig.slot(20.0)]
    assert [s["state"] for s in served] == ["fail-safe", "fail-safe"]
    assert served[-1]["attributes"]["commands_refused"] == {"wrong signature": 2}
    assert rig.state(HOME.climate)["attributes"]["temperature"] == HOME.target_temp_c
    rig.stop(process)
