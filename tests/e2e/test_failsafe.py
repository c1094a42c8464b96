"""Processes killed mid-run, in the compose topology: the fail-safes take over and hand back.

A router, the service, the gateway and the simulated house run as separate
processes (Zenoh clients of the router). One of them is SIGKILLed mid-run
and started again; the house's timeline of who heated each slot shows what
happened.
"""

import json
import queue
import time

import pytest
import zenoh

from service.bus.zenoh_bus import make_config
from service.demo import HOUSE, START, Chain, prepare_house, wait_healthy
from service.io.timeseries import parse_time
from tests.support.paths import OSLO_EPW
from tests.support.waiting import wait_for
from tests.support.zenoh_sessions import wait_for_subscribers

pytestmark = pytest.mark.slow

SLOTS = 96


def steps_of(client) -> int:
    return len(client.get(f"/api/v1/houses/{HOUSE}/steps", params={"limit": 10000}).json())


def wait_for_steps(client, count: int, timeout_s: float = 120.0) -> int:
    """Until the service has stepped ``count`` slots of the house; how many it has."""
    return wait_for(
        lambda: n if (n := steps_of(client)) >= count else 0,
        timeout_s,
        what=f"{count} steps of {HOUSE}",
        interval_s=0.2,
    )


def wait_logged(chain: Chain, name: str, text: str, timeout_s: float = 120.0) -> None:
    wait_for(
        lambda: text in chain.log(name).read_text(),
        timeout_s,
        what=f"{text!r} in the log of the {name}",
        interval_s=0.2,
    )


@pytest.fixture
def chain(tmp_path):
    chain = Chain(tmp_path, router=True)
    try:
        chain.start_router()
        yield chain
    finally:
        chain.stop()


def run_house(chain: Chain, *, gateway_wait_s: float, slot_timeout_s: float):
    client = chain.start_service()
    prepare_house(client, HOUSE, OSLO_EPW, START)
    chain.start_gateway(HOUSE, "--wait-s", str(gateway_wait_s), "--idle-exit-s", "60")
    chain.start_house(
        HOUSE,
        OSLO_EPW,
        START,
        1,
        "--slot-timeout-s",
        str(slot_timeout_s),
        "--stats",
        str(chain.workdir / "house.json"),
    )
    return client


def timeline(chain: Chain) -> list[tuple[str, int]]:
    stats = json.loads((chain.workdir / "house.json").read_text())
    assert stats["slots"] == SLOTS
    return [(source, count) for source, count in stats["timeline"]]


def run_steps(chain: Chain, client) -> list[int]:
    """The slots the service stepped during the run (the history's last slot aside)."""
    start_s = parse_time(json.loads((chain.workdir / "house.json").read_text())["start"])
    steps = client.get(f"/api/v1/houses/{HOUSE}/steps", params={"limit": 10000}).json()
    return [parse_time(s["slot"]) for s in steps if parse_time(s["slot"]) >= start_s]


def errors_in(chain: Chain, name: str) -> list[str]:
    return [line for line in chain.log(name).read_text().splitlines() if " ERROR " in line]


def test_a_killed_gateway_leaves_the_radiators_thermostat_and_a_new_one_takes_over(chain):
    client = run_house(chain, gateway_wait_s=1.0, slot_timeout_s=2.0)
    wait_for_steps(client, 20)
    chain.kill("gateway")
    wait_for_steps(client, steps_of(client) + 3)  # a few slots without a gateway
    chain.start_gateway(HOUSE, "--wait-s", "1", "--idle-exit-s", "60")
    chain.wait_for(["house"], timeout_s=240)

    runs = timeline(chain)
    sources = [source for source, _ in runs]
    assert sources[0] == "command" and runs[0][1] >= 15
    assert "local" in sources  # the radiators' own thermostat while no gateway ran
    first_local = sources.index("local")
    assert set(sources[first_local:]) <= {"local", "hold", "command"}
    assert runs[-1][0] == "command" and runs[-1][1] >= 30  # the new gateway applies commands
    assert "fallback" not in sources  # the service never stopped: commands kept coming
    # The service stepped every slot once, gateway or not.
    slots = run_steps(chain, client)
    assert len(slots) == len(set(slots)) == SLOTS
    assert errors_in(chain, "service") == []


def test_a_killed_service_sends_the_gateway_to_its_fail_safe_and_back(chain):
    client = run_house(chain, gateway_wait_s=1.0, slot_timeout_s=10.0)
    wait_for_steps(client, 20)
    chain.kill("service")
    wait_logged(chain, "gateway", "local thermostat takes over")
    client = chain.start_service()  # the same database: it goes on from its stored steps
    chain.wait_for(["house"], timeout_s=240)

    runs = timeline(chain)
    sources = [source for source, _ in runs]
    assert sources[0] == "command"
    # One silent slot holds the last power, then the local thermostat takes over...
    hold = sources.index("hold")
    assert sources[hold + 1] == "fallback"
    # ...and commands take back control when the service is back, to the end.
    assert runs[-1][0] == "command" and runs[-1][1] >= 30
    assert "local" not in sources  # the gateway served every slot
    gateway_log = chain.log("gateway").read_text()
    assert "local thermostat takes over" in gateway_log
    assert "MPC control resumes" in gateway_log
    # Every commanded slot had its step, each once; the slots of the outage had none.
    slots = run_steps(chain, client)
    commanded = sum(count for source, count in runs if source == "command")
    assert len(slots) == len(set(slots))
    assert commanded <= len(slots) < SLOTS
    assert errors_in(chain, "service") == []


def test_after_a_router_restart_every_side_reconnects_and_the_loop_goes_on(chain):
    client = run_house(chain, gateway_wait_s=1.0, slot_timeout_s=2.0)
    wait_for_steps(client, 20)
    chain.kill("router")
    # The outage itself: with the router down, nothing the test could watch is reachable
    # (the house's timeline is written at its end), so it lasts a fixed time, a slot or two.
    time.sleep(3.0)
    chain.start_router()  # the same endpoint, as a restarted container
    chain.wait_for(["house"], timeout_s=240)

    runs = timeline(chain)
    sources = [source for source, _ in runs]
    assert sources[0] == "command"
    assert runs[-1][0] == "command" and runs[-1][1] >= 30  # service, gateway, house: all back
    assert len(sources) > 1  # the outage showed: slots the radiators' thermostat heated
    slots = run_steps(chain, client)
    assert len(slots) == len(set(slots))
    assert errors_in(chain, "service") == []


def test_a_service_started_before_its_router_serves_rest_and_connects_when_it_listens(tmp_path):
    chain = Chain(tmp_path, router=True)
    try:
        client = chain.start_service(bus=False)
        health = client.get("/health").json()
        assert (health["status"], health["zenoh"]) == ("degraded", False)
        assert "the Zenoh session is not open: connecting" in health["alarms"]
        assert client.post("/api/v1/houses", json={"id": HOUSE, "mode": "mpc"}).status_code == 201

        chain.start_router()
        wait_healthy(client)
        assert client.get("/health").json()["status"] == "ok"
        house = zenoh.open(make_config("client", connect=[chain.endpoint]))
        try:
            commands: queue.Queue = queue.Queue()
            house.declare_subscriber(
                f"heatmpc/{HOUSE}/command", lambda s: commands.put(json.loads(s.payload.to_bytes()))
            )
            # The router knows the house's subscriber (as another client of it sees), and the
            # house the service's.
            with zenoh.open(make_config("client", connect=[chain.endpoint])) as watcher:
                wait_for_subscribers(watcher, f"heatmpc/{HOUSE}/command")
            wait_for_subscribers(house, f"heatmpc/{HOUSE}/measurements")
            row = {"time": "2025-11-01T00:00:00Z", "t_in_c": 20.5, "t_out_c": 1.0}
            house.put(
                f"heatmpc/{HOUSE}/measurements",
                json.dumps({"schema_version": 1, "house": HOUSE, "samples": [row]}),
            )
            assert commands.get(timeout=15)["house"] == HOUSE
        finally:
            house.close()
        assert errors_in(chain, "service") == []
    finally:
        chain.stop()
