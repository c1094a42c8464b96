"""The slot's rows as the core's inputs: the peak term's hour so far."""

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.control.loader import house_inputs, house_state, load_slot
from service.core.controller import ControllerState
from service.core.readings import SensorRules
from service.schemas.common import from_s
from service.settings import Settings
from service.store.db import make_engine, make_sessions
from service.store.models import House

HOUR = 1763856000  # 2025-11-23T00:00Z


@pytest.fixture
def client(db_url):
    settings = Settings(db_url=db_url, zenoh_enabled=False, clock="wall")
    with TestClient(create_app(settings)) as test_client:
        test_client.db_url = db_url
        yield test_client


def inputs_at(db_url, house, slot_s):
    engine = make_engine(db_url)
    try:
        with make_sessions(engine)() as db:
            data = load_slot(db, [house], slot_s, SensorRules(), lock=False)
            return house_inputs(data, data.houses[house], ControllerState())
    finally:
        engine.dispose()


def test_the_peak_term_starts_from_the_heat_of_the_hour_so_far(client):
    for house, weight in (("peaky", 2.0), ("flat", None)):
        new = {"id": house, "mode": "shadow", "peak_weight_per_kw": weight}
        client.post("/api/v1/houses", json=new).raise_for_status()
        # The hour before, then the clock hour's first three slots as the gateway reported.
        powers = [8000.0] * 4 + [2000.0, 3000.0, 4000.0]
        rows = [
            {
                "time": from_s(HOUR - 3600 + 900 * k).isoformat(),
                "t_in_c": 20.5,
                "t_out_c": -5.0,
                "q_heat_w": q,
            }
            for k, q in enumerate(powers)
        ]
        client.post(f"/api/v1/houses/{house}/samples", json={"samples": rows}).raise_for_status()
    peaky = inputs_at(client.db_url, "peaky", HOUR + 2700)
    assert peaky.peak_hour_used_kwh == pytest.approx((2000 + 3000 + 4000) * 0.25 / 1000)
    # At the hour's first slot nothing of it is used yet, and a house with no peak term
    # reads nothing for it.
    assert inputs_at(client.db_url, "peaky", HOUR).peak_hour_used_kwh == 0.0
    assert inputs_at(client.db_url, "flat", HOUR + 2700).peak_hour_used_kwh == 0.0


def test_a_setpoint_steps_expected_power_stands_until_the_device_reports_its_own():
    from service.control.data import series_from_rows
    from service.store.models import House
    from service.store.repo import SampleRow, StepRow

    house = House(id="sp", time_zone="Europe/Oslo", floor_area_m2=160.0)
    steps = [
        StepRow("sp", HOUR + 900 * k, None, expected, 21.0, "ok", 20.0, 15.0)
        for k, expected in enumerate([1500.0, 2500.0, None])
    ]
    reported = SampleRow("sp", HOUR + 900, 20.4, -5.0, 0.0, 900.0, None)  # the device's own
    series = series_from_rows(house, [reported], steps, HOUR, HOUR + 2700)
    assert series.q_heat_w.tolist() == [1500.0, 900.0, 0.0]


def test_a_resident_state_is_the_state_the_rows_rebuild(db_url):
    """A house stepped slot after slot: its kept state, resumed, equals the one rebuilt from
    the stored rows, a late reading and the power the gateway reported included."""
    settings = Settings(db_url=db_url, zenoh_enabled=False, clock="sim")
    with TestClient(create_app(settings)) as client:
        new = {
            "id": "kept",
            "mode": "mpc",
            "strategy": "full",
            "backoff_quantile": 0.95,
            "peak_weight_per_kw": 2.0,
        }
        client.post("/api/v1/houses", json=new).raise_for_status()
        for k in range(22):
            reading = None if k in (7, 12) else 20.0 + 0.05 * (k % 5)
            row = {"time": from_s(HOUR + 900 * k).isoformat(), "t_out_c": -3.0 + 0.1 * k}
            if reading is not None:
                row["t_in_c"] = reading
            if k:  # the slot before completed with the power applied, as a house reports it
                before = {"time": from_s(HOUR + 900 * (k - 1)).isoformat(), "t_out_c": -3.0}
                before["q_heat_w"] = 1000.0 + 37.0 * k
                if k - 1 == 12:
                    before["t_in_c"] = 20.1  # a reading that came after its slot's step
                client.post("/api/v1/houses/kept/samples", json={"samples": [before]})
            client.post("/api/v1/houses/kept/samples", json={"samples": [row]}).raise_for_status()
        batch = client.app.state.control.batch
        assert batch.resident.get("kept") is not None
        late = {"time": from_s(HOUR + 900 * 21).isoformat(), "t_out_c": -3.0, "q_heat_w": 800.0}
        client.post("/api/v1/houses/kept/samples", json={"samples": [late]}).raise_for_status()
        engine = make_engine(db_url)
        try:
            with make_sessions(engine)() as db:
                version = batch.version_of(db, db.get(House, "kept"))
                states, inputs = [], []
                for resident in (batch.resident, None):
                    # 05:30: the clock hour's first slot lies before the last step.
                    data = load_slot(
                        db, ["kept"], HOUR + 900 * 22, SensorRules(), lock=False, resident=resident
                    )
                    assert ("kept" in data.kept) is (resident is not None)
                    state = house_state(data, data.houses["kept"], version)[0]
                    states.append(state)
                    inputs.append(house_inputs(data, data.houses["kept"], state))
        finally:
            engine.dispose()
    kept, rebuilt = states
    assert kept.step == rebuilt.step
    # The peak term's hour so far: slots 20 and 21, as reported (21's power came late).
    assert inputs[0].peak_hour_used_kwh == inputs[1].peak_hour_used_kwh
    assert inputs[0].peak_hour_used_kwh == pytest.approx((1000.0 + 37.0 * 21 + 800.0) / 4000)
    assert kept.step.recent[-1].u[1] == 0.8  # the power reported since the step, in kW


def test_a_fitted_version_takes_over_from_its_own_fit_as_the_in_process_loop_adopts_it():
    from service.control.loader import _taking_over
    from service.core.mpc import MPC, MPCSettings
    from service.core.step import ModelVersion, carried, initial_state
    from service.sim.rc_plant import EXAMPLE_HOUSE, example_series

    record = example_series(8.0, seed=3, start_s=HOUR)
    week = 7 * 96
    end_s = HOUR + week * 900
    mpc = MPC(EXAMPLE_HOUSE, MPCSettings(horizon=8))
    fitted = ModelVersion.of(2, EXAMPLE_HOUSE, mpc, (HOUR, end_s, 11.0))
    # Fitted on the record's first week: its own Te0 there, then on through the last day.
    expected = carried(
        initial_state(EXAMPLE_HOUSE, record.slice(0, week), 11.0),
        record.slice(week, len(record)),
        fitted.model,
        take_first=True,
    )
    assert np.allclose(_taking_over(fitted, record), expected)
    # Ending at the record's end, it is the in-process loop's adoption exactly.
    whole = ModelVersion.of(2, EXAMPLE_HOUSE, mpc, (HOUR, HOUR + len(record) * 900, 11.0))
    assert np.array_equal(_taking_over(whole, record), initial_state(EXAMPLE_HOUSE, record, 11.0))
    # An upload (no fit), or a fit beyond the rows read: estimated from the whole record.
    upload = ModelVersion.of(2, EXAMPLE_HOUSE, mpc)
    early = ModelVersion.of(2, EXAMPLE_HOUSE, mpc, (HOUR - 86400, end_s, 11.0))
    for version in (upload, early):
        assert np.array_equal(_taking_over(version, record), initial_state(EXAMPLE_HOUSE, record))
