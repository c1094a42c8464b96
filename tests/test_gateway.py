"""The gateway's fail-safe and its refusals, with real Zenoh peers on loopback."""

import json
import queue

import pytest
import zenoh

from service.bus.commands import RefusedCommandError, check_command
from service.bus.signing import house_key
from service.bus.zenoh_bus import make_config
from service.demo import free_port
from service.gateway import Gateway
from tests.support.commands import KEY, START, Recorder, command, wait_queued, wait_refused
from tests.support.zenoh_sessions import wait_for_subscribers


def test_stale_commands_are_never_applied_and_silence_brings_the_local_thermostat():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        zenoh.open(make_config("peer", listen=[endpoint])) as service,
        zenoh.open(make_config("peer", connect=[endpoint])) as device,
    ):
        driver = Recorder()
        gateway = Gateway(device, "h1", driver, key=KEY, wait_s=0.5)
        beats: queue.Queue = queue.Queue()
        service.declare_subscriber(
            "heatmpc/h1/gateway", lambda s: beats.put(json.loads(s.payload.to_bytes()))
        )
        wait_for_subscribers(service, "heatmpc/h1/command")
        wait_for_subscribers(device, "heatmpc/h1/gateway")
        slot = START
        # A command for this slot: applied.
        service.put("heatmpc/h1/command", command(slot, 1500.0))
        wait_queued(gateway)
        gateway.serve_slot(slot, 19.0)
        # A late command for the slot before: stale, never applied; one silent slot holds.
        service.put("heatmpc/h1/command", command(slot, 3000.0))
        wait_queued(gateway)
        gateway.serve_slot(slot + 900, 19.0)
        # A second silent slot: the local thermostat at the lower limit (16 °C at night).
        gateway.serve_slot(slot + 1800, 15.0)
        gateway.serve_slot(slot + 2700, 18.0)
        # Commands come back: the gateway follows them again.
        service.put("heatmpc/h1/command", command(slot + 3600, 700.0))
        wait_queued(gateway)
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
        gateway = Gateway(device, "h1", driver, key=KEY, wait_s=0.1)
        gateway._last_t_in_c = 12.0  # the last reading before the sensors went quiet
        gateway.run(stop_after_idle_s=1.0, watchdog_s=0.3)
    assert driver.applied, "the watchdog never acted"
    assert {source for _, _, source in driver.applied} == {"fallback"}
    assert driver.applied[0][1] == 3220.0  # 12 °C is below any lower limit: heat
    assert gateway.state.fallback_slots == len(driver.applied)


def forged(slot_s):
    """What another session on the bus could publish for ``slot_s``, by the reason refused."""
    return {
        "unsigned": [command(slot_s, 1500.0, key=None)],
        "wrong signature": [
            command(slot_s, 1500.0, key=house_key(b"a guess at the secret", "h1")),
            command(slot_s, 1500.0, key=house_key(b"x" * 32, "h2")),
        ],
        "power out of range": [
            command(slot_s, 1e9),
            command(slot_s, -5000.0),
            command(slot_s, 3220.5),
            command(slot_s, None),
        ],
        "setpoint out of range": [
            command(slot_s, None, mode="manual", setpoint_c=90.0),
            command(slot_s, None, mode="manual", setpoint_c=-3.0),
        ],
        "non-finite number": [
            command(slot_s, float("nan")),
            command(slot_s, float("inf")),
            command(slot_s, -float("inf")),
            command(slot_s, 1500.0).replace("1500.0", "1e400"),
        ],
    }


def test_commands_are_checked_for_origin_house_and_range():
    assert check_command(command(START, 1500.0).encode(), "h1", KEY, 3220.0).q_heat_w == 1500.0
    manual = command(START, None, mode="manual", setpoint_c=28.0)
    assert check_command(manual.encode(), "h1", KEY, 3220.0).setpoint_c == 28.0
    cases = [
        *((payload, why) for why, payloads in forged(START).items() for payload in payloads),
        (command(START, 1500.0, house="h2", key=KEY), "another house"),
        (command(START, 1500.0, mode="shadow"), "not a command"),
        ("[1, 2]", "not a JSON object"),
        ("{" * 100_000, "malformed"),
        (command(START, 1500.0).replace("1500.0", "1400.0"), "wrong signature"),
    ]
    for payload, why in cases:
        with pytest.raises(RefusedCommandError, match=why):
            check_command(payload.encode(), "h1", KEY, 3220.0)


def test_forged_unsigned_out_of_range_and_non_finite_commands_over_zenoh_change_nothing():
    """Another session on the bus publishes what an attacker would: none of it is applied."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        zenoh.open(make_config("peer", listen=[endpoint])) as service,
        zenoh.open(make_config("peer", connect=[endpoint])) as device,
        zenoh.open(make_config("peer", connect=[endpoint])) as attacker,
    ):
        driver = Recorder()
        gateway = Gateway(device, "h1", driver, key=KEY, wait_s=0.5)
        beats: queue.Queue = queue.Queue()
        service.declare_subscriber(
            "heatmpc/h1/gateway", lambda s: beats.put(json.loads(s.payload.to_bytes()))
        )
        for session in (service, attacker):
            wait_for_subscribers(session, "heatmpc/h1/command")
        wait_for_subscribers(device, "heatmpc/h1/gateway")
        service.put("heatmpc/h1/command", command(START, 700.0))  # the service's own
        wait_queued(gateway)
        gateway.serve_slot(START, 19.0)
        per_slot = sum(len(payloads) for payloads in forged(START).values())
        for k, slot in enumerate((START + 900, START + 1800, START + 2700), 1):
            for payloads in forged(slot).values():  # nothing but forgeries
                for payload in payloads:
                    attacker.put("heatmpc/h1/command", payload)
            wait_refused(gateway, k * per_slot)
            gateway.serve_slot(slot, 15.0)
    assert driver.applied == [
        (START, 700.0, "command"),
        (START + 900, 700.0, "hold"),  # as without a command: the fail-safe
        (START + 1800, 3220.0, "fallback"),  # 15 °C, below the night band's 16 + 1 − 0.25
        (START + 2700, 3220.0, "fallback"),
    ]
    assert gateway.state.applied == 1
    heard = [beats.get(timeout=2) for _ in range(4)]
    assert heard[0]["commands_refused"] == {}
    assert heard[-1]["commands_refused"] == {
        why: 3 * len(payloads) for why, payloads in forged(START).items()
    }
    assert heard[-1]["last_refusal"]
