"""A job's candidate is judged by the same acceptance as the in-process loop's."""

from service.sim.rc_plant import EXAMPLE_HOUSE, example_series
from tests.support.rest import START, create_house, sample_rows, wait_job


def test_a_job_proves_its_bound_and_solves_the_mpc_on_its_held_out_day(client):
    # A house without sun; the new house's default set (the example house) has
    # Ai = 3 m2: the partial re-fit presses Ai to zero, which the held-out day
    # proves, and the MPC on the candidate solves with the house's band and clock.
    house = create_house(client, "shaded", time_zone="Europe/Berlin")
    data = example_series(7.0, seed=20, start_s=START, params=EXAMPLE_HOUSE.with_values(Ai=0.0))
    client.post(f"/api/v1/houses/{house}/samples", json={"samples": sample_rows(data)})
    job = client.post(f"/api/v1/houses/{house}/jobs", json={"strategy": "partial"}).json()
    assert wait_job(client, job["id"])["result_version"] == 2
    version = client.get(f"/api/v1/houses/{house}/parameter-sets/2").json()
    assert version["status"] == "accepted", version["reason"]
    assert "; proved by the data: an estimate at a bound (Ai = " in version["reason"]
    assert version["reason"].endswith("; the MPC on it solved 5 slots of the held-out day")
    assert client.get(f"/api/v1/houses/{house}").json()["active_version"] == 2
