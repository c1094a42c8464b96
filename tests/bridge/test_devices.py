"""What a command becomes on a climate, number or switch device, slot after slot."""

import json

import pytest

from service.bridge.config import DeviceRules
from service.bridge.devices import SLOT_S, Device
from service.bus.commands import RefusedCommandError, check_command
from service.core.local_control import DutyCycle
from service.schemas.bus import CommandMessage
from tests.support.commands import KEY, START, command


def checked(text: str, q_max_w: float = 3000.0, setpoints=(5.0, 28.0)) -> CommandMessage:
    return check_command(text.encode(), "h1", KEY, q_max_w, setpoints)


def test_a_duty_cycle_keeps_the_energy_of_its_commands_over_slots():
    duty = DutyCycle(900.0, min_on_s=120.0, min_off_s=180.0)
    carry, on_total, asked = 0.0, 0.0, 0.0
    powers = [100.0, 250.0, 2950.0, 2900.0, 0.0, 400.0, 1500.0, 30.0, 3000.0, 2990.0] * 10
    for power in powers:
        on_s, carry = duty.on_s(power, 3000.0, carry)
        assert on_s == 0.0 or on_s >= 120.0
        assert on_s == 900.0 or 900.0 - on_s >= 180.0
        on_total += on_s
        asked += power / 3000.0 * 900.0
        assert abs(carry) <= 900.0
    # What rounding held back is carried, never lost: within one slot of the commands'.
    assert abs(on_total - asked) <= 900.0
    assert abs(on_total + carry - asked) < 1e-6


def test_a_duty_cycle_that_cannot_fit_a_slot_is_refused():
    with pytest.raises(ValueError, match="fit in a slot"):
        DutyCycle(900.0, min_on_s=600.0, min_off_s=400.0)


def test_a_number_device_takes_the_power_and_holds_it_one_slot_then_restores():
    device = Device(DeviceRules(kind="number", q_max_w=3000.0))
    first = device.action(checked(command(START, 1200.0)), 20.0)
    assert (first.source, first.power_w, first.heat_w) == ("command", 1200.0, 1200.0)
    held = device.action(None, 20.0)
    assert (held.source, held.power_w) == ("hold", 1200.0)
    safe = device.action(None, 20.0)
    assert safe.source == "fail-safe" and safe.restore
    back = device.action(checked(command(START + 3 * 900, 600.0)), 20.0)
    assert (back.source, back.power_w) == ("command", 600.0)
    assert not device.failed_safe


def test_a_switch_device_gets_the_power_as_seconds_on():
    device = Device(DeviceRules(kind="switch", q_max_w=2000.0, min_on_s=60, min_off_s=60))
    action = device.action(checked(command(START, 1000.0)), 20.0)
    assert action.on_s == pytest.approx(450.0)
    assert action.heat_w == pytest.approx(1000.0)
    tiny = device.action(checked(command(START + 900, 20.0)), 20.0)
    assert tiny.on_s == 0.0  # 9 s would break the relay's minimum on-time: carried instead


def test_a_switch_on_its_thermostat_when_commands_are_gone():
    rules = DeviceRules(kind="switch", fail_safe="thermostat", fail_safe_setpoint_c=20.0)
    device = Device(rules)
    device.action(checked(command(START, 0.0)), 18.0)
    device.action(None, 18.0)  # held
    cold = device.action(None, 18.0)
    assert (cold.source, cold.on_s) == ("fail-safe", SLOT_S)
    warm = device.action(None, 21.0)
    assert (warm.source, warm.on_s) == ("fail-safe", 0.0)


def test_a_climate_device_takes_setpoints_only():
    device = Device(DeviceRules(kind="climate"))
    action = device.action(device.accept(checked(command(START, None, setpoint_c=21.2))), 20.0)
    # Up to the valve's step, never down below the comfort planned for.
    assert (action.source, action.setpoint_c, action.heat_w) == ("setpoint", 21.5, None)
    exact = device.action(device.accept(checked(command(START, None, setpoint_c=21.0))), 20.0)
    assert exact.setpoint_c == 21.0
    with pytest.raises(RefusedCommandError, match="not for this device"):
        device.accept(checked(command(START, 800.0)))
    manual = device.action(checked(command(START + 900, None, mode="manual", setpoint_c=19.0)), 20)
    fine = Device(DeviceRules(kind="climate", setpoint_step_c=0.1, setpoint_max_c=24.95))
    assert fine.action(checked(command(START, None, setpoint_c=24.93)), 20.0).setpoint_c == 24.9
    assert (manual.source, manual.setpoint_c) == ("manual", 19.0)


def test_a_power_device_refuses_setpoints():
    with pytest.raises(RefusedCommandError, match="not for this device"):
        Device(DeviceRules(kind="number")).accept(checked(command(START, None, setpoint_c=21.0)))


def test_a_device_narrower_than_the_gateway_refuses_a_setpoint_beyond_its_range():
    text = command(START, None, setpoint_c=26.0)
    assert checked(text).setpoint_c == 26.0  # within 5–28 °C
    with pytest.raises(RefusedCommandError, match="setpoint out of range"):
        checked(text, setpoints=(7.0, 25.0))


def test_a_command_altered_after_signing_is_refused():
    document = json.loads(command(START, 500.0))
    document["q_heat_w"] = 2900.0
    with pytest.raises(RefusedCommandError, match="wrong signature"):
        checked(json.dumps(document))


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"setpoint_min_c": 22.0, "setpoint_max_c": 20.0}, "below setpoint_max_c"),
        ({"min_on_s": 500, "min_off_s": 500}, "fit in a 15-min slot"),
        ({"q_max_w": 0}, "greater than 0"),
    ],
)
def test_device_limits_that_cannot_hold_are_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        DeviceRules(kind="switch", **fields)


def test_a_climate_device_has_no_thermostat_fail_safe():
    with pytest.raises(ValueError, match="thermostat of its own"):
        DeviceRules(kind="climate", fail_safe="thermostat")
