"""``heatmpc experiment beyond``: its household thermostat, its bad options, and a short run."""

import json
from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from service.core.comfort import ComfortSchedule
from service.core.plant import Measurement
from service.experiment.beyond import (
    CONTROLLERS,
    THERMOSTATS,
    HouseholdThermostat,
    household_controller,
)

OSLO = ZoneInfo("Europe/Oslo")


def at(hour: int, minute: int = 0) -> int:
    return int(datetime(2025, 12, 3, hour, minute, tzinfo=OSLO).timestamp())


def reading(time_s: int, t_in_c: float) -> Measurement:
    return Measurement(time_s=time_s, t_in_c=t_in_c, t_out_c=0.0, ghi_wm2=0.0, q_int_w=300.0)


@pytest.mark.parametrize(
    ("house", "hour", "minute", "setpoint"),
    [
        ("passive", 5, 45, 17.0),
        ("passive", 6, 0, 21.0),  # an hour before the band's day
        ("brick1970", 4, 45, 17.0),
        ("brick1970", 5, 0, 21.0),  # two hours before
        ("brick1970", 22, 45, 21.0),
        ("brick1970", 23, 0, 17.0),  # the setback on the band's time
    ],
)
def test_the_thermostat_is_21_by_day_and_17_by_night_warm_when_the_day_starts(
    house, hour, minute, setpoint
):
    thermostat = HouseholdThermostat(q_max_w=5000.0, **THERMOSTATS[house])
    assert thermostat.setpoint_c(ComfortSchedule(), at(hour, minute)) == setpoint


def test_in_its_deadband_the_thermostat_holds_its_output():
    thermostat = HouseholdThermostat(q_max_w=5000.0, **THERMOSTATS["passive"])
    control = household_controller(thermostat)
    cold = control(reading(at(12), 20.5))  # 0.5 K below 21: heats, and integrates
    assert cold > 0.0
    held = [control(reading(at(12, 15 * (i + 1)), t)) for i, t in enumerate((20.8, 21.2, 20.9))]
    assert held == [held[0]] * 3  # within ±0.25 K: neither more nor less
    assert 0.0 < held[0] < cold  # what the integral holds
    assert control(reading(at(13), 22.5)) < held[0]
    assert control(reading(at(13, 15), 30.0)) == 0.0


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (["--house", "igloo"], "--house"),
        (["--quantile", "1.5"], "--quantile"),
        (["--days", "90"], "--days"),
        (["--peak-weight", "-1"], "--peak-weight"),
        (["--rows", "Robust,Bogus"], "--rows"),
    ],
)
def test_bad_options_exit_2_naming_the_option_and_write_nothing(heatmpc, tmp_path, options, named):
    out = tmp_path / "beyond"
    done = heatmpc("experiment", "beyond", "--out", str(out), *options)
    assert done.returncode == 2 and named in done.stderr
    assert not out.exists()


def test_a_bad_price_file_is_refused_with_its_line(heatmpc, tmp_path):
    prices = tmp_path / "prices.csv"
    prices.write_text("time,price_per_kwh\n2025-11-01T00:00:00Z,dear\n", encoding="utf-8")
    out = tmp_path / "beyond"
    done = heatmpc("experiment", "beyond", "--out", str(out), "--prices", str(prices))
    assert done.returncode == 2
    assert "--prices" in done.stderr and "line 2" in done.stderr
    assert not out.exists()


@pytest.mark.slow  # a winter of training data in EnergyPlus, then seven 3-day runs
def test_three_days_on_the_brick_house_with_a_price_file(heatmpc, tmp_path):
    hours = int(datetime(2025, 11, 1, tzinfo=OSLO).timestamp()) + 3600 * np.arange(24 * 5)
    local_hour = [datetime.fromtimestamp(int(t), tz=OSLO).hour for t in hours]
    lines = ["time,price_per_kwh"] + [
        f"{datetime.fromtimestamp(int(t), tz=OSLO).isoformat()},{0.4 if h < 6 else 1.6}"
        for t, h in zip(hours, local_hour, strict=True)
    ]
    prices = tmp_path / "prices.csv"
    prices.write_text("\n".join(lines) + "\n", encoding="utf-8")
    out = tmp_path / "beyond"
    done = heatmpc(
        "experiment", "beyond", "--out", str(out), "--days", "3", "--house", "brick1970",
        "--prices", str(prices), "--quiet", timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    results = json.loads((out / "results.json").read_text())
    assert results["house"] == "brick1970" and results["settings"]["q_max_w"] == 12000.0
    assert results["settings"]["prices"] == "from prices.csv"
    controllers = results["controllers"]
    assert set(controllers) == set(CONTROLLERS)
    for kpis in controllers.values():
        for key in ("energy_kwh", "discomfort_kh", "cost", "peak_kw", "parameter_updates"):
            assert kpis[key] >= 0
        assert kpis["peak_kw"] <= 12.0
        assert kpis["cost"] <= 1.6 * kpis["energy_kwh"] + 1e-9
    assert results["targets"]["every_step_optimal"]["holds"]
    assert controllers["Robust"]["backoff_first_slot_k_median"] > 0.0
    assert controllers["PriceAware"]["cost"] < controllers["Robust"]["cost"]
    report = (out / "report.md").read_text()
    assert "| PriceAware |" in report and "from prices.csv" in report
    # Robust in setpoint mode: the device's thermostat heats to the plan's targets.
    setpoint, robust = controllers["Setpoint"], controllers["Robust"]
    assert setpoint["not_optimal_steps"] == 0 and setpoint["mpc_steps"] == robust["mpc_steps"]
    assert setpoint["energy_kwh"] != robust["energy_kwh"]  # another device, another power
    assert abs(setpoint["energy_kwh"] / robust["energy_kwh"] - 1.0) < 0.3
    compared = results["comparisons"]["Setpoint_vs_Robust"]
    assert compared["energy_rel"] == pytest.approx(
        setpoint["energy_kwh"] / robust["energy_kwh"] - 1.0
    )
    peak_aware = controllers["PeakAware"]
    assert peak_aware["not_optimal_steps"] == 0
    assert peak_aware["energy_kwh"] != robust["energy_kwh"]  # the peak term acted
    assert "| Setpoint |" in report and "| PeakAware |" in report
    assert results["settings"]["command"].startswith(
        f"heatmpc experiment beyond --out {out} --house brick1970 --days 3 --prices "
    )
    assert "Reproduce: `heatmpc experiment beyond" in report
    assert (out / "fig_beyond.png").stat().st_size > 10_000


def kpis(energy_kwh: float, cost: float, discomfort_kh: float, by_day: dict, **more) -> dict:
    return {
        "energy_kwh": energy_kwh,
        "cost": cost,
        "price_paid_per_kwh": cost / energy_kwh,
        "discomfort_kh": discomfort_kh,
        "discomfort_below_kh": discomfort_kh,
        "discomfort_above_kh": 0.0,
        "discomfort_by_day_kh": by_day,
        "discomfort_by_clock_kh": {"07:00": discomfort_kh},
        "discomfort_worst_day": None,
        "t_in_day_mean_c": 20.2,
        "t_in_night_mean_c": 16.5,
        "not_optimal_steps": 0,
        **more,
    }


def test_a_missed_target_says_why_from_the_runs_figures():
    from service.experiment.beyond import targets

    controllers = {
        "Thermostat": kpis(1000.0, 1200.0, 1.0, {"2025-11-02": 1.0}),
        "Robust": kpis(950.0, 1140.0, 1.3, {"2025-11-02": 0.3, "2025-11-03": 1.0}),
        "PriceAware": kpis(1100.0, 1083.0, 1.3, {}, t_in_night_mean_c=21.0),
    }
    found = targets(controllers)
    energy, comfort = found["robust_energy_saving"], found["robust_discomfort_vs_thermostat_kh"]
    cost = found["price_aware_cost_saving"]
    assert not energy["holds"] and energy["value"] == pytest.approx(0.05)
    assert "20.0 kWh more than the target allows" in energy["why"]  # 950 − 0.93 · 1000
    assert not comfort["holds"]
    assert (
        "more than Thermostat's on 1 day, +1.00 Kh in all, the most on 2025-11-03"
        in (comfort["why"])
    )
    # The cost saving is the price paid per kWh times the energy: 0.820 × 1.158 − 1.
    assert not cost["holds"] and cost["value"] == pytest.approx(0.05)
    assert "paid -18.0% per kWh" in cost["why"] and "used +15.8% energy" in cost["why"]
    assert "0.820 × 1.158 − 1 = -5.0%" in cost["why"]
    assert "warmer house loses more" in cost["why"]  # PriceAware's nights are warmer
    assert found["price_aware_discomfort_vs_robust_kh"]["why"] is None  # it holds
    assert found["every_step_optimal"]["why"] is None


def test_the_setpoint_targets_are_the_houses_and_cover_only_the_rows_run():
    from service.experiment.beyond import targets

    robust = kpis(1000.0, 1200.0, 0.2, {"2025-11-02": 0.2})
    setpoint = kpis(1020.0, 1220.0, 0.9, {"2025-11-02": 0.9}, device_power_miss_w_mean=3.0)
    setpoint.update(device_kp_w_per_k=1200.0, device_ki_w_per_kh=600.0, device_pairs=40)
    found = targets({"Robust": robust, "Setpoint": setpoint}, "brick1970")
    assert set(found) == {
        "setpoint_discomfort_vs_robust_kh",
        "setpoint_energy_vs_robust",
        "every_step_optimal",
    }
    assert found["setpoint_discomfort_vs_robust_kh"]["holds"]  # +0.7 Kh, within 1 Kh
    assert found["setpoint_energy_vs_robust"]["holds"]  # +2 %
    passive = targets({"Robust": robust, "Setpoint": setpoint}, "passive")
    missed = passive["setpoint_discomfort_vs_robust_kh"]
    assert not missed["holds"] and missed["target"] == 0.5
    assert "3 W from what its setpoints were expected to draw" in missed["why"]


def test_discomfort_by_day_and_time_of_day_in_local_time():
    from service.experiment.beyond import discomfort_by_day

    local = [datetime(2025, 11, 2, 7, 0, tzinfo=OSLO), datetime(2025, 11, 2, 7, 15, tzinfo=OSLO)]
    local += [datetime(2025, 11, 3, 7, 0, tzinfo=OSLO), datetime(2025, 11, 3, 12, 0, tzinfo=OSLO)]
    found = discomfort_by_day(local, np.array([0.05, 0.025, 0.025, 0.0]))
    assert found["discomfort_by_day_kh"] == {"2025-11-02": 0.075, "2025-11-03": 0.025}
    assert found["discomfort_by_clock_kh"] == {"07:00": 0.075, "07:15": 0.025}
    assert found["discomfort_worst_day"] == {
        "date": "2025-11-02",
        "kh": pytest.approx(0.075),
        "first": "07:00",
        "last": "07:15",
    }
    assert discomfort_by_day(local, np.zeros(4))["discomfort_worst_day"] is None
