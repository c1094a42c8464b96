"""The experiment's controllers through ``heatmpc serve`` agree with the in-process loop."""

from datetime import date, timedelta

import numpy as np
import pytest

from service.core.identify import identify
from service.core.prices import run_cost
from service.emulator.plant import EnergyPlusPlant, emulate, prbs_controller
from service.experiment.paper import run_controller
from service.experiment.via_service import agreement, run_via_service
from service.io.params_json import params_to_dict
from tests.support.paths import OSLO_EPW

BEGIN = date(2025, 12, 10)  # the heating season proper: the MPC has work to do
DAYS = 2


@pytest.fixture(scope="module")
def params() -> dict:
    plant = EnergyPlusPlant(OSLO_EPW, BEGIN - timedelta(days=7), BEGIN - timedelta(days=1))
    try:
        week = emulate(plant, prbs_controller(plant.start_s))
    finally:
        plant.close()
    return params_to_dict(identify(week, seed=0).params)


def test_agreement_flags_a_run_outside_the_tolerances():
    reference = {"A": {"energy_kwh": 100.0, "discomfort_kh": 10.0}}
    assert agreement({"A": {"energy_kwh": 100.9, "discomfort_kh": 10.9}}, reference)["A"]["agrees"]
    assert not agreement({"A": {"energy_kwh": 101.2, "discomfort_kh": 10.0}}, reference)["A"][
        "agrees"
    ]
    assert not agreement({"A": {"energy_kwh": 100.0, "discomfort_kh": 11.2}}, reference)["A"][
        "agrees"
    ]
    # 5 % of a large discomfort is more than 1 Kh.
    big = {"A": {"energy_kwh": 100.0, "discomfort_kh": 100.0}}
    assert agreement({"A": {"energy_kwh": 100.0, "discomfort_kh": 104.5}}, big)["A"]["agrees"]


@pytest.mark.slow
def test_the_controllers_through_the_service_agree_with_the_in_process_loop(params, tmp_path):
    """One service, four houses: FullWinter (a fixed model), Robust (re-fits and the learned
    back-off), PriceAware (its prices published day by day on the bus, the upper back-off) and
    Setpoint (through a gateway that follows the plan's setpoints)."""
    from service.core.prices import synthetic_day_ahead
    from service.experiment.beyond import THERMOSTATS, HouseholdThermostat
    from service.experiment.via_service import house_id

    start_s = int(np.datetime64(BEGIN.isoformat(), "s").astype(int)) - 7200
    prices = synthetic_day_ahead(start_s, DAYS + 3, "Europe/Oslo")
    mpc = {
        "kind": "mpc",
        "epw": str(OSLO_EPW),
        "days": DAYS,
        "begin": BEGIN.isoformat(),
        "params": params,
        "strategy": "full",
        "error_mode": "open_loop",
        "backoff": 0.95,
        "warmup_h": 6.0,
    }
    follower = HouseholdThermostat(q_max_w=3220.0, **THERMOSTATS["passive"]).follower
    tasks = [
        {**mpc, "name": "FullWinter", "strategy": "lti", "backoff": None},
        {**mpc, "name": "Robust"},
        {
            **mpc,
            "name": "PriceAware",
            "backoff_upper": True,
            "prices": {
                "time_s": prices.time_s.tolist(),
                "price_per_kwh": prices.price_per_kwh.tolist(),
            },
        },
        {**mpc, "name": "Setpoint", "command": "setpoint", "follower": follower},
    ]
    for task in tasks:
        task["house_id"] = house_id(task["name"])
    served = run_via_service(tasks, tmp_path, OSLO_EPW, BEGIN, DAYS, warmup_h=6.0)
    local = {task["name"]: run_controller(task) for task in tasks}
    for name, run in served.items():
        sources = run["house"]["sources"]
        assert sources.get("local", 0) == 0 and sources["warmup"] == 24  # every slot commanded
        assert run["kpis"]["control_steps"] == DAYS * 96  # one step per slot
        assert run["kpis"]["mpc_steps"] == DAYS * 96 - 24
        assert run["kpis"]["energy_kwh"] > 5  # December: the comparison means something
        assert np.allclose(run["t_low_c"], local[name]["t_low_c"])
        # The same house under the same controller: the same power slot by slot.
        assert np.allclose(run["q_heat_w"], local[name]["q_heat_w"], atol=1.0), name
    assert served["Setpoint"]["house"]["sources"]["setpoint"] == DAYS * 96 - 24
    assert served["FullWinter"]["kpis"]["parameter_updates"] == 0

    def kpis(run):
        cost = run_cost(prices, np.array(run["time_s"]), np.array(run["q_heat_w"]))
        return {**run["kpis"], "cost": cost}

    verdicts = agreement(
        {n: kpis(run) for n, run in served.items()}, {n: kpis(run) for n, run in local.items()}
    )
    assert set(verdicts) == {"FullWinter", "Robust", "PriceAware", "Setpoint"}
    assert all(v["agrees"] for v in verdicts.values()), verdicts
