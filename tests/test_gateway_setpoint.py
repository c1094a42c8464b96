"""The gateway of a device that takes setpoints: it follows the MPC's, over real Zenoh peers."""

import json
import queue

import zenoh

from service.bus.zenoh_bus import make_config
from service.core.local_control import setpoint_follower
from service.demo import free_port
from service.gateway import Gateway
from tests.support.commands import KEY, START, Recorder, command, wait_queued, wait_refused
from tests.support.zenoh_sessions import wait_for_subscribers


def test_the_gateway_follows_setpoint_commands_with_its_thermostat():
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
        readings = [19.0, 19.6, 20.3, 20.9]
        setpoints = [20.0, 20.5, 20.5, 20.2]
        for k, (t_in, target) in enumerate(zip(readings, setpoints, strict=True)):
            service.put("heatmpc/h1/command", command(START + 900 * k, None, setpoint_c=target))
            wait_queued(gateway)
            gateway.serve_slot(START + 900 * k, t_in)
        # Out of the 5-28 °C limits: refused, never clamped; the slot holds the last power.
        service.put("heatmpc/h1/command", command(START + 3600, None, setpoint_c=29.0))
        wait_refused(gateway, 1)
        gateway.serve_slot(START + 3600, 20.0)

    follower, integral, expected = setpoint_follower(3220.0), 0.0, []
    for t_in, target in zip(readings, setpoints, strict=True):
        power, integral = follower.step(integral, t_in, target, 0.25)
        expected.append(power)
    applied = [(slot - START, round(power, 6), source) for slot, power, source in driver.applied]
    assert applied[:4] == [(900 * k, round(p, 6), "setpoint") for k, p in enumerate(expected)]
    assert expected[0] > expected[1] > 0.0  # colder below its setpoint: more power
    assert expected[3] == 0.0  # above it: none
    assert applied[4] == (3600, 0.0, "hold")
    assert gateway.state.applied == 4
    assert gateway.state.refused == {"setpoint out of range": 1}
    heartbeats = [beats.get(timeout=2) for _ in range(5)]
    assert [b["source"] for b in heartbeats] == ["setpoint"] * 4 + ["hold"]
    assert [b["setpoint_c"] for b in heartbeats[:4]] == setpoints
    assert heartbeats[4]["commands_refused"] == {"setpoint out of range": 1}


def test_a_power_command_after_setpoints_restarts_the_thermostats_integral():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        zenoh.open(make_config("peer", listen=[endpoint])) as service,
        zenoh.open(make_config("peer", connect=[endpoint])) as device,
    ):
        driver = Recorder()
        gateway = Gateway(device, "h1", driver, key=KEY, wait_s=0.5)
        wait_for_subscribers(service, "heatmpc/h1/command")
        service.put("heatmpc/h1/command", command(START, None, setpoint_c=21.0))
        wait_queued(gateway)
        gateway.serve_slot(START, 19.0)
        assert gateway.state.integral_kh > 0.0
        service.put("heatmpc/h1/command", command(START + 900, 800.0))
        wait_queued(gateway)
        gateway.serve_slot(START + 900, 19.0)
    assert [s for _, _, s in driver.applied] == ["setpoint", "command"]
    assert driver.applied[1][1] == 800.0
    assert gateway.state.integral_kh == 0.0
