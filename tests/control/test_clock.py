"""The clock a test moves by hand (the wall's runs under every service the tests start)."""

import asyncio

import pytest

from service.control.clock import ManualClock


def test_sleepers_wake_in_the_order_of_their_times_and_only_when_the_clock_passes_them():
    clock = ManualClock(1000.0)
    woke: list[tuple[str, float]] = []

    async def sleeper(name: str, at_s: float) -> None:
        await clock.sleep_until(at_s)
        woke.append((name, clock.now()))

    async def run() -> None:
        tasks = [
            asyncio.create_task(sleeper(n, t))
            for n, t in [("late", 1030.0), ("early", 1010.0), ("tie-1", 1020.0), ("tie-2", 1020.0)]
        ]
        await asyncio.sleep(0)
        assert clock.sleepers() == 4 and clock.next_wake_s() == 1010.0
        clock.advance(5)
        await asyncio.sleep(0)
        assert woke == []  # 1005: nobody's time yet
        clock.advance_to(1020.0)
        await asyncio.gather(*tasks[1:])
        assert [n for n, _ in woke] == ["early", "tie-1", "tie-2"]
        assert clock.sleepers() == 1
        clock.advance(100)
        await tasks[0]

    asyncio.run(run())
    assert woke == [("early", 1020.0), ("tie-1", 1020.0), ("tie-2", 1020.0), ("late", 1120.0)]
    assert clock.woken == 4


def test_a_sleep_into_the_past_returns_at_once_and_the_clock_never_goes_back():
    clock = ManualClock(50.0)
    asyncio.run(clock.sleep_until(10.0))
    asyncio.run(clock.sleep(0.0))
    assert clock.woken == 0 and clock.sleepers() == 0
    with pytest.raises(ValueError, match="does not go back"):
        clock.advance_to(49.0)


def test_a_cancelled_sleep_is_no_longer_waited_for():
    clock = ManualClock(0.0)

    async def run() -> float | None:
        task = asyncio.create_task(clock.sleep(10))
        await asyncio.sleep(0)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return clock.next_wake_s()

    assert asyncio.run(run()) is None


def test_drive_moves_time_only_while_every_task_sleeps_on_the_clock():
    clock = ManualClock(0.0)
    ticks: list[float] = []
    worked: list[float] = []

    async def ticker() -> None:  # beside: a loop every 10 s, for ever
        while True:
            ticks.append(clock.now())
            await clock.sleep(10)

    async def main() -> float:
        await clock.sleep(25)
        # Work off the clock (a thread, say): time stands still meanwhile.
        await asyncio.to_thread(sum, range(10_000))
        worked.append(clock.now())
        await clock.sleep_until(40)
        return clock.now()

    assert asyncio.run(clock.drive(main(), ticker())) == 40.0
    assert worked == [25.0]
    assert ticks == [0.0, 10.0, 20.0, 30.0, 40.0]  # woken at 40 after main, before its end
