"""An asyncio client of Home Assistant: its WebSocket API, and REST to publish states.

One WebSocket per client, authenticated with a long-lived access token. Commands carry an
``id`` and wait for the ``result`` of that id; a reader task hands each result to its
waiter and each event to its subscription's queue, and nothing else. When the connection
is lost (Home Assistant restarts, the socket closes, no pong to a heartbeat), every pending
and later call raises ``HomeAssistantUnavailable``; the client is then spent, and the
caller connects anew with ``HomeAssistant.connect``.

``POST /api/states/<entity_id>`` (REST) sets the state of an entity that no integration
owns, as heatmpc's own sensors are; Home Assistant has no WebSocket command for it.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
from collections.abc import AsyncIterator, Collection, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from types import TracebackType
from typing import Any

import aiohttp

DEFAULT_TIMEOUT_S = 10.0
# A ping every HEARTBEAT_S: a peer that went away without closing is noticed within twice it.
HEARTBEAT_S = 15.0


class HomeAssistantError(Exception):
    """Home Assistant refused a request or answered what the client cannot read."""

    def __init__(self, message: str, *, code: str | None = None):
        super().__init__(message)
        self.code = code


class HomeAssistantUnavailable(HomeAssistantError):  # noqa: N818 (a state, as the bridge reads it)
    """Home Assistant is not reachable, did not answer in time, or the connection was lost."""


class HomeAssistantAuthError(HomeAssistantError):
    """Home Assistant refused the access token."""


@dataclass(frozen=True)
class EntityState:
    """The state of one entity, as Home Assistant reports it (``last_updated`` in UTC)."""

    entity_id: str
    state: str
    attributes: dict[str, Any]
    last_updated: datetime

    @classmethod
    def from_message(cls, message: Mapping[str, Any]) -> EntityState:
        """From a state object of the WebSocket or REST API (ISO 8601 ``last_updated``)."""
        return cls(
            entity_id=message["entity_id"],
            state=message["state"],
            attributes=dict(message.get("attributes") or {}),
            last_updated=datetime.fromisoformat(message["last_updated"]),
        )


def state_from_compressed(entity_id: str, compressed: Mapping[str, Any]) -> EntityState:
    """From ``subscribe_entities``' compressed state: ``s``, ``a``, ``lc`` and ``lu`` (epoch s).

    ``lu`` is left out where it equals ``lc``.
    """
    updated = compressed.get("lu", compressed.get("lc", 0.0))
    return EntityState(
        entity_id=entity_id,
        state=compressed["s"],
        attributes=dict(compressed.get("a") or {}),
        last_updated=datetime.fromtimestamp(float(updated), UTC),
    )


def apply_compressed_diff(old: EntityState, diff: Mapping[str, Any]) -> EntityState:
    """``old`` with a compressed diff applied: ``+`` the changed fields, ``-`` attributes gone."""
    added = diff.get("+", {})
    attributes = {**old.attributes, **added.get("a", {})}
    for key in diff.get("-", {}).get("a", []):
        attributes.pop(key, None)
    updated = added.get("lu", added.get("lc"))
    return EntityState(
        entity_id=old.entity_id,
        state=added.get("s", old.state),
        attributes=attributes,
        last_updated=(
            datetime.fromtimestamp(float(updated), UTC) if updated is not None else old.last_updated
        ),
    )


def _websocket_url(url: str) -> str:
    base = url.rstrip("/")
    if base.startswith("https://"):
        return "wss://" + base.removeprefix("https://") + "/api/websocket"
    return "ws://" + base.removeprefix("http://") + "/api/websocket"


class HomeAssistant:
    """A connection to one Home Assistant; made by ``connect``, an async context manager."""

    def __init__(
        self,
        url: str,
        token: str,
        http: aiohttp.ClientSession,
        websocket: aiohttp.ClientWebSocketResponse,
        version: str,
        timeout_s: float,
    ):
        self.url = url.rstrip("/")
        self.version = version
        self.timeout_s = timeout_s
        self._token = token
        self._http = http
        self._websocket = websocket
        self._ids = itertools.count(1)
        self._pending: dict[int, asyncio.Future[Any]] = {}
        self._subscriptions: dict[int, asyncio.Queue[Mapping[str, Any] | None]] = {}
        self._lost: HomeAssistantUnavailable | None = None
        self._send_lock = asyncio.Lock()
        self._reader = asyncio.create_task(self._read(), name=f"home-assistant-reader {url}")

    @classmethod
    async def connect(
        cls, url: str, token: str, *, timeout_s: float = DEFAULT_TIMEOUT_S
    ) -> HomeAssistant:
        """Open the WebSocket at ``url`` (``http://host:8123``) and authenticate with ``token``.

        Raises ``HomeAssistantAuthError`` for a refused token, ``HomeAssistantUnavailable``
        when nothing answers within ``timeout_s``.
        """
        http = aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=timeout_s))
        try:
            async with asyncio.timeout(timeout_s):
                websocket = await http.ws_connect(
                    _websocket_url(url), heartbeat=HEARTBEAT_S, max_msg_size=0
                )
                hello = await websocket.receive_json()
                if hello.get("type") != "auth_required":
                    raise HomeAssistantError(f"{url}: expected auth_required, got {hello!r}")
                await websocket.send_json({"type": "auth", "access_token": token})
                answer = await websocket.receive_json()
        except (aiohttp.ClientError, OSError, TimeoutError) as err:
            await http.close()
            raise HomeAssistantUnavailable(
                f"Home Assistant at {url} is not reachable: {err!r}"
            ) from err
        except (HomeAssistantError, TypeError, ValueError) as err:
            await http.close()
            if isinstance(err, HomeAssistantError):
                raise
            raise HomeAssistantError(f"{url}: not a Home Assistant WebSocket API: {err}") from err
        if answer.get("type") != "auth_ok":
            await websocket.close()
            await http.close()
            raise HomeAssistantAuthError(
                f"Home Assistant at {url} refused the access token "
                f"({answer.get('message', answer.get('type'))}): create a long-lived access "
                "token in the user's profile and pass that one"
            )
        return cls(url, token, http, websocket, str(answer.get("ha_version", "")), timeout_s)

    async def __aenter__(self) -> HomeAssistant:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        await self.close()

    async def close(self) -> None:
        """Close the connection; pending and later calls raise ``HomeAssistantUnavailable``."""
        self._reader.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._reader
        self._lose(HomeAssistantUnavailable(f"the connection to {self.url} was closed"))
        await self._websocket.close()
        await self._http.close()

    @property
    def connected(self) -> bool:
        """Whether the connection is up (as far as the client knows)."""
        return self._lost is None

    async def _read(self) -> None:
        """Hand each result to its waiter and each event to its queue, until the socket ends."""
        reason = "the connection was closed"
        try:
            async for frame in self._websocket:
                if frame.type is not aiohttp.WSMsgType.TEXT:
                    if frame.type is aiohttp.WSMsgType.ERROR:
                        reason = f"the connection failed: {self._websocket.exception()!r}"
                    break
                message = frame.json()
                for one in message if isinstance(message, list) else [message]:
                    self._dispatch(one)
        except (aiohttp.ClientError, OSError, ValueError) as err:
            reason = f"the connection failed: {err!r}"
        finally:
            self._lose(HomeAssistantUnavailable(f"Home Assistant at {self.url}: {reason}"))

    def _dispatch(self, message: Mapping[str, Any]) -> None:
        kind, id_ = message.get("type"), message.get("id")
        if kind == "result" and isinstance(id_, int):
            waiter = self._pending.pop(id_, None)
            if waiter is None or waiter.done():
                return
            if message.get("success"):
                waiter.set_result(message.get("result"))
            else:
                error = message.get("error") or {}
                waiter.set_exception(
                    HomeAssistantError(
                        f"Home Assistant refused: {error.get('message', error)}",
                        code=error.get("code"),
                    )
                )
        elif kind == "event" and isinstance(id_, int):
            queue = self._subscriptions.get(id_)
            if queue is not None:
                queue.put_nowait(message["event"])

    def _lose(self, error: HomeAssistantUnavailable) -> None:
        if self._lost is None:
            self._lost = error
        for waiter in self._pending.values():
            if not waiter.done():
                waiter.set_exception(self._lost)
        self._pending.clear()
        for queue in self._subscriptions.values():
            queue.put_nowait(None)

    async def _send(self, payload: Mapping[str, Any]) -> tuple[int, asyncio.Future[Any]]:
        if self._lost is not None:
            raise self._lost
        id_ = next(self._ids)
        waiter: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._pending[id_] = waiter
        try:
            async with self._send_lock:
                await self._websocket.send_json({**payload, "id": id_})
        except (aiohttp.ClientError, OSError, ConnectionError) as err:
            self._pending.pop(id_, None)
            raise HomeAssistantUnavailable(f"Home Assistant at {self.url}: {err!r}") from err
        return id_, waiter

    async def _wait(self, waiter: asyncio.Future[Any], what: str, timeout_s: float | None) -> Any:
        timeout = self.timeout_s if timeout_s is None else timeout_s
        try:
            return await asyncio.wait_for(waiter, timeout)
        except TimeoutError:
            raise HomeAssistantUnavailable(
                f"Home Assistant at {self.url} did not answer {what} in {timeout} s"
            ) from None

    async def command(
        self,
        command_type: str,
        payload: Mapping[str, Any] | None = None,
        *,
        timeout_s: float | None = None,
    ) -> Any:
        """Send one WebSocket command and return its ``result`` (raise what it fails with)."""
        _, waiter = await self._send({"type": command_type, **(payload or {})})
        return await self._wait(waiter, command_type, timeout_s)

    async def states(self, *, timeout_s: float | None = None) -> dict[str, EntityState]:
        """Every entity's state, by entity id."""
        found = await self.command("get_states", timeout_s=timeout_s)
        return {s["entity_id"]: EntityState.from_message(s) for s in found}

    async def state(self, entity_id: str, *, timeout_s: float | None = None) -> EntityState | None:
        """One entity's state (REST ``GET /api/states/<entity_id>``), None if there is none."""
        answer = await self._rest("GET", f"/api/states/{entity_id}", timeout_s=timeout_s)
        return None if answer is None else EntityState.from_message(answer)

    async def call_service(
        self,
        domain: str,
        service: str,
        data: Mapping[str, Any] | None = None,
        *,
        target: Mapping[str, Any] | None = None,
        return_response: bool = False,
        timeout_s: float | None = None,
    ) -> Any:
        """Call ``domain.service``; with ``return_response``, the service's response, else None."""
        payload: dict[str, Any] = {"domain": domain, "service": service}
        if data:
            payload["service_data"] = dict(data)
        if target:
            payload["target"] = dict(target)
        if return_response:
            payload["return_response"] = True
        result = await self.command("call_service", payload, timeout_s=timeout_s)
        return result.get("response") if return_response and result else None

    async def watch(self, entity_ids: Collection[str]) -> AsyncIterator[EntityState]:
        """The states of these entities now, then each change of one, as they come.

        Home Assistant filters by entity (``subscribe_entities``); a lost connection ends
        the iteration with ``HomeAssistantUnavailable``.
        """
        queue: asyncio.Queue[Mapping[str, Any] | None] = asyncio.Queue()
        id_, waiter = await self._send(
            {"type": "subscribe_entities", "entity_ids": sorted(entity_ids)}
        )
        self._subscriptions[id_] = queue
        try:
            await self._wait(waiter, "subscribe_entities", None)
            known: dict[str, EntityState] = {}
            while True:
                event = await queue.get()
                if event is None:
                    raise self._lost or HomeAssistantUnavailable(f"{self.url}: subscription ended")
                for entity_id, compressed in event.get("a", {}).items():
                    known[entity_id] = state_from_compressed(entity_id, compressed)
                    yield known[entity_id]
                for entity_id, diff in event.get("c", {}).items():
                    if entity_id in known:
                        known[entity_id] = apply_compressed_diff(known[entity_id], diff)
                        yield known[entity_id]
                for entity_id in event.get("r", []):
                    known.pop(entity_id, None)
        finally:
            self._subscriptions.pop(id_, None)
            if self._lost is None:
                with contextlib.suppress(HomeAssistantError):
                    await self.command("unsubscribe_events", {"subscription": id_})

    async def set_state(
        self,
        entity_id: str,
        state: str,
        attributes: Mapping[str, Any] | None = None,
        *,
        timeout_s: float | None = None,
    ) -> None:
        """Set an entity's state and attributes (REST ``POST /api/states/<entity_id>``)."""
        body = {"state": state, "attributes": dict(attributes or {})}
        await self._rest("POST", f"/api/states/{entity_id}", body, timeout_s=timeout_s)

    async def forecast(
        self, weather_entity: str, kind: str = "hourly", *, timeout_s: float | None = None
    ) -> list[dict[str, Any]]:
        """A weather entity's forecast of this ``kind`` (``weather.get_forecasts``)."""
        response = await self.call_service(
            "weather",
            "get_forecasts",
            {"type": kind},
            target={"entity_id": weather_entity},
            return_response=True,
            timeout_s=timeout_s,
        )
        try:
            return list(response[weather_entity]["forecast"])
        except (KeyError, TypeError) as err:
            raise HomeAssistantError(
                f"{weather_entity}: no {kind} forecast in {response!r}"
            ) from err

    async def _rest(
        self,
        method: str,
        path: str,
        body: Mapping[str, Any] | None = None,
        *,
        timeout_s: float | None = None,
    ) -> Any:
        """A REST call's JSON answer; None for 404."""
        if self._lost is not None:
            raise self._lost
        timeout = self.timeout_s if timeout_s is None else timeout_s
        try:
            async with self._http.request(
                method,
                self.url + path,
                json=body,
                headers={"Authorization": f"Bearer {self._token}"},
                timeout=aiohttp.ClientTimeout(total=timeout),
            ) as answer:
                if answer.status == 404:
                    return None
                if answer.status == 401:
                    raise HomeAssistantAuthError(f"Home Assistant refused the token for {path}")
                if answer.status >= 400:
                    text = await answer.text()
                    raise HomeAssistantError(f"{method} {path}: {answer.status} {text}")
                return await answer.json()
        except (aiohttp.ClientError, OSError, TimeoutError) as err:
            raise HomeAssistantUnavailable(
                f"Home Assistant at {self.url}: {method} {path}: {err!r}"
            ) from err
