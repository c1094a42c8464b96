"""Many houses in one service: every house's command of every slot comes back."""

import pytest

from service.bench.service import run_fleet

HOUSES = 100
SLOTS = 3

pytestmark = pytest.mark.slow


def test_a_hundred_houses_get_every_command_of_every_slot():
    # How long the slots take is measured by `heatmpc bench fleet` (docs/reliability.md).
    result = run_fleet(HOUSES, SLOTS)
    assert result["commands_per_slot"] == [HOUSES] * SLOTS
    assert len(result["warm_slot_s"]) == SLOTS - 1
    assert result["rss_mb"] > result["rss_after_cold_mb"] * 0.5  # measured, and no collapse
