"""Loopback ports for the processes a caller starts: the demo's, the benches', a test cluster's."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP port free on loopback now, for processes started on it."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
