"""The gateway's fail-safe, with real Zenoh peers on loopback."""

import json
import queue
import time

import zenoh

from service.bus.zenoh_bus import make_config
from service.demo import free_port
from service.gateway import Gateway
from service.schemas import from_s

START = 1764540000  # 2025-11-30T22:00Z, 23:00 in Oslo: the night band


class Recorder:
    def __init__(self):
        self.applied: list[tuple[int, float, str]] = []

    def apply(self, slot_s, q_heat_w, source):
        self.applied.append((slot_s, q_heat_w, source))


def command(slot_s, q_heat_w):
    return json.dumps(
        {
            "house": "h1",
            "slot": from_s(slot_s).isoformat(),
            "valid_until": from_s(slot_s + 900).isoformat(),
            "mode": "mpc",
            "q_heat_w": q_heat_w,
            "setpoint_c": None,
            "status": "optimal",
            "parameter_version": 1,
        }
    )


def test_stale_commands_are_never_applied_and_silence_brings_the_local_thermostat():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        zenoh.open(make_config("peer", listen=[endpoint])) as service,
        zenoh.open(make_config("peer", connect=[endpoint])) as device,
    ):
        driver = Recorder()
        gateway = Gateway(device, "h1", driver, wait_s=0.5)
        beats: queue.Queue = queue.Queue()
        service.declare_subscriber(
            "heatmpc/h1/gateway", lambda s: beats.put(json.loads(s.payload.to_bytes()))
        )
        time.sleep(0.3)
        slot = START
        # A command for this slot: applied.
        service.put("heatmpc/h1/command", command(slot, 1500.0))
        time.sleep(0.2)
        gateway.serve_slot(slot, 19.0)
        # A late command for the slot before: stale, never applied; one silent slot holds.
        service.put("heatmpc/h1/command", command(slot, 3000.0))
        time.sleep(0.2)
        gateway.serve_slot(slot + 900, 19.0)
        # A second silent slot: the local thermostat at the lower limit (16 °C at night).
        gateway.serve_slot(slot + 1800, 15.0)
        gateway.serve_slot(slot + 2700, 18.0)
        # Commands come back: the gateway follows them again.
        service.put("heatmpc/h1/command", command(slot + 3600, 700.0))
        time.sleep(0.2)
        gateway.serve_slot(slot + 3600, 18.0)
    assert driver.applied == [
        (slot, 1500.0, "command"),
        (slot + 900, 1500.0, "hold"),
        (slot + 1800, 3220.0, "fallback"),  # 15 °C < 16 + 1 − 0.25
        (slot + 2700, 0.0, "fallback"),  # 18 °C > 16 + 1 + 0.25
        (slot + 3600, 700.0, "command"),
    ]
    sources = [beats.get(timeout=2)["source"] for _ in range(5)]
    assert sources == ["command", "hold", "fallback", "fallback", "command"]
    assert gateway.state.fallback_slots == 2


def test_with_no_reading_at_all_the_watchdog_brings_the_local_thermostat():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config("peer", listen=[endpoint])) as device:
        driver = Recorder()
        gateway = Gateway(device, "h1", driver, wait_s=0.1)
        gateway._last_t_in_c = 12.0  # the last reading before the sensors went quiet
        gateway.run(stop_after_idle_s=1.0, watchdog_s=0.3)
    assert driver.applied, "the watchdog never acted"
    assert {source for _, _, source in driver.applied} == {"fallback"}
    assert driver.applied[0][1] == 3220.0  # 12 °C is below any lower limit: heat
    assert gateway.state.fallback_slots == len(driver.applied)
