from datetime import UTC, datetime

import numpy as np
import pytest

from service.core.comfort import ComfortError, ComfortSchedule, Override, Period


def utc(*args):
    return int(datetime(*args, tzinfo=UTC).timestamp())


def band_at(schedule, *instants, overrides=()):
    low, high = schedule.band(np.array(instants, dtype=np.int64), "Europe/Oslo", overrides)
    return list(low), list(high)


def test_the_default_is_the_papers_band_with_the_night_setback():
    schedule = ComfortSchedule()
    # 12:00, 22:45, 23:00 and 06:45 Oslo winter time (UTC+1).
    low, high = band_at(
        schedule,
        utc(2025, 12, 1, 11),
        utc(2025, 12, 1, 21, 45),
        utc(2025, 12, 1, 22),
        utc(2025, 12, 2, 5, 45),
    )
    assert low == [20.0, 20.0, 16.0, 16.0]
    assert high == [24.0] * 4
    assert band_at(schedule, utc(2025, 12, 2, 6))[0] == [20.0]  # 07:00 local


def test_the_setback_follows_local_time_across_daylight_saving():
    schedule = ComfortSchedule()
    # Summer time ends 2025-10-26 at 03:00 local: 23:00 local is 21:00 UTC the
    # evening before and 22:00 UTC the evening after.
    assert band_at(schedule, utc(2025, 10, 25, 21, 0))[0] == [16.0]
    assert band_at(schedule, utc(2025, 10, 25, 20, 45))[0] == [20.0]
    assert band_at(schedule, utc(2025, 10, 26, 21, 0))[0] == [20.0]
    assert band_at(schedule, utc(2025, 10, 26, 22, 0))[0] == [16.0]
    # 07:00 local on the morning of the change is already 06:00 UTC.
    assert band_at(schedule, utc(2025, 10, 26, 5, 45))[0] == [16.0]
    assert band_at(schedule, utc(2025, 10, 26, 6, 0))[0] == [20.0]


def test_weekday_periods_and_overrides():
    weekend_lie_in = Period("07:00", "09:00", 16.0, 24.0, days=(5, 6))
    schedule = ComfortSchedule(periods=(*ComfortSchedule().periods, weekend_lie_in))
    saturday_8 = utc(2025, 12, 6, 7)  # 08:00 local
    monday_8 = utc(2025, 12, 8, 7)
    assert band_at(schedule, saturday_8, monday_8)[0] == [16.0, 20.0]
    away = Override(start_s=monday_8 - 3600, end_s=monday_8 + 3600, low_c=12.0, high_c=26.0)
    assert band_at(schedule, monday_8, monday_8 + 3600, overrides=[away]) == (
        [12.0, 20.0],
        [26.0, 24.0],
    )


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: ComfortSchedule(low_c=25.0, high_c=21.0), "above the upper"),
        (lambda: Period("25:00", "07:00", 16.0, 24.0), "not a clock time"),
        (lambda: Period("07:00", "07:00", 16.0, 24.0), "start and end are the same"),
        (lambda: Period("07:00", "09:00", 16.0, 24.0, days=(7,)), "among 0..6"),
        (lambda: Period("07:00", "09:00", 16.0, 24.0, days=(1, 1, 1)), "must be distinct"),
        (lambda: Period("-0:30", "07:00", 16.0, 24.0), "not a clock time HH:MM"),
        (lambda: Period("\u0667:\u0660\u0660", "09:00", 16.0, 24.0), "not a clock time HH:MM"),
        (lambda: Period("7:00", "09:00", 16.0, 24.0), "not a clock time HH:MM"),
        (lambda: Period("07:00 ", "09:00", 16.0, 24.0), "not a clock time HH:MM"),
        (lambda: Override(10, 5, 18.0, 22.0), "must end after it starts"),
        (lambda: Override(0, 900, 2.0, 22.0), "outside 5–35"),
    ],
)
def test_bad_schedules_are_refused(build, message):
    with pytest.raises(ComfortError, match=message):
        build()
