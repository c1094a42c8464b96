"""Commands as the service publishes them to a gateway, a driver that records, and waits
for the gateway to have taken commands in."""

import json
import math
from typing import Any

from service.bus.signing import house_key, signature
from service.schemas.common import from_s
from tests.support.waiting import wait_for

START = 1764540000  # 2025-11-30T22:00Z, 23:00 in Oslo: the night band
KEY = house_key(b"the service's secret of this test, 32+ bytes", "h1")
TIMEOUT_S = 10.0


class Recorder:
    """A radiator driver that keeps what it was told: ``(slot_s, q_heat_w, source)``."""

    def __init__(self) -> None:
        self.applied: list[tuple[int, float, str]] = []

    def apply(self, slot_s: int, q_heat_w: float, source: str) -> None:
        self.applied.append((slot_s, q_heat_w, source))


def command(
    slot_s: int,
    q_heat_w: float | None,
    *,
    key: bytes | None = KEY,
    mode: str = "mpc",
    setpoint_c: float | None = None,
    house: str = "h1",
) -> str:
    """A command as the service publishes it, signed with ``key`` (None: unsigned)."""
    document = {
        "schema_version": 1,
        "house": house,
        "slot": from_s(slot_s).isoformat(),
        "valid_until": from_s(slot_s + 900).isoformat(),
        "mode": mode,
        "q_heat_w": q_heat_w,
        "setpoint_c": setpoint_c,
        "status": "optimal",
        "parameter_version": 1,
        "signature": None,
    }
    if key is not None:
        finite = all(not isinstance(v, float) or math.isfinite(v) for v in (q_heat_w, setpoint_c))
        document["signature"] = signature(document, key) if finite else "00" * 32
    return json.dumps(document)


def wait_queued(gateway: Any, count: int = 1) -> None:
    """Until ``count`` checked commands wait in ``gateway``'s queue for their slot."""
    wait_for(
        lambda: gateway.commands.qsize() >= count,
        TIMEOUT_S,
        what=f"{count} command(s) queued in the gateway",
    )


def wait_refused(gateway: Any, count: int) -> dict[str, int]:
    """Until ``gateway`` has refused ``count`` commands in all; its refusals by reason."""

    def refused() -> dict[str, int] | None:
        with gateway._refusals:  # counted on Zenoh's threads
            by_reason = dict(gateway.state.refused)
        return by_reason if sum(by_reason.values()) >= count else None

    return wait_for(refused, TIMEOUT_S, what=f"{count} command(s) refused by the gateway")
