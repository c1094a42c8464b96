"""`heatmpc bench fleet`: replicas as real processes; every house stepped once per slot.

How long the slots take is measured, not asserted (docs/reliability.md).
"""

import json
import math

import pytest

pytestmark = pytest.mark.slow


def fleet(heatmpc, *args):
    done = heatmpc("bench", "fleet", "--runs", "2", *args, timeout=600)
    assert done.returncode == 0, done.stderr
    (record,) = [json.loads(line) for line in done.stdout.splitlines()]
    return record


def test_two_replicas_on_postgresql_step_every_house_once_though_one_is_killed(heatmpc, pg_url):
    record = fleet(heatmpc, "--db", pg_url, "--houses", "50", "--replicas", "2", "--kill-one")
    assert (record["db"], record["houses"], record["replicas"]) == ("postgresql", 50, 2)
    assert record["killed_holding_claims"] > 0  # killed with houses claimed, not yet stepped
    assert record["steps_missing"] == 0
    assert record["steps_duplicated"] == 0
    # A warm slot with both replicas, the one of the kill, one on the survivor: apart.
    assert record["slots"] == 4 and len(record["slot_times_s"]) == 1
    assert len(record["survivor_slot_times_s"]) == 1
    assert record["survivor_slot_s"] == pytest.approx(record["survivor_slot_times_s"][0], abs=1e-3)
    assert record["survivor_slot_s"] > 0
    assert record["killed_slot_s"] > 0 and record["per_step_ms"] > 0
    assert sorted(record["rss_mb"], key=lambda r: r is None)[0] > 0
    assert record["rss_mb"].count(None) == 1  # the killed one


def test_one_replica_on_sqlite_steps_every_house_of_every_slot(heatmpc):
    record = fleet(heatmpc, "--houses", "30")
    assert (record["db"], record["replicas"], record["slots"]) == ("sqlite", 1, 3)
    assert record["steps_missing"] == 0 and record["steps_duplicated"] == 0
    assert record["commands"] == 3 * 30
    assert "killed_slot_s" not in record and "survivor_slot_s" not in record
    assert len(record["slot_times_s"]) == 2
    assert all(math.isfinite(r) and r > 0 for r in record["rss_mb"])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--replicas", "2"], "--replicas: SQLite is one writer"),
        (["--db", "postgresql", "--kill-one"], "--kill-one: needs --replicas 2"),
        (["--houses", "0"], "--houses: at least 1"),
        (["--db", "mysql://x/y"], "--db: sqlite, postgresql or a URL"),
    ],
)
def test_options_that_cannot_run_exit_2_naming_the_option(heatmpc, args, message):
    done = heatmpc("bench", "fleet", *args)
    assert done.returncode == 2
    assert message in done.stderr
