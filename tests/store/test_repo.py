"""The claims that replicas share a database by, on both engines, with racing sessions."""

import threading

import pytest
from sqlalchemy import select

from service.store import repo
from service.store.db import make_engine, make_sessions, upgrade
from service.store.models import ControlStep, House, Job


def house_row(house_id):
    return House(
        id=house_id,
        time_zone="Europe/Oslo",
        latitude_deg=59.9,
        longitude_deg=10.7,
        floor_area_m2=160.0,
        q_max_w=3220.0,
        mode="mpc",
        manual_setpoint_c=21.0,
        strategy="partial",
        error_mode="one_step",
        error_window=12,
        error_threshold_k=5.0,
        comfort={},
        created_s=0,
    )


def migrated(url):
    upgrade(url)
    engine = make_engine(url)
    sessions = make_sessions(engine)
    with sessions.begin() as db:
        db.add_all([house_row(h) for h in ("h1", "h2", "h3")])
    return engine, sessions


@pytest.fixture
def sessions(db_url):
    engine, sessions = migrated(db_url)
    yield sessions
    engine.dispose()


def queue(sessions, *houses):
    with sessions.begin() as db:
        for house_id in houses:
            db.add(
                Job(
                    house_id=house_id,
                    kind="identify",
                    trigger="request",
                    strategy="partial",
                    status="queued",
                    training_start_s=0,
                    training_end_s=900,
                    requested_s=0,
                    error="",
                    attempts=0,
                )
            )


def claim(sessions, owner, now_s, lease_s=30):
    with sessions.begin() as db:
        job = repo.next_queued_job(db)
        if job is None:
            return None
        repo.claim_job(db, job, owner, now_s, lease_s)
        return job.id


def test_a_job_is_claimed_renewed_and_recorded_only_by_its_replica(sessions):
    queue(sessions, "h1")
    assert claim(sessions, "a", 1000) == 1
    assert claim(sessions, "b", 1000) is None
    with sessions.begin() as db:
        assert repo.renew_job_lease(db, 1, "a", 1, 1100)
        assert not repo.renew_job_lease(db, 1, "b", 1, 1100)
        assert repo.owned_job(db, 1, "b", 1) is None
        job = repo.owned_job(db, 1, "a", 1)
        assert job is not None and job.attempts == 1 and job.lease_expires_s == 1100


def test_a_job_whose_lease_ran_out_is_queued_again_for_another_replica(sessions):
    queue(sessions, "h1", "h2")
    assert claim(sessions, "a", 1000) == 1
    assert claim(sessions, "b", 1000) == 2
    with sessions.begin() as db:
        repo.renew_job_lease(db, 2, "b", 1, 2000)
        assert repo.requeue_jobs(db, 1030) == 0  # a's lease ends at 1030: not before
        assert repo.requeue_jobs(db, 1031) == 1
    assert claim(sessions, "b", 1031) == 1
    with sessions.begin() as db:
        assert repo.owned_job(db, 1, "a", 1) is None  # a's late result will not count
        assert repo.owned_job(db, 1, "b", 1) is None  # nor one of b's own first claim
        job = repo.owned_job(db, 1, "b", 2)
        assert job is not None and job.attempts == 2
        assert not repo.renew_job_lease(db, 1, "a", 1, 2000)
        assert repo.requeue_jobs(db, None) == 2  # alone on a file: every running job


def test_replicas_claiming_at_once_take_different_jobs_without_waiting(pg_url):
    """PostgreSQL: the first claim's row stays locked; the second skips it."""
    engine, sessions = migrated(pg_url)
    queue(sessions, "h1", "h2")  # one open job a house: two houses
    first = sessions()
    first.begin()
    held = repo.next_queued_job(first)
    assert held is not None and held.id == 1
    with sessions.begin() as other:
        job = repo.next_queued_job(other)  # would block without SKIP LOCKED
        assert job is not None and job.id == 2
    first.rollback()
    first.close()
    engine.dispose()


def test_two_replicas_racing_for_a_slot_each_get_the_houses_the_other_did_not(sessions):
    first = sessions()
    first.begin()
    assert repo.claim_steps(first, 900, ["h1", "h2"], "a", 1000, 30) == ["h1", "h2"]
    taken: list[str] = []
    racer = threading.Thread(
        target=lambda: taken.extend(_claim_and_commit(sessions, ["h2", "h3"], "b", 1000))
    )
    racer.start()
    racer.join(0.5)
    assert racer.is_alive()  # b waits for a's open transaction (a row lock, SQLite's writer)
    first.commit()
    first.close()
    racer.join(30)
    assert not racer.is_alive()
    assert taken == ["h3"]
    with sessions.begin() as db:
        assert repo.claim_steps(db, 900, ["h1", "h2", "h3"], "a", 1001, 30) == ["h1", "h2"]


def _claim_and_commit(sessions, houses, owner, now_s):
    with sessions.begin() as db:
        return sorted(repo.claim_steps(db, 900, houses, owner, now_s, 30))


def test_an_expired_step_claim_is_taken_over_and_lost_by_its_old_holder(sessions):
    assert _claim_and_commit(sessions, ["h1"], "a", 1000) == ["h1"]
    assert _claim_and_commit(sessions, ["h1"], "b", 1029) == []
    assert _claim_and_commit(sessions, ["h1"], "b", 1030) == ["h1"]  # a's ended at 1030
    assert _claim_and_commit(sessions, ["h1"], "a", 1031) == []  # a renews too late
    assert _claim_and_commit(sessions, ["h1"], "b", 1031) == ["h1"]  # b's renewal


def test_released_and_pruned_claims_free_their_slots(sessions):
    assert _claim_and_commit(sessions, ["h1", "h2"], "a", 1000) == ["h1", "h2"]
    with sessions.begin() as db:
        repo.release_steps(db, 900, ["h1"], "a")
        repo.release_steps(db, 900, ["h2"], "b")  # not b's to release
    assert _claim_and_commit(sessions, ["h1", "h2"], "b", 1001) == ["h1"]
    with sessions.begin() as db:
        assert repo.claim_steps(db, 1800, ["h1"], "a", 1001, 30) == ["h1"]
        # The two claims of slot 900 ended at 1030 and 1031; slot 1800's holds until 1031.
        assert repo.prune_ended_step_claims(db, 1031) == 1
        assert repo.prune_ended_step_claims(db, 1032) == 2
        assert repo.prune_ended_step_claims(db, 1032) == 0


def test_the_houses_left_to_step_are_those_neither_stepped_nor_held(sessions):
    with sessions.begin() as db:
        for house in db.query(House):
            house.active_version = 1
        db.add(
            ControlStep(
                house_id="h1",
                slot_s=900,
                ti_filt_c=20,
                te_filt_c=15,
                mode="mpc",
                status="optimal",
                version=1,
                created_s=0,
            )
        )
        assert repo.houses_to_step(db, 900, 1000, 10) == ["h2", "h3"]
        assert repo.claim_steps(db, 900, ["h2"], "a", 1000, 30) == ["h2"]
        assert repo.houses_to_step(db, 900, 1000, 10) == ["h3"]
        assert repo.houses_to_step(db, 900, 1030, 10) == ["h2", "h3"]  # a's lease ended
        assert repo.houses_to_step(db, 900, 1030, 1) == ["h2"]
        assert repo.houses_to_step(db, 1800, 1000, 10) == ["h1", "h2", "h3"]


def test_a_houses_earlier_jobs_of_a_trigger_are_counted_for_its_fits_seed(sessions):
    for house, trigger in [("h1", "error_s"), ("h2", "error_s"), ("h1", "request")] * 2:
        queue(sessions, house)
        with sessions.begin() as db:
            job = db.scalars(select(Job).order_by(Job.id.desc()).limit(1)).one()
            job.trigger, job.status = trigger, "done"
    with sessions() as db:
        ids = [j.id for j in db.scalars(select(Job).where(Job.house_id == "h1").order_by(Job.id))]
        counts = [repo.jobs_before(db, "h1", i, trigger="error_s") for i in ids]
    assert counts == [0, 1, 1, 2]  # h1's own ErrorS jobs only: h2's and requests do not count
