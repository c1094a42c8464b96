"""Acceptance solves the MPC on a candidate over its held-out day before it is activated.

The data are a service's own record of a sunny house and the re-fit (both
capacities at their lower bounds) under which its MPC once failed for 25 slots
(tests/core/data/hot_fast_model).
"""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from service.core.adaptation import AdaptationSettings, MPCCheck, mpc_problems, reidentify
from service.core.gains import GainsProfile
from service.core.mpc import MPCSettings
from service.core.series import SLOT_S, Series
from service.io.params_json import params_from_dict
from service.io.timeseries import read_series_csv
from service.sim.rc_plant import EXAMPLE_HOUSE, EXAMPLE_START_S, RCPlant, example_series
from service.sim.weather import synthetic_weather

DATA = Path(__file__).parent / "data" / "hot_fast_model"
SUNNY_CLOCK = "Etc/GMT+7"  # the record's house


def fast_model():
    doc = json.loads((DATA / "params_v30.json").read_text())
    params, _ = params_from_dict(doc.get("params", doc))
    return params, float(doc["fit"]["te0_c"])


def test_the_fast_model_solves_on_its_own_hot_days_and_a_failing_mpc_is_named():
    params, te0_c = fast_model()
    record = read_series_csv(DATA / "recent.csv")
    split = len(record) - 96
    check = MPCCheck(time_zone=SUNNY_CLOCK)
    assert mpc_problems(params, te0_c, record, split, check) == ([], 5)
    # An MPC that cannot finish a solve (no time at all): every sampled slot fails,
    # each named with its time, its state and the status.
    stalled = replace(check, settings=MPCSettings(time_limit_s=1e-12))
    problems, solved = mpc_problems(params, te0_c, record, split, stalled)
    assert solved == 5
    assert problems[0] == (
        "failed its check at build (the representative case: the reference solved time_limit)"
    )
    # Four evenly spaced over the held-out day from 17:00 and the warmest (23:15, 33.7 C).
    assert [p.split(" (Ti")[0] for p in problems[1:]] == [
        f"failed at 2026-11-{day}:00+00:00"
        for day in ("18T17:00", "18T23:15", "19T01:00", "19T08:45", "19T16:45")
    ]
    assert problems[2] == (
        "failed at 2026-11-18T23:15:00+00:00 (Ti 33.7 C): time_limit "
        "(fast_path_failed, safe_command: fast path: time_limit)"
    )


def test_a_candidate_on_which_the_mpc_fails_is_refused_with_the_slot_and_status():
    drifted = EXAMPLE_HOUSE.with_values(Ai=7.0)
    data = example_series(7.0, seed=22, params=drifted)
    settings = AdaptationSettings(strategy="partial")
    sound = reidentify(settings, EXAMPLE_HOUSE, data, seed=0, check=MPCCheck())
    assert sound.verdict.accepted, sound.verdict.reason
    assert sound.verdict.reason.endswith("; the MPC on it solved 5 slots of the held-out day")
    stalled = MPCCheck(settings=MPCSettings(time_limit_s=1e-12))
    refused = reidentify(settings, EXAMPLE_HOUSE, data, seed=0, check=stalled)
    assert refused.candidate.params == sound.candidate.params
    assert not refused.verdict.accepted
    assert refused.verdict.reason.startswith("rejected: the MPC on it failed its check at build")
    assert refused.verdict.reason.count("; failed at ") == 5
    assert ": time_limit (fast_path_failed, safe_command" in refused.verdict.reason


def unheated_series(params, days, seed):
    """A sunny house whose radiators stay off: the heater's effect is not in the data."""
    n = round(days * 96)
    rng = np.random.default_rng(seed)
    time_s = EXAMPLE_START_S + SLOT_S * np.arange(n + 1, dtype=np.int64)
    weather = synthetic_weather(time_s, rng)
    q_int = GainsProfile().q_int_w(time_s, "Europe/Oslo")
    plant = RCPlant(params, weather, q_int, rng)
    t_in = np.empty(n)
    for k in range(n):
        t_in[k] = plant.measure().t_in_c
        plant.apply(0.0)
    return Series(
        time_s=time_s[:n],
        t_in_c=t_in,
        t_out_c=weather.t_out_c[:n],
        ghi_wm2=weather.ghi_wm2[:n],
        q_heat_w=np.zeros(n),
        q_int_w=q_int[:n],
    )


@pytest.mark.slow  # three full fits
def test_a_refit_on_days_without_heating_keeps_the_parents_ci():
    # The parent knew a heater four times weaker than the truth; the week has no
    # heating, so the data cannot say which: the re-fit keeps the parent's Ci.
    sunny = EXAMPLE_HOUSE.with_values(Ai=12.0)
    parent = sunny.with_values(Ci=4 * sunny.Ci)
    job = reidentify(AdaptationSettings(strategy="full"), parent, unheated_series(sunny, 7.0, 5))
    assert "Ci held at the parent's (the fit had a response to heat " in job.verdict.reason
    assert job.candidate.params.Ci == parent.Ci
