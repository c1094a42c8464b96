"""End to end: service, gateway and simulated house as real processes on loopback.

Both run on the default weather, the Oslo typical year shipped with the package.
"""

import json

import pytest

pytestmark = pytest.mark.slow


def test_two_days_of_the_demo_command_every_slot_once_and_log_no_error(heatmpc, tmp_path):
    done = heatmpc(
        "demo",
        "--days",
        "2",
        "--json",
        "--workdir",
        str(tmp_path),
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (line,) = done.stdout.strip().splitlines()  # --json: the JSON line only
    kpis = json.loads(line)
    assert kpis["start"].startswith("2025-01-14T23:00")  # mid-January by default, Oslo time
    assert kpis["energy_kwh"] > 5  # in the heating season the house heats
    assert kpis["figure"] == str(tmp_path / "demo.png")
    assert (tmp_path / "demo.png").stat().st_size > 20_000 and (tmp_path / "demo.svg").exists()
    assert kpis["slots"] == 192
    assert kpis["control_steps"] == 192  # one step per slot, none twice
    assert kpis["commands_applied"] == 192  # every slot's command reached the radiators
    assert kpis["gateway_fallback_slots"] == 0
    assert kpis["errors"] == 0
    assert kpis["discomfort_kh"] >= 0
    for log in ("service.log", "gateway.log", "house.log"):
        assert (tmp_path / log).exists()


def test_the_compose_topology_as_processes_a_router_and_its_clients(router_demo):
    done, workdir = router_demo  # heatmpc demo --days 1 --router --start 2025-11-01 --json
    assert done.returncode == 0, done.stderr[-2000:]
    kpis = json.loads(done.stdout.strip().splitlines()[-1])
    assert kpis["start"].startswith("2025-10-31T23:00")
    assert kpis["control_steps"] == kpis["commands_applied"] == 96
    assert kpis["errors"] == 0
    assert (workdir / "router.log").exists()


def test_two_days_through_home_assistant_every_slot_applied_through_its_entity(heatmpc, tmp_path):
    """Home Assistant's own generic_thermostat heats the house to the plan's setpoints (the
    power input is tested in tests/bridge/test_ha.py)."""
    from tests.support.homeassistant import ha_python

    device = "climate"
    ha_python()  # installed, or skipped (failed in CI)
    done = heatmpc(
        *("demo", "--via", "ha", "--device", device, "--days", "2", "--json"),
        *("--workdir", str(tmp_path)),
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (line,) = done.stdout.strip().splitlines()
    kpis = json.loads(line)
    assert (kpis["via"], kpis["device"]) == ("ha", device)
    assert kpis["slots"] == kpis["control_steps"] == 192
    # Every slot's command went through Home Assistant's entity, none around it.
    assert kpis["commands_applied"] == 192
    assert kpis["energy_kwh"] > 5
    assert kpis["errors"] == 0
    stats = json.loads((tmp_path / "house_stats.json").read_text())
    assert stats["sources"] == {"setpoint" if device == "climate" else "command": 192}
    assert "handed the device back" in (tmp_path / "bridge.log").read_text()


def test_two_days_on_an_mqtt_broker_every_slot_applied_through_the_valves_topic(heatmpc, tmp_path):
    from tests.support.mosquitto import require_mosquitto

    require_mosquitto()  # installed, or skipped (failed in CI)
    done = heatmpc(
        *("demo", "--via", "mqtt", "--days", "2", "--json", "--workdir", str(tmp_path)),
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (line,) = done.stdout.strip().splitlines()
    kpis = json.loads(line)
    assert kpis["via"] == "mqtt"
    assert kpis["slots"] == kpis["control_steps"] == 192
    assert kpis["commands_applied"] == 192  # every slot's setpoint reached the valve's topic
    assert kpis["energy_kwh"] > 5
    assert kpis["errors"] == 0
    stats = json.loads((tmp_path / "house_stats.json").read_text())
    assert stats["sources"] == {"setpoint": 192}
    assert "handed the device back" in (tmp_path / "bridge.log").read_text()
