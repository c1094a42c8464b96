from datetime import UTC, datetime

import numpy as np

from service.core.gains import GainsProfile, local_hours


def utc(*args):
    return int(datetime(*args, tzinfo=UTC).timestamp())


def test_the_day_follows_the_house_clock_across_daylight_saving():
    profile = GainsProfile(floor_area_m2=100.0)
    # 06:00 UTC is 08:00 in Oslo in summer (day) and 07:00 in winter (day);
    # 05:30 UTC is 07:30 in summer (day) but 06:30 in winter (night).
    summer, winter = utc(2025, 7, 1, 5, 30), utc(2025, 12, 1, 5, 30)
    gains = profile.q_int_w(np.array([summer, winter]), "Europe/Oslo")
    assert gains[0] == (1.5 + 1.95 + 1.8) * 100.0
    assert gains[1] == 1.5 * 100.0
    np.testing.assert_allclose(local_hours(np.array([summer, winter]), "Europe/Oslo"), [7.5, 6.5])
