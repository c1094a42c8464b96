"""Faults a real house does to the service, in a closed loop over REST in sim clock.

The example 3R2C house (``RCPlant``) is heated by the service's commands,
slot by slot, as the simulated EnergyPlus house is over Zenoh; faults are
injected into what it reports: a silent, stuck or spiking indoor sensor, a
forecast that stops. The service's answers are read back from its steps,
plans, ``status`` and ``/health``.
"""

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.control.data import series_from_rows
from service.schemas.common import from_s
from service.settings import Settings
from service.sim.rc_plant import drifting_example_plant, example_series
from service.store import repo
from service.store.db import make_engine, make_sessions
from service.store.models import House
from tests.support.auth import TOKEN
from tests.support.rest import sample_rows, wait_job

START = 1763856000  # 2025-11-23T00:00Z
HOUSE = "h1"


def row(m, t_in_c, q_heat_w=None):
    return {
        "time": from_s(m.time_s).isoformat(),
        "t_in_c": t_in_c,
        "t_out_c": m.t_out_c,
        "ghi_wm2": max(m.ghi_wm2, 0.0),
        "q_int_w": m.q_int_w,
        "q_heat_w": q_heat_w,
    }


class LoopedHouse:
    """The example house heated by the service's commands; its reports can be tampered with."""

    def __init__(self, client, *, forecast: bool = True):
        self.client = client
        history = example_series(3.0, seed=5, start_s=START - 3 * 86400)
        rows = sample_rows(history)
        assert (
            client.post(f"/api/v1/houses/{HOUSE}/samples", json={"samples": rows}).status_code
            == 200
        )
        self.plant = drifting_example_plant(START, 3.0, drift_after_days=99.0, seed=5)
        self.previous = None
        self.forecast = forecast

    def slot(self, reading=lambda t: t):
        """One slot: report (``reading`` may alter the indoor value), get the command, heat."""
        m = self.plant.measure()
        k = (m.time_s - START) // 900
        if self.forecast and k % 16 == 0:
            f = self.plant.forecast(m.time_s, 192)
            points = [
                {
                    "time": from_s(int(t)).isoformat(),
                    "t_out_c": float(a),
                    "ghi_wm2": max(float(g), 0.0),
                    "q_int_w": float(q),
                }
                for t, a, g, q in zip(f.time_s, f.t_out_c, f.ghi_wm2, f.q_int_w, strict=True)
            ]
            self.client.post(
                f"/api/v1/houses/{HOUSE}/forecasts", json={"forecast": points}
            ).raise_for_status()
        samples = [self.previous] if self.previous else []
        samples.append(row(m, reading(m.t_in_c)))
        self.client.post(
            f"/api/v1/houses/{HOUSE}/samples", json={"samples": samples}
        ).raise_for_status()
        step = self.client.get(f"/api/v1/houses/{HOUSE}/steps", params={"limit": 1}).json()[-1]
        assert step["slot"].startswith(from_s(m.time_s).isoformat()[:19])  # this slot was stepped
        applied = self.plant.apply(step["command_w"] or 0.0)
        self.previous = row(m, samples[-1]["t_in_c"], applied)
        plan = self.client.get(f"/api/v1/houses/{HOUSE}/plan").json()
        status = self.client.get(f"/api/v1/houses/{HOUSE}/status").json()
        return step, plan, status


@pytest.fixture
def looped(client, house):
    return LoopedHouse(client)


def health_alarms(client):
    return client.get("/health").json()["alarms"]


def test_a_silent_sensor_runs_the_predictor_open_loop_then_the_safe_command_with_an_alarm(
    client, looped
):
    for _ in range(8):
        step, plan, status = looped.slot()
        assert status["alarms"] == [] and step["reading"] == "ok"
    silent = [looped.slot(reading=lambda t: None) for _ in range(8)]  # two hours
    for n, (step, plan, status) in enumerate(silent, start=1):
        assert step["reading"] == "missing" and step["t_in_c"] is None
        assert "no_measurement" in plan["fallbacks"]
        assert any("indoor sensor silent since" in a for a in status["alarms"])
        assert any(
            a.startswith(f"house {HOUSE}: indoor sensor silent") for a in health_alarms(client)
        )
        limited = "sensor_limit" in plan["fallbacks"]
        assert limited == (n > 4)  # the documented limit: one hour open loop
        if limited:
            assert "safe_command" in plan["fallbacks"]
            assert step["command_w"] is not None  # the fallback goes out in the same step
    # All eight alarms give the same start of the silence.
    assert len({tuple(s["alarms"]) for _, _, s in silent}) <= 2
    step, plan, status = looped.slot()  # the sensor is back
    assert step["reading"] == "ok" and status["alarms"] == []
    assert "sensor_limit" not in plan["fallbacks"]
    assert client.get("/health").json()["status"] == "ok"


def test_a_spike_is_ignored_and_a_jump_that_persists_is_believed(client, looped):
    for _ in range(8):
        looped.slot()
    step, _, status = looped.slot(reading=lambda t: 45.0)
    assert step["reading"] == "spike" and step["t_in_c"] is None
    assert any("spike" in a for a in status["alarms"])
    truth = looped.plant.x[0]
    step, _, status = looped.slot()
    assert step["reading"] == "ok" and status["alarms"] == []
    assert abs(step["predicted_c"] - truth) < 1.0  # the state was not dragged towards 45 °C
    # A sensor moved to a warmer spot: +5 K from now on. Rejected three times, then believed.
    verdicts = [looped.slot(reading=lambda t: t + 5.0)[0]["reading"] for _ in range(5)]
    assert verdicts[:3] == ["spike"] * 3
    assert verdicts[3:] == ["ok", "ok"]


def test_a_sensor_failed_to_a_constant_is_never_believed(client, looped):
    for _ in range(8):
        looped.slot()
    verdicts = [looped.slot(reading=lambda t: 0.0)[0]["reading"] for _ in range(10)]
    assert "ok" not in verdicts  # spikes, not resynchronised on, until it is stuck
    assert verdicts[:7] == ["spike"] * 7
    assert verdicts[7:] == ["stuck"] * 3


def test_a_stuck_sensor_is_detected_and_kept_out_of_identification(client, looped, tmp_path):
    for _ in range(12):
        looped.slot()
    frozen = looped.plant.measure().t_in_c
    verdicts = [looped.slot(reading=lambda t: round(frozen, 2))[0]["reading"] for _ in range(16)]
    assert verdicts[:7] == ["ok"] * 7  # the same value seven times is still a steady house
    assert "stuck" in verdicts and set(verdicts[verdicts.index("stuck") :]) == {"stuck"}
    status = client.get(f"/api/v1/houses/{HOUSE}/status").json()
    assert any("indoor sensor stuck" in a for a in status["alarms"])
    # What a re-identification would train on leaves the stuck readings out.
    engine = make_engine(client.app.state.settings.db_url)
    with make_sessions(engine)() as db:
        house = db.get(House, HOUSE)
        end = repo.last_step(db, HOUSE).slot_s + 900
        series = series_from_rows(
            house,
            repo.samples_between(db, HOUSE, START, end),
            repo.steps_between(db, HOUSE, START, end),
            START,
            end,
        )
    stuck = np.count_nonzero([v == "stuck" for v in verdicts])
    assert np.isnan(series.t_in_c[-stuck:]).all()
    assert np.isfinite(series.t_in_c[:12]).all()
    engine.dispose()


def test_a_forecast_that_stops_falls_back_to_persistence_with_an_alarm(client, house):
    looped = LoopedHouse(client)
    step, plan, status = looped.slot()  # the forecast of the next 48 h arrives
    assert "forecast_persistence" not in plan["fallbacks"] and status["alarms"] == []
    looped.forecast = False
    for _ in range(15):
        looped.slot()
    # 16 slots on, what is left of the 48-h forecast still covers the horizon...
    assert "forecast_persistence" not in looped.slot()[1]["fallbacks"]
    for _ in range(96):
        step, plan, status = looped.slot()
    # ...a day later it does not: persistence, flagged, and said.
    assert "forecast_persistence" in plan["fallbacks"] and step["status"] == "optimal"
    assert any("no weather forecast" in a for a in status["alarms"])


@pytest.fixture
def rushed(tmp_path):
    """A service whose solver is given far too little time."""
    settings = Settings(
        db_url=f"sqlite:///{tmp_path / 'heatmpc.db'}",
        zenoh_enabled=False,
        clock="sim",
        api_token=TOKEN,
        mpc_time_limit_s=1e-6,
    )
    with TestClient(create_app(settings)) as test_client:
        test_client.headers["Authorization"] = f"Bearer {TOKEN}"
        assert (
            test_client.post("/api/v1/houses", json={"id": HOUSE, "mode": "mpc"}).status_code == 201
        )
        yield test_client


def test_a_solver_past_its_time_limit_sends_the_safe_command_in_the_same_step(rushed):
    looped = LoopedHouse(rushed)
    for _ in range(3):
        step, plan, status = looped.slot()
        assert step["status"] == "time_limit"
        assert "safe_command" in plan["fallbacks"]
        assert 0.0 <= step["command_w"] <= 3220.0  # a command went out all the same
        assert any("MPC time_limit: safe command" in a for a in status["alarms"])
    # The safe command holds the house: it heats more when it is colder outside.
    assert np.isfinite(plan["q_heat_w"]).all()


def test_a_failing_solver_is_logged_once_and_its_recovery_once(rushed, caplog):
    looped = LoopedHouse(rushed)
    with caplog.at_level("DEBUG", logger="service.control.service"):
        for _ in range(4):
            looped.slot()
        failed = [r for r in caplog.records if "the MPC of h1 failed at" in r.getMessage()]
        assert len(failed) == 1 and failed[0].levelname == "ERROR"
        assert "time_limit" in failed[0].getMessage()
        assert sum("the MPC of h1 failing since" in a for a in health_alarms(rushed)) == 1
        # Out of the MPC's hands: the incident is over, and says so once.
        rushed.patch(f"/api/v1/houses/{HOUSE}", json={"mode": "manual"}).raise_for_status()
        looped.slot()
        looped.slot()
    recovered = [r for r in caplog.records if "the MPC of h1 recovered" in r.getMessage()]
    assert len(recovered) == 1 and "repeat(s)" in recovered[0].getMessage()
    assert not any("the MPC of h1" in a for a in health_alarms(rushed))


def test_a_refit_on_readings_that_ignore_the_heating_is_rejected_as_unphysical(client, house):
    # A week in which the indoor reading does not answer to the radiators (the
    # sensor sits in another flat): the fit can only explain it by a house that
    # never cools.
    week = example_series(7.0, seed=4, start_s=START)
    rng = np.random.default_rng(0)
    rows = sample_rows(week)
    for r in rows:
        r["t_in_c"] = round(20.0 + 0.05 * float(rng.standard_normal()), 3)
    client.post(f"/api/v1/houses/{house}/samples", json={"samples": rows}).raise_for_status()
    job = client.post(f"/api/v1/houses/{house}/jobs", json={"strategy": "full"}).json()
    wait_job(client, job["id"])
    version = client.get(f"/api/v1/houses/{house}/parameter-sets/2").json()
    assert version["status"] == "rejected"
    assert version["reason"].startswith("rejected: unphysical")
    assert "days" in version["reason"]  # which property, and how far off
    assert client.get(f"/api/v1/houses/{house}").json()["active_version"] == 1
