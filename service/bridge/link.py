"""The service's side of a bridge, over HTTP: samples in, the slot's signed command out.

Samples are kept until the service acknowledges them (its ``POST …/samples``
returns once they are on disk) and sent again with the next slot's when it did
not: nothing a house measured is lost to a service that was away. A refused
sample (422: out of the service's bounds) is dropped with the service's reason,
logged, never resent.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Sequence
from typing import Any

import httpx

from service.io.timeseries import parse_time

log = logging.getLogger(__name__)


class ServiceUnavailableError(RuntimeError):
    """The service did not answer, or answered with a server error."""


class ServiceLink:
    def __init__(self, url: str, house: str, token: str | None = None, *, timeout_s: float = 10.0):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.house = house
        self.http = httpx.AsyncClient(
            base_url=url.rstrip("/") + "/api/v1", headers=headers, timeout=timeout_s
        )
        self.outbox: dict[int, dict[str, Any]] = {}  # slot → its sample, until acknowledged

    async def close(self) -> None:
        await self.http.aclose()

    async def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            response = await self.http.request(method, f"/houses/{self.house}{path}", **kwargs)
        except httpx.HTTPError as err:
            raise ServiceUnavailableError(f"{method} {path}: {err!r}") from err
        if response.status_code >= 500:
            raise ServiceUnavailableError(
                f"{method} {path}: {response.status_code} {response.text}"
            )
        return response

    async def house_settings(self) -> dict[str, Any]:
        """The house's settings, as the service holds them (its ``command`` among them)."""
        response = await self._request("GET", "")
        _raise_for(response)
        document: dict[str, Any] = response.json()
        return document

    async def send_samples(self, samples: Sequence[dict[str, Any]]) -> None:
        """Queue ``samples`` (a slot's, completed later by its heat) and send all not yet
        acknowledged; :class:`ServiceUnavailableError` leaves them queued."""
        for sample in samples:
            self.outbox[parse_time(sample["time"])] = sample
        if not self.outbox:
            return
        batch = [self.outbox[slot] for slot in sorted(self.outbox)]
        response = await self._request("POST", "/samples", json={"samples": batch})
        if response.status_code == 422:
            log.warning("the service refused samples: %s; dropped", response.text)
        else:
            _raise_for(response)
        self.outbox.clear()

    async def send_forecast(self, points: Sequence[dict[str, Any]]) -> None:
        response = await self._request("POST", "/forecasts", json={"forecast": list(points)})
        if response.status_code == 422:
            log.warning("the service refused a forecast: %s", response.text)
            return
        _raise_for(response)

    async def command(self, slot_s: int, wait_s: float) -> bytes | None:
        """The signed command of ``slot_s`` as sent (bytes, to be checked), or ``None``.

        Asks the service to step the slot if it has not (``POST …/plan``), then reads the
        last step's command until it is this slot's, for up to ``wait_s``.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + wait_s
        planned = False
        while True:
            if not planned:
                response = await self._request("POST", "/plan")
                planned = response.status_code in (200, 409)  # 409: manual, or not yet
            response = await self._request("GET", "/command")
            if response.status_code == 200:
                document = response.json()
                if parse_time(str(document.get("slot"))) >= slot_s:
                    return response.content
            elif response.status_code not in (404,):
                _raise_for(response)
            if loop.time() >= deadline:
                return None
            await asyncio.sleep(min(0.2, max(deadline - loop.time(), 0.0)))

    async def status(self) -> dict[str, Any]:
        response = await self._request("GET", "/status")
        _raise_for(response)
        document: dict[str, Any] = response.json()
        return document


def _raise_for(response: httpx.Response) -> None:
    if response.is_success:
        return
    raise ServiceRefusedError(
        f"{response.request.method} {response.request.url.path}: "
        f"{response.status_code} {response.text}"
    )


class ServiceRefusedError(RuntimeError):
    """The service answered, and refused (a 4xx other than a sample's 422)."""
