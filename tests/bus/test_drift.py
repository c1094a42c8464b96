"""The done-when of the service: a drifting house over Zenoh in sim clock."""

import json
import queue

import numpy as np

from service.core.gains import GainsProfile
from service.core.local_control import OnOffThermostat
from service.schemas.common import from_s
from service.sim.rc_plant import EXAMPLE_HOUSE, Change, RCPlant
from service.sim.weather import synthetic_weather
from tests.support.waiting import wait_for
from tests.support.zenoh_sessions import wait_for_subscribers

START = 1761955200  # 2025-11-01T00:00Z
HISTORY_DAYS, LIVE_DAYS = 7, 2
# The plant's weather and gains cover the longest run: LIVE_DAYS + 2 days of re-asking.


def row(m, q_heat_w):
    return {
        "time": from_s(m.time_s).isoformat(),
        "t_in_c": m.t_in_c,
        "t_out_c": m.t_out_c,
        "ghi_wm2": m.ghi_wm2,
        "q_int_w": m.q_int_w,
        "q_heat_w": q_heat_w,
    }


def test_a_drifting_house_gets_a_new_version_without_a_missed_slot(service):
    client, session, app = service
    client.patch("/api/v1/houses/h1", json={"strategy": "full", "error_mode": "open_loop"})
    times = START + 900 * np.arange((HISTORY_DAYS + LIVE_DAYS + 4) * 96, dtype=np.int64)
    rng = np.random.default_rng(5)
    weather = synthetic_weather(times, rng)
    leaky = EXAMPLE_HOUSE.with_values(Ai=7.0, UAinf=0.045)
    plant = RCPlant(
        EXAMPLE_HOUSE,
        weather,
        GainsProfile().q_int_w(times, "Europe/Oslo"),
        rng,
        changes=[Change(START + HISTORY_DAYS * 86400, leaky)],
    )
    # A week of history under the house's own thermostat, sent in one batch.
    thermostat, heating, rows = OnOffThermostat(), False, []
    for _ in range(HISTORY_DAYS * 96 - 1):
        m = plant.measure()
        heating = thermostat.step(heating, m.t_in_c, 20.0)
        rows.append(row(m, plant.apply(3220.0 if heating else 0.0)))
    assert client.post("/api/v1/houses/h1/samples", json={"samples": rows}).status_code == 200
    forecast = [
        {"time": from_s(int(t)).isoformat(), "t_out_c": float(a), "ghi_wm2": float(g)}
        for t, a, g in zip(times, weather.t_out_c, weather.ghi_wm2, strict=True)
    ]
    session.put("heatmpc/h1/forecast", json.dumps({"house": "h1", "forecast": forecast}))

    commands: queue.Queue[dict] = queue.Queue()
    session.declare_subscriber(
        "heatmpc/h1/command", lambda s: commands.put(json.loads(s.payload.to_bytes()))
    )
    wait_for_subscribers(app.state.bus.session, "heatmpc/h1/command")
    live_slots = []

    def live_slot():
        m = plant.measure()
        session.put(
            "heatmpc/h1/measurements", json.dumps({"house": "h1", "samples": [row(m, None)]})
        )
        command = commands.get(timeout=20)
        assert command["slot"][:19] == from_s(m.time_s).isoformat()[:19]
        live_slots.append(m.time_s)
        plant.apply(command["q_heat_w"])

    def accepted_after_jobs():
        def all_done():
            jobs = client.get("/api/v1/houses/h1/jobs").json()
            return jobs if jobs and all(j["status"] == "done" for j in jobs) else None

        jobs = wait_for(all_done, 180, what="the house's jobs done", interval_s=0.2)
        assert all(j["trigger"] == "error_s" for j in jobs)
        versions = client.get("/api/v1/houses/h1/parameter-sets").json()
        return [v for v in versions if v["status"] == "accepted" and v["trigger"] == "error_s"]

    for _ in range(LIVE_DAYS * 96 + 1):
        live_slot()
    # The first re-fit's week is mostly the house before the change, and may be refused;
    # the error stays high and asks again, each time with more of the changed house.
    accepted = accepted_after_jobs()
    while not accepted and len(live_slots) < (LIVE_DAYS + 2) * 96:
        for _ in range(12):
            live_slot()
        accepted = accepted_after_jobs()
    steps = client.get("/api/v1/houses/h1/steps", params={"limit": 10000}).json()
    live = [s for s in steps if s["slot"][:19] >= from_s(live_slots[0]).isoformat()[:19]]
    assert len(live) == len(live_slots)  # one step, one command, every slot
    assert accepted, client.get("/api/v1/houses/h1/parameter-sets").json()
    active = client.get("/api/v1/houses/h1").json()["active_version"]
    assert active == accepted[-1]["version"]
    # The loop goes on with the new version at the next slot.
    m = plant.measure()
    session.put("heatmpc/h1/measurements", json.dumps({"house": "h1", "samples": [row(m, None)]}))
    command = commands.get(timeout=20)
    assert command["slot"][:19] == from_s(m.time_s).isoformat()[:19]
    assert command["parameter_version"] == active
