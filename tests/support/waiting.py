"""Waiting for a condition instead of sleeping a fixed time."""

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

INTERVAL_S = 0.05


def wait_for(
    condition: Callable[[], T],
    timeout_s: float,
    *,
    what: str,
    interval_s: float = INTERVAL_S,
    ignoring: tuple[type[BaseException], ...] = (),
) -> T:
    """The first truthy value of ``condition()``, polled every ``interval_s``.

    Fails after ``timeout_s`` naming ``what`` was awaited and the last value seen (or the
    last exception of ``ignoring``: a service not up yet refuses the connection).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            last: object = condition()
        except ignoring as err:
            last = err
        else:
            if last:
                return last  # type: ignore[return-value]
        if time.monotonic() >= deadline:
            raise AssertionError(f"waited {timeout_s} s for {what}; last seen: {last!r}")
        time.sleep(interval_s)
