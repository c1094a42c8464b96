"""`heatmpc bench chaos`: replicas, PostgreSQL and the router faulted while a fleet ingests.

The run is asserted by its counts, never its times (docs/reliability.md).
"""

import json
import random

import pytest

from service.bench.chaos import (
    KINDS,
    Fault,
    Injected,
    attribute,
    fault_kinds,
    longest_gap,
    schedule,
    server_options,
)


def test_the_schedule_is_the_seed_s_and_deals_each_kind_in_turn():
    first = schedule(random.Random(5), KINDS, 2, 10)
    assert first == schedule(random.Random(5), KINDS, 2, 10)
    assert first != schedule(random.Random(6), KINDS, 2, 10)
    assert len(first) == 10
    # Every round of three holds each kind once: any run of 3 faults or more has each kind.
    for start in range(0, 9, 3):
        assert sorted(f.kind for f in first[start : start + 3]) == sorted(KINDS)
    assert {f.target for f in first} <= {0, 1}
    assert all(isinstance(f, Fault) and f.down_s >= 0 and f.gap_s >= 1 for f in first)


def test_without_a_server_to_stop_the_database_kind_is_left_out_and_said_so():
    assert fault_kinds(True) == (KINDS, {})
    kinds, skipped = fault_kinds(False)
    assert kinds == ("replica_kill", "router_kill")
    assert "--pg-data" in skipped["database_restart"]


def test_a_missed_slot_is_the_last_fault_begun_before_it_ended_if_recent():
    injected = [Injected("router_kill", 10.0, 14.0), Injected("replica_kill", 40.0, 50.0)]
    # Slots of 6 s, due at these times: before any fault; during the first; at the end
    # of the slot the second began in; long after the second.
    due = [0.0, 5.0, 12.0, 35.0, 46.0, 100.0]
    assert attribute(due, injected, 6.0) == [None, 0, 0, 1, 1, None]


def test_the_longest_gap_counts_the_run_s_start_and_end():
    assert longest_gap([], 30.0) == 30.0
    assert longest_gap([-2.0, 5.0, 6.0, 20.0], 24.0) == 14.0
    assert longest_gap([1.0, 2.0], 10.0) == 8.0


def test_the_server_s_options_come_back_from_its_last_command_line():
    opts = '/usr/lib/postgresql/15/bin/postgres "-D" "/tmp/x y/data" "-c" "port=5433" "-c" "a=b c"'
    assert server_options(opts) == "-c port=5433 -c 'a=b c'"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--db", "sqlite"], "--db: postgresql"),
        (["--houses", "1"], "--houses: at least 2"),
        (["--minutes", "0"], "--minutes: a positive number"),
        (["--pg-data", "/nowhere"], "--pg-data: only with a --db URL"),
        (["--slot-s", "0.5"], "--slot-s: at least 1"),
    ],
)
def test_options_that_cannot_run_exit_2_naming_the_option(heatmpc_here, args, message):
    done = heatmpc_here("bench", "chaos", *args)
    assert done.returncode == 2
    assert message in done.stderr


@pytest.mark.slow
def test_faults_of_each_kind_lose_nothing_acknowledged_and_step_no_slot_twice(
    heatmpc, own_pg_cluster
):
    args = ["--db", own_pg_cluster.create_database(), "--pg-data", str(own_pg_cluster.data)]
    args += ["--houses", "10", "--replicas", "2", "--minutes", "0.5", "--seed", "3"]
    args += ["--slot-s", "10"]  # longer than a loaded machine's takeover of 5 houses, cold
    done = heatmpc("bench", "chaos", *args, timeout=600)
    assert done.returncode == 0, done.stderr
    (record,) = [json.loads(line) for line in done.stdout.splitlines()]
    assert all(record["faults"][kind] >= 1 for kind in KINDS), record["timeline_s"]
    assert record["faults_skipped"] == {}
    assert record["acknowledged"] > 0
    assert record["stored"] == record["acknowledged"] and record["acknowledged_lost"] == 0
    assert record["double_steps"] == 0 and record["commands_twice"] == 0
    assert "500" not in record["http_5xx"]
    assert record["http_503_without_retry_after"] == 0
    # A bus reading put while the database was away: stored when it came back, or counted.
    away = record["bus_while_database_down"]
    assert away["published"] == away["stored"] + away["dropped_counted"]
    assert record["most_slots_a_house_missed_in_one_fault"]["replica_kill"] <= 1
    assert record["warm_up_slot_missed"] == 0
    assert record["bars"]["no_500"] and record["bars"]["no_acknowledged_sample_lost"]
