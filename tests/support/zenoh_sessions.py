"""Zenoh sessions on loopback (multicast scouting off), and waiting for their routes.

A put reaches the subscribers its session knows of when it is made: a test waits until the
session that puts knows a subscriber (or a queryable) of another session on the key, instead
of a fixed time for the declarations to travel.
"""

import zenoh

from service.bus.zenoh_bus import make_config
from tests.support.waiting import wait_for

ROUTE_TIMEOUT_S = 15.0


def peer(connect: str) -> zenoh.Session:
    """A peer session connected to ``connect`` only."""
    return zenoh.open(make_config("peer", connect=[connect]))


def wait_for_subscribers(session: zenoh.Session, *keys: str) -> None:
    """Until ``session`` knows a subscriber of another session on each of ``keys``."""
    for key in keys:
        publisher = session.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE)
        try:
            wait_for(
                lambda publisher=publisher: publisher.matching_status.matching,
                ROUTE_TIMEOUT_S,
                what=f"a remote subscriber on {key} known to session {session.zid()}",
            )
        finally:
            publisher.undeclare()


def wait_for_queryable(session: zenoh.Session, key: str) -> None:
    """Until ``session`` knows a queryable of another session on ``key``."""
    querier = session.declare_querier(key, allowed_destination=zenoh.Locality.REMOTE)
    try:
        wait_for(
            lambda: querier.matching_status.matching,
            ROUTE_TIMEOUT_S,
            what=f"a remote queryable on {key} known to session {session.zid()}",
        )
    finally:
        querier.undeclare()
