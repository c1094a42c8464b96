"""``heatmpc experiment beyond``'s heat pump rows: the pump, its thermostat, the rows chosen."""

from pathlib import Path

import pytest

from service.core.heat_source import HeatSource
from service.core.plant import Measurement
from service.experiment.beyond import (
    HEAT_PUMP_SAVING,
    BeyondSettings,
    capped,
    heat_pump,
    targets,
)


def test_the_experiments_pump_is_sized_to_the_radiators_at_a7_with_the_houses_supply():
    passive, brick = heat_pump("passive"), heat_pump("brick1970")
    assert passive.limit_w(7.0, 1e6) == pytest.approx(3220.0)
    assert passive.limit_w(-7.0, 1e6) == pytest.approx(0.8 * 3220.0)
    assert brick.limit_w(7.0, 1e6) == pytest.approx(12000.0)
    assert brick.cop_at(0.0) < passive.cop_at(0.0)  # W45 against W35
    assert HeatSource.from_dict(passive.as_dict()) == passive


def test_the_household_thermostat_gets_no_more_than_the_pumps_limit():
    pump = heat_pump("passive")
    control = capped(lambda m: 5000.0, pump, 3220.0)
    cold = Measurement(time_s=0, t_in_c=15.0, t_out_c=-7.0, ghi_wm2=0.0, q_int_w=0.0)
    assert control(cold) == pytest.approx(0.8 * 3220.0)


def test_rows_are_known_controllers(heatmpc_here, tmp_path):
    assert BeyondSettings(epw=Path("w.epw"), rows=("HeatPump", "Robust")).names == (
        "Robust",
        "HeatPump",
    )
    with pytest.raises(ValueError, match="^rows: Nope not among"):
        BeyondSettings(epw=Path("w.epw"), rows=("Nope",))
    out = tmp_path / "beyond"
    done = heatmpc_here("experiment", "beyond", "--out", str(out), "--rows", "HeatPump,Nope")
    assert done.returncode == 2 and "--rows: unknown Nope" in done.stderr
    assert not out.exists()


def kpis(heat: float, electricity: float, discomfort: float) -> dict:
    return {
        "energy_kwh": heat,
        "electricity_kwh": electricity,
        "cop_mean": heat / electricity,
        "discomfort_kh": discomfort,
        "discomfort_below_kh": discomfort,
        "discomfort_above_kh": 0.0,
        "t_in_day_mean_c": 20.5,
        "t_in_night_mean_c": 19.0,
        "not_optimal_steps": 0,
    }


def test_the_heat_pump_target_is_judged_on_electricity_and_a_miss_says_why():
    found = targets(
        {"HeatPump": kpis(840.0, 252.0, 1.1), "HeatPumpThermostat": kpis(920.0, 277.0, 2.0)}
    )
    assert set(found) == {
        "heat_pump_electricity_saving",
        "heat_pump_discomfort_vs_thermostat_kh",
        "every_step_optimal",
    }  # only the targets of the rows run
    saving = found["heat_pump_electricity_saving"]
    assert saving["value"] == pytest.approx(1 - 252 / 277) and saving["target"] == HEAT_PUMP_SAVING
    assert not saving["holds"]
    assert "2.7 kWh of electricity more than the target allows" in saving["why"]  # 252 − 0.9·277
    assert "mean COP of 3.33 against HeatPumpThermostat's 920.0 kWh at 3.32" in saving["why"]
    assert found["heat_pump_discomfort_vs_thermostat_kh"]["holds"]
