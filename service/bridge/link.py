"""The service's side of a bridge: samples in, the slot's signed commands out.

:class:`Link` is what the bridge's loop needs of it; :class:`ServiceLink` is the
service's REST API (an MQTT broker is another, :mod:`service.bridge.mqtt`).

Samples are kept until the service acknowledges them (its ``POST …/samples``
returns once they are on disk) and sent again with the next slot's when it did
not: nothing a house measured is lost to a service that was away. A refused
sample (422: out of the service's bounds) is dropped with the service's reason,
logged, never resent.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator, Mapping, Sequence
from typing import Any, Protocol

import httpx

from service.io.timeseries import parse_time

log = logging.getLogger(__name__)


class ServiceUnavailableError(RuntimeError):
    """The service did not answer, or answered with a server error."""


class Link(Protocol):
    house: str

    @property
    def outbox(self) -> Mapping[int, dict[str, Any]]:
        """The samples not yet acknowledged, by slot."""
        ...

    async def house_settings(self) -> dict[str, Any] | None:
        """The house's settings as the service holds them, if this link can ask."""
        ...

    async def send_samples(self, samples: Sequence[dict[str, Any]]) -> None: ...

    async def send_forecast(self, points: Sequence[dict[str, Any]]) -> None: ...

    def commands(self, slot_s: int, wait_s: float) -> AsyncIterator[bytes]:
        """The commands that come for ``slot_s`` within ``wait_s``, as sent (to be checked)."""
        ...

    async def status(self) -> dict[str, Any]: ...

    async def close(self) -> None: ...


class ServiceLink:
    def __init__(self, url: str, house: str, token: str | None = None, *, timeout_s: float = 10.0):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.house = house
        self.http = httpx.AsyncClient(
            base_url=url.rstrip("/") + "/api/v1", headers=headers, timeout=timeout_s
        )
        self._outbox: dict[int, dict[str, Any]] = {}  # slot → its sample, until acknowledged

    @property
    def outbox(self) -> dict[int, dict[str, Any]]:
        return self._outbox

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
            self._outbox[parse_time(sample["time"])] = sample
        if not self._outbox:
            return
        batch = [self._outbox[slot] for slot in sorted(self._outbox)]
        response = await self._request("POST", "/samples", json={"samples": batch})
        if response.status_code == 422 and len(batch) > 1:
            # One refused row refuses its batch: each alone, so the others are stored.
            for sample in batch:
                alone = await self._request("POST", "/samples", json={"samples": [sample]})
                if alone.status_code == 422:
                    log.warning(
                        "the service refused the sample of %s: %s; dropped",
                        sample["time"],
                        alone.text,
                    )
                else:
                    _raise_for(alone)
                del self._outbox[parse_time(sample["time"])]
            return
        if response.status_code == 422:
            log.warning("the service refused a sample: %s; dropped", response.text)
        else:
            _raise_for(response)
        self._outbox.clear()

    async def send_forecast(self, points: Sequence[dict[str, Any]]) -> None:
        response = await self._request("POST", "/forecasts", json={"forecast": list(points)})
        if response.status_code == 422:
            log.warning("the service refused a forecast: %s", response.text)
            return
        _raise_for(response)

    async def commands(self, slot_s: int, wait_s: float) -> AsyncIterator[bytes]:
        """The last step's command each time it is new, until it is of ``slot_s`` or later,
        for up to ``wait_s``; the service is asked first to step the slot if it has not
        (``POST …/plan``)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + wait_s
        response = await self._request("POST", "/plan")  # 409: manual, or nothing to plan on
        if response.status_code not in (200, 409):
            _raise_for(response)
        seen = None
        while True:
            response = await self._request("GET", "/command")
            if response.status_code == 200:
                if response.content != seen:
                    seen = response.content
                    yield response.content
                if parse_time(str(response.json().get("slot"))) >= slot_s:
                    return
            elif response.status_code != 404:
                _raise_for(response)
            if loop.time() >= deadline:
                return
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
