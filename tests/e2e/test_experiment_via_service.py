"""The experiment's controllers through ``heatmpc serve`` agree with the in-process loop."""

from datetime import date, timedelta

import numpy as np
import pytest

from service.core.identify import identify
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


@pytest.mark.slow
def test_two_controllers_through_the_service_agree_with_the_in_process_loop(params, tmp_path):
    tasks = [
        {
            "name": name,
            "kind": "mpc",
            "epw": str(OSLO_EPW),
            "days": DAYS,
            "begin": BEGIN.isoformat(),
            "params": params,
            "strategy": strategy,
            "error_mode": "open_loop",
        }
        for name, strategy in (("FullWinter", "lti"), ("FullyAdaptive:open_loop", "full"))
    ]
    served = run_via_service(tasks, tmp_path, OSLO_EPW, BEGIN, DAYS)
    local = {task["name"]: run_controller(task) for task in tasks}

    for name, run in served.items():
        house = run["house"]
        assert house["sources"] == {"warmup": 48, "command": DAYS * 96 - 48}  # none timed out
        assert run["kpis"]["control_steps"] == DAYS * 96  # one step per slot
        assert run["kpis"]["mpc_steps"] == DAYS * 96 - 48
        assert run["kpis"]["energy_kwh"] > 5  # December: the comparison means something
        # Same house, same weather: the first slot measured the same in both.
        assert run["t_in_c"][0] == pytest.approx(local[name]["t_in_c"][0], abs=1e-3)
        assert np.allclose(run["t_low_c"], local[name]["t_low_c"])
    verdicts = agreement(
        {name: run["kpis"] for name, run in served.items()},
        {name: run["kpis"] for name, run in local.items()},
    )
    assert set(verdicts) == {"FullWinter", "FullyAdaptive:open_loop"}
    for name, verdict in verdicts.items():
        assert verdict["agrees"], (name, verdict)
        assert abs(verdict["energy_diff_pct"]) < 1.0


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
