"""The rules of houses and parameter sets, on a real SQLite file migrated by Alembic."""

import pytest
from sqlalchemy import select

from service.control import houses
from service.control.jobs import JobRunner
from service.io.params_json import params_to_dict
from service.schemas.house import HouseSettings
from service.schemas.rest import ComfortIn
from service.sim.rc_plant import EXAMPLE_HOUSE
from service.store import repo
from service.store.db import make_engine, make_sessions, upgrade
from service.store.models import ControlStep, Job, Override

PARAMS = params_to_dict(EXAMPLE_HOUSE)


@pytest.fixture
def sessions(tmp_path):
    url = f"sqlite:///{tmp_path / 'h.db'}"
    upgrade(url)
    engine = make_engine(url)
    yield make_sessions(engine)
    engine.dispose()


def create(db, house_id="h1", **settings):
    return houses.create_house(
        db,
        house_id,
        {**HouseSettings().model_dump(), **settings},
        ComfortIn().model_dump(),
        mode_set="mode" in settings,
    )


def versions(db, house_id="h1"):
    return [row.version for row in repo.parameter_sets(db, house_id)]


def step(db, slot_s, house_id="h1"):
    db.add(
        ControlStep(
            house_id=house_id,
            slot_s=slot_s,
            ti_filt_c=20.0,
            te_filt_c=10.0,
            mode="shadow",
            status="optimal",
            version=1,
            created_s=0,
        )
    )


def test_a_house_without_a_mode_waits_in_shadow_and_one_with_a_mode_has_it(sessions):
    with sessions.begin() as db:
        waiting, chosen = create(db, "h1"), create(db, "h2", mode="mpc")
        assert (waiting.mode, waiting.shadow_until_identified) == ("shadow", True)
        assert houses.mode_reason(waiting) == houses.SHADOW_REASON
        assert (chosen.mode, chosen.shadow_until_identified) == ("mpc", False)
        assert houses.mode_reason(chosen) is None
        assert versions(db, "h1") == [1] and waiting.active_version == 1
    with sessions.begin() as db:
        house = houses.get_house(db, "h1")
        houses.update_house(house, {"mode": "shadow"})  # the operator's choice: it stays
        assert house.shadow_until_identified is False
        houses.adopt_identified(db, house, 1)
        assert house.mode == "shadow"


def test_a_taken_id_is_a_conflict_and_the_callers_other_writes_survive(sessions):
    with sessions.begin() as db:
        create(db)
    with sessions.begin() as db:
        db.add(Override(house_id="h1", start_s=0, end_s=900, low_c=18.0, high_c=22.0))
        with pytest.raises(houses.ConflictError, match="already exists"):
            create(db)
    with sessions() as db:
        assert len(repo.overrides_over(db, "h1", 0, 2**62)) == 1
        assert versions(db) == [1]


def test_unknown_houses_and_versions_are_not_found_and_rejected_ones_a_conflict(sessions):
    with sessions.begin() as db, pytest.raises(houses.NotFoundError, match="'ghost'"):
        houses.get_house(db, "ghost")
    with sessions.begin() as db:
        house = create(db)
        rejected = houses.add_parameter_set(
            db,
            house,
            params=PARAMS,
            status="rejected",
            parent_version=1,
            trigger="error_s",
            reason="worse on the held-out day",
        )
        with pytest.raises(houses.ConflictError, match="worse on the held-out day"):
            houses.activate(db, house, rejected.version)
        with pytest.raises(houses.NotFoundError, match="no parameter set 9"):
            houses.activate(db, house, 9)
        assert house.active_version == 1


def test_versions_are_consecutive_and_a_new_active_one_restarts_the_error_window(sessions):
    with sessions.begin() as db:
        house = create(db)
        step(db, 9000)
        step(db, 9900)
        uploaded = houses.upload_parameter_set(db, house, dict(PARAMS), activate=False)
        assert (uploaded.version, house.active_version, house.window_start_s) == (2, 1, 0)
        houses.upload_parameter_set(db, house, dict(PARAMS), activate=True)
        assert (house.active_version, house.window_start_s) == (3, 9900)
        step(db, 10800)
        houses.activate(db, house, 2)
        assert (house.active_version, house.window_start_s) == (2, 10800)
        assert versions(db) == [1, 2, 3]


def test_an_upload_is_checked_whole_before_anything_is_written(sessions):
    with sessions.begin() as db:
        create(db)
    deep: object = 1
    for _ in range(houses.METADATA_MAX_DEPTH):
        deep = {"x": deep}
    refused = [
        ({**PARAMS, "notes": {"x": deep}}, "notes.x.x.x.x.x.x.x.x", "nested deeper"),
        (
            {**PARAMS, "fit": {"r": list(range(houses.METADATA_MAX_ITEMS + 1))}},
            "fit.r",
            "more than",
        ),
        ({**PARAMS, "Ci": 1e9}, "body", "Ci"),
        ({**PARAMS, "Ci": float("nan")}, "body", "finite"),
    ]
    for document, field, why in refused:
        with sessions.begin() as db:
            house = houses.get_house(db, "h1")
            with pytest.raises(houses.InvalidError, match=why) as err:
                houses.upload_parameter_set(db, house, document, activate=True)
            assert err.value.field == field
    with sessions.begin() as db:
        house = houses.get_house(db, "h1")
        assert versions(db) == [1] and house.active_version == 1
        row = houses.upload_parameter_set(db, house, {**PARAMS, "notes": deep}, activate=True)
        assert row.params["notes"] == deep  # eight levels: kept as it is


def test_metadata_stored_past_the_bounds_is_left_out_when_shown():
    deep: dict = {"x": 1}
    for _ in range(400):
        deep = {"x": deep}
    shown = houses.shown_params({**PARAMS, "notes": deep, "fit": {"rmse": 0.1}})
    assert shown["notes"].startswith("(not shown: nested deeper than 8 levels")
    assert shown["fit"] == {"rmse": 0.1} and shown["Ci"] == PARAMS["Ci"]


def test_one_open_job_per_house_and_the_callers_transaction_survives_the_second(sessions):
    with sessions.begin() as db:
        house = create(db)
        first = houses.queue_job(db, house, 7 * 86400, trigger="request", strategy="full")
        assert first is not None
        assert (first.training_start_s, first.training_end_s) == (0, 7 * 86400)
        db.add(Override(house_id="h1", start_s=0, end_s=900, low_c=18.0, high_c=22.0))
        assert houses.queue_job(db, house, 86400, trigger="error_s", strategy="partial") is None
        with pytest.raises(houses.ConflictError, match="queued or running"):
            houses.request_job(db, house, None)
    with sessions() as db:
        assert [j.strategy for j in repo.jobs_of(db, "h1")] == ["full"]
        assert len(repo.overrides_over(db, "h1", 0, 2**62)) == 1
    with sessions.begin() as db:  # once it is done, the next may open
        db.scalars(select(Job)).one().status = "done"
    with sessions.begin() as db:
        job = houses.request_job(db, houses.get_house(db, "h1"), None)
        assert (job.strategy, job.trigger, job.training_end_s % 900) == ("full", "request", 0)


def test_an_accepted_identification_brings_a_waiting_house_to_mpc_where_the_job_ends(sessions):
    with sessions.begin() as db:
        waiting, chosen = create(db, "h1"), create(db, "h2", mode="shadow")
        step(db, 9000, "h1")
        jobs = [
            houses.queue_job(db, h, 86400 * 7, trigger="error_s", strategy="full").id
            for h in (waiting, chosen)
        ]
    runner = JobRunner(sessions)  # the pool's workers start only when a job is submitted
    try:
        claims = [runner._claim() for _ in jobs]  # as a worker claims them, oldest first
        assert [c.job_id for c in claims] == jobs
        for claim in claims:
            runner._finish(
                claim,
                {"accepted": True, "reason": "better", "params": PARAMS, "fit": None},
                parent=1,
            )
    finally:
        runner.close()
    with sessions() as db:
        waiting, chosen = houses.get_house(db, "h1"), houses.get_house(db, "h2")
        assert (waiting.mode, waiting.shadow_until_identified) == ("mpc", False)
        assert (waiting.active_version, waiting.window_start_s) == (2, 9000)
        assert (chosen.mode, chosen.active_version) == ("shadow", 2)  # the operator chose it
        assert [j.result_version for j in repo.jobs_of(db, "h1")] == [2]
