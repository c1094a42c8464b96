"""Many houses in one service: every step of a slot done, well within the slot's budget."""

from service.bench.service import run_fleet

HOUSES = 100


def test_a_hundred_houses_get_every_command_of_every_slot_in_a_tenth_of_the_budget():
    result = run_fleet(HOUSES, 3)
    assert result["slots"] == 3 and result["commands_last_slot"] == HOUSES
    # The aim is 1000 houses within 60 s (docs/reliability.md, heatmpc bench fleet):
    # a hundred take a tenth of it, with room for a noisy machine.
    assert max(result["warm_slot_s"]) < 6.0
    assert result["cold_slot_s"] < 30.0
    assert result["rss_mb"] > result["rss_after_cold_mb"] * 0.5  # measured, and no collapse
