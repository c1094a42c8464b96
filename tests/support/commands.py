"""Commands as the service publishes them to a gateway, and a driver that records."""

import json
import math

from service.bus.signing import house_key, signature
from service.schemas import from_s

START = 1764540000  # 2025-11-30T22:00Z, 23:00 in Oslo: the night band
KEY = house_key(b"the service's secret of this test, 32+ bytes", "h1")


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
