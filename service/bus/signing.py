"""The origin of commands: each is signed by the service with its house's key.

A house's command key is derived from the service's secret (``command_secret``)
and the house id, so that the service holds one secret and each gateway
only its own house's key::

    key(house)  = HMAC-SHA256(secret, "heatmpc command key" ‖ 0x00 ‖ house)
    signature   = HMAC-SHA256(key(house), canonical(command without "signature"))

``canonical`` is the command's JSON with sorted keys, no spaces and no
non-finite numbers; the command names its house, slot, ``valid_until``,
mode, power and setpoint, so all of them are covered. A gateway recomputes
the signature over the message it received and applies nothing that does
not match (:mod:`service.gateway`). A replayed command is of an old slot,
which the gateway never applies.
"""

from __future__ import annotations

import hashlib
import hmac
import json
from typing import Any

from service.schemas.bus import CommandMessage

KEY_LABEL = b"heatmpc command key\x00"
KEY_BYTES = 32


class SignatureError(ValueError):
    """A command that is unsigned, not canonical JSON, or signed with another key."""


def house_key(secret: bytes, house: str) -> bytes:
    """The command key of ``house`` (32 bytes), as the gateway of that house holds it."""
    return hmac.new(secret, KEY_LABEL + house.encode(), hashlib.sha256).digest()


def canonical(document: dict[str, Any]) -> bytes:
    """The signed bytes of a command document: everything but its signature."""
    unsigned = {k: v for k, v in document.items() if k != "signature"}
    try:
        text = json.dumps(unsigned, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except ValueError as err:  # NaN or infinity: no canonical form, never signed
        raise SignatureError(f"not canonical JSON: {err}") from err
    return text.encode()


def signature(document: dict[str, Any], key: bytes) -> str:
    return hmac.new(key, canonical(document), hashlib.sha256).hexdigest()


def sign(command: CommandMessage, key: bytes) -> CommandMessage:
    """``command`` with its signature under ``key``."""
    document = command.model_dump(mode="json")
    return command.model_copy(update={"signature": signature(document, key)})


def verify(document: dict[str, Any], key: bytes) -> None:
    """Return if ``document`` carries its signature under ``key``, else ``SignatureError``."""
    given = document.get("signature")
    if not isinstance(given, str) or not given:
        raise SignatureError("unsigned")
    if not hmac.compare_digest(given.encode(), signature(document, key).encode()):
        raise SignatureError("wrong signature")


def parse_key(text: str) -> bytes:
    """A command key written as hex (what ``heatmpc gateway-key`` prints)."""
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise ValueError("a command key is 64 hex digits (heatmpc gateway-key prints it)") from None
    if len(key) != KEY_BYTES:
        raise ValueError(f"a command key is {2 * KEY_BYTES} hex digits, got {2 * len(key)}")
    return key
