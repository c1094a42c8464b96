"""Publication alone: after the commit, each outcome's incidents, then its command and plan."""

import asyncio
import logging

from service.control.backoffs import learn_after_steps
from service.control.incidents import Incidents
from service.control.publication import Publication
from service.control.steps import StepBatch
from service.settings import Settings

SLOT = 1764547200
HOUSES = ["h0", "h1"]


def test_outcomes_are_published_in_order_and_failures_open_and_clear_once(
    make_fleet, migrated_sqlite_url, clock
):
    sessions = make_fleet(migrated_sqlite_url, dict.fromkeys(HOUSES, SLOT))
    settings = Settings(db_url=migrated_sqlite_url, zenoh_enabled=False)
    batch = StepBatch(sessions, settings, clock, replica="a", shared=False)
    outcomes = asyncio.run(batch.run(SLOT, HOUSES))
    published: list[str] = []
    refusing = {"h1"}

    async def publish(result):
        if result.house_id in refusing:
            raise ConnectionError("the bus is down")
        published.append(result.house_id)

    incidents = Incidents(logging.getLogger("test.publication"))

    def relearn(slot_s, house_ids):
        return learn_after_steps(sessions, batch.version_of, batch.sensor, slot_s + 900, house_ids)

    publication = Publication(sessions, incidents, relearn, publish)
    broken = {**outcomes, "h9": ValueError("no model")}
    results = asyncio.run(publication.deliver(SLOT, broken))
    assert [r.house_id for r in results] == HOUSES  # stored steps, published or not
    assert published == ["h0"]
    alarms = incidents.alarms()
    assert len(alarms) == 2
    assert any("control step of h9" in a and "ValueError: no model" in a for a in alarms)
    assert any("publishing the steps of h1" in a and "ConnectionError" in a for a in alarms)
    # The bus is back: its incident clears, h9's stays open until h9 steps.
    refusing.clear()
    asyncio.run(publication.deliver(SLOT, outcomes))
    assert published == ["h0", "h0", "h1"]
    assert [a for a in incidents.alarms() if "h1" in a] == []
    assert len(incidents.alarms()) == 1 and "control step of h9" in incidents.alarms()[0]
