"""``heatmpc mqtt``: the bridge for devices on an MQTT broker, the service on the same broker.

The house side of :class:`~service.bridge.loop.Bridge` is the broker's device topics: the
sensors' (a zigbee2mqtt sensor's JSON field, or a plain number as a Shelly or Tasmota
publishes it; °F and K converted) and the device's, from a template:

==============  ==========================================  ====================================
template        the device's command                         its state (the user's own setting)
==============  ==========================================  ====================================
zigbee2mqtt     ``zigbee2mqtt/{name}/set``: a TRV's           ``zigbee2mqtt/{name}``:
                ``{"current_heating_setpoint": 21.5}``,       ``current_heating_setpoint``,
                a plug's ``{"state": "ON"}``                  ``state``
shelly          ``shellies/{name}/relay/0/command``: on/off   ``shellies/{name}/relay/0``
tasmota         ``cmnd/{name}/POWER``: ON/OFF                 ``stat/{name}/POWER``
topic           ``command_topic``, ``payload`` (``{value}``)  ``state_topic`` [``state_field``]
==============  ==========================================  ====================================

The service's side is the broker too (:class:`MqttLink`, the service's MQTT bus): the
readings go out on ``{prefix}/{house}/measurements``, the commands come on
``{prefix}/{house}/command``, and whatever arrives there is held to the gateway's rules
(signed with the house's key, in the device's range, of this slot) before the device sees
it: anyone on the broker may publish there, and nothing they forge is applied. The bridge's
own state (what served the slot, the commands applied and refused) is published retained on
``{prefix}/{house}/bridge`` with its Home Assistant discovery config, beside the service's.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import secrets
import signal
import threading
import time
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from typing import Any

import paho.mqtt.client as mqtt

from service.bridge.config import MqttBridgeConfig, MqttDevice, Reading
from service.bridge.devices import Action, Device
from service.bridge.link import ServiceUnavailableError
from service.bridge.loop import (
    SLOT_S,
    Bridge,
    HouseUnavailableError,
    Readings,
    next_slot,
    reading,
    wall_slots,
)
from service.bus.commands import load_key
from service.bus.mqtt_bus import make_client
from service.io.timeseries import parse_time
from service.settings import mqtt_endpoint

log = logging.getLogger(__name__)

QOS = 1
PUBLISH_TIMEOUT_S = 10.0


class BrokerRefusedError(RuntimeError):
    """The broker refused the bridge's connection: its reason, and what to check."""


@dataclass(frozen=True, slots=True)
class DeviceTopics:
    """Where a device takes its commands and says its state, and in what words."""

    command: str
    state: str | None
    state_field: str | None

    def payload(self, device: MqttDevice, action: Action, own: dict[str, Any]) -> str | None:
        """The command's payload for ``action`` (``own``: the user's setting, to restore)."""
        value: Any
        if action.restore:
            value = own.get("value")
            if value is None:  # never seen: the fail-safe's setpoint, or off
                value = device.fail_safe_setpoint_c if device.kind == "climate" else None
        elif device.kind == "climate":
            value = action.setpoint_c
        elif device.kind == "number":
            value = action.power_w
        else:
            value = (action.on_s or 0.0) > 0.0
        if value is None:
            return None
        if device.template == "zigbee2mqtt":
            if device.kind == "climate":
                return json.dumps({"current_heating_setpoint": value})
            if device.kind == "switch":
                return json.dumps({"state": "ON" if value else "OFF"})
            return json.dumps({"power": value})
        if device.template == "shelly":
            return "on" if value else "off"
        if device.template == "tasmota":
            return "ON" if value else "OFF"
        if device.kind == "switch":
            return device.payload_on if value else device.payload_off
        return device.payload.format(value=value)


def device_topics(device: MqttDevice) -> DeviceTopics:
    name = device.name
    if device.template == "zigbee2mqtt":
        field = {"climate": "current_heating_setpoint", "switch": "state", "number": "power"}
        return DeviceTopics(f"zigbee2mqtt/{name}/set", f"zigbee2mqtt/{name}", field[device.kind])
    if device.template == "shelly":
        return DeviceTopics(f"shellies/{name}/relay/0/command", f"shellies/{name}/relay/0", None)
    if device.template == "tasmota":
        return DeviceTopics(f"cmnd/{name}/POWER", f"stat/{name}/POWER", None)
    assert device.command_topic is not None  # the config's rule
    return DeviceTopics(device.command_topic, device.state_topic, device.state_field)


def value_of(payload: bytes, field: str | None) -> Any:
    """A payload's value: its JSON ``field``, or the whole payload (a number, ``ON``…)."""
    text = payload.decode("utf-8", "replace").strip()
    if field is None:
        try:
            return json.loads(text)
        except ValueError:
            return text
    try:
        document = json.loads(text)
    except ValueError:
        return None
    return document.get(field) if isinstance(document, dict) else None


def switched_on(value: Any) -> bool | None:
    if isinstance(value, bool):
        return value
    if isinstance(value, str):
        word = value.strip().lower()
        if word in ("on", "true", "1"):
            return True
        if word in ("off", "false", "0"):
            return False
    if isinstance(value, int | float):
        return bool(value)
    return None


class Connection:
    """One paho client, its network thread handing messages to the event loop's queues."""

    def __init__(self, config: MqttBridgeConfig, loop: asyncio.AbstractEventLoop):
        broker = config.broker
        secret = broker.secret()
        self.loop = loop
        self.prefix = broker.prefix
        self.house = config.service.house
        self.client = make_client(
            broker.url,
            client_id=f"heatmpc-bridge-{self.house}-{secrets.token_hex(3)}",
            username=broker.username,
            password=None if secret is None else secret.get_secret_value(),
            ca_file=broker.ca_file,
            will=(self.topic("bridge/availability"), "offline"),
        )
        self.latest: dict[str, bytes] = {}  # topic → its last payload
        self.subscribers: dict[str, list[asyncio.Queue[bytes]]] = {}
        self.connected = threading.Event()
        self.topics: list[str] = []
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.on_message = self._on_message
        self.refused: str | None = None
        self.stopping = False

    def topic(self, kind: str) -> str:
        return f"{self.prefix}/{self.house}/{kind}"

    def start(self, topics: Sequence[str], host: str, port: int) -> None:
        self.topics = list(topics)
        self.client.connect_async(host, port, keepalive=30)
        self.client.loop_start()

    def stop(self) -> None:
        self.stopping = True
        with contextlib.suppress(Exception):
            self.client.publish(self.topic("bridge/availability"), "offline", QOS, retain=True)
        self.client.disconnect()
        self.client.loop_stop()

    # The network thread: hand on only.
    def _on_connect(
        self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any, props: Any
    ) -> None:
        if reason.is_failure:
            self.refused = f"{reason}: check broker.username and the password (broker.password_env)"
            log.error("the broker refused the bridge: %s", self.refused)
            client.disconnect()  # a login refused does not get better by retrying
            return
        for topic in self.topics:
            client.subscribe(topic, QOS)
        client.publish(self.topic("bridge/availability"), "online", QOS, retain=True)
        self.connected.set()
        log.info("connected to the broker; subscribed to %d topics", len(self.topics))

    def _on_disconnect(
        self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any, props: Any
    ) -> None:
        self.connected.clear()
        if not self.stopping:
            log.warning("the broker went away (%s): reconnecting", reason)

    def _on_message(self, client: mqtt.Client, userdata: Any, message: mqtt.MQTTMessage) -> None:
        payload = bytes(message.payload)
        with contextlib.suppress(RuntimeError):  # the loop closed: the bridge is stopping
            self.loop.call_soon_threadsafe(self._deliver, message.topic, payload)

    # The event loop.
    def _deliver(self, topic: str, payload: bytes) -> None:
        self.latest[topic] = payload
        for queue in self.subscribers.get(topic, []):
            queue.put_nowait(payload)

    def listen(self, topic: str) -> asyncio.Queue[bytes]:
        queue: asyncio.Queue[bytes] = asyncio.Queue()
        self.subscribers.setdefault(topic, []).append(queue)
        return queue

    async def publish(self, topic: str, payload: str, *, retain: bool = False) -> None:
        """Publish and wait for the broker's acknowledgement (QoS 1)."""
        if not self.connected.is_set():
            raise HouseUnavailableError("the broker is not connected")
        info = self.client.publish(topic, payload, QOS, retain=retain)
        try:
            await asyncio.to_thread(info.wait_for_publish, PUBLISH_TIMEOUT_S)
        except (RuntimeError, ValueError) as err:
            raise HouseUnavailableError(f"publishing on {topic}: {err}") from err
        if not info.is_published():
            raise HouseUnavailableError(f"the broker did not acknowledge {topic}")


class MqttSide:
    """The house's sensors and device on the broker."""

    def __init__(self, config: MqttBridgeConfig, connection: Connection):
        self.config = config
        self.mqtt = connection
        self.topics = device_topics(config.device)
        self._switch_off: asyncio.Task[None] | None = None

    def subscriptions(self) -> list[str]:
        sensors = self.config.sensors
        readings = [*sensors.indoor, sensors.outdoor, *([sensors.power] if sensors.power else [])]
        topics = [r.topic for r in readings]
        if self.topics.state is not None:
            topics.append(self.topics.state)
        return list(dict.fromkeys(topics))

    def _reading(self, sensor: Reading) -> float | None:
        payload = self.mqtt.latest.get(sensor.topic)
        if payload is None:
            return None
        return reading(value_of(payload, sensor.field), sensor.unit)

    async def read(self) -> Readings:
        if not self.mqtt.connected.is_set():
            raise HouseUnavailableError("the broker is not connected")
        sensors = self.config.sensors
        indoor = [t for t in (self._reading(r) for r in sensors.indoor) if t is not None]
        power = self._reading(sensors.power) if sensors.power else None
        return Readings(
            sum(indoor) / len(indoor) if indoor else None,
            self._reading(sensors.outdoor),
            power if power is not None and power >= 0 else None,
        )

    async def forecast(self) -> list[dict[str, Any]] | None:
        return None  # a weather provider publishes on {prefix}/{house}/forecast itself

    async def capture(self) -> dict[str, Any]:
        """The device's state as last published (retained), within a few seconds, if any."""
        state = self.topics.state
        if state is None:
            return {}
        deadline = time.monotonic() + 5.0
        while state not in self.mqtt.latest and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        payload = self.mqtt.latest.get(state)
        if payload is None:
            log.warning("%s said nothing: its own setting is unknown", state)
            return {}
        value = value_of(payload, self.topics.state_field)
        if self.config.device.kind == "switch":
            return {"value": switched_on(value)}
        return {"value": reading(value, None)}

    async def apply(self, action: Action, own: dict[str, Any]) -> None:
        device = self.config.device
        if self._switch_off is not None:
            self._switch_off.cancel()
            self._switch_off = None
        payload = self.topics.payload(device, action, own)
        if payload is None:
            return
        await self.mqtt.publish(self.topics.command, payload)
        on_s = action.on_s
        if device.kind == "switch" and not action.restore and on_s and on_s < SLOT_S:
            off = self.topics.payload(device, Action("off", on_s=0.0), own)
            assert off is not None
            self._switch_off = asyncio.create_task(self._later(on_s, off))

    async def _later(self, after_s: float, payload: str) -> None:
        await asyncio.sleep(after_s)
        with contextlib.suppress(HouseUnavailableError):  # the next slot sets it anew
            await self.mqtt.publish(self.topics.command, payload)

    async def show(self, entities: dict[str, tuple[Any, dict[str, Any]]]) -> None:
        source, attributes = entities["bridge"]
        document = {"source": source, **attributes}
        await self.mqtt.publish(self.mqtt.topic("bridge"), json.dumps(document), retain=True)


class MqttLink:
    """The service on the broker: readings out, its commands (whoever sent them) in."""

    def __init__(self, connection: Connection):
        self.mqtt = connection
        self.house = connection.house
        self._outbox: dict[int, dict[str, Any]] = {}
        self._commands = connection.listen(connection.topic("command"))

    @property
    def outbox(self) -> dict[int, dict[str, Any]]:
        return self._outbox

    def subscriptions(self) -> list[str]:
        return [self.mqtt.topic("command"), self.mqtt.topic("status")]

    async def house_settings(self) -> dict[str, Any] | None:
        return None

    async def send_samples(self, samples: Sequence[dict[str, Any]]) -> None:
        for sample in samples:
            self._outbox[parse_time(sample["time"])] = sample
        if not self._outbox:
            return
        batch = [self._outbox[slot] for slot in sorted(self._outbox)]
        message = json.dumps({"house": self.house, "samples": batch})
        try:
            await self.mqtt.publish(self.mqtt.topic("measurements"), message)
        except HouseUnavailableError as err:
            raise ServiceUnavailableError(str(err)) from err
        self._outbox.clear()  # the broker holds them now (QoS 1)

    async def send_forecast(self, points: Sequence[dict[str, Any]]) -> None:
        message = json.dumps({"house": self.house, "forecast": list(points)})
        await self.mqtt.publish(self.mqtt.topic("forecast"), message)

    async def commands(self, slot_s: int, wait_s: float) -> AsyncIterator[bytes]:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + wait_s
        while (remaining := deadline - loop.time()) > 0:
            try:
                yield await asyncio.wait_for(self._commands.get(), remaining)
            except TimeoutError:
                return

    async def status(self) -> dict[str, Any]:
        payload = self.mqtt.latest.get(self.mqtt.topic("status"))
        if payload is None:
            return {}
        with contextlib.suppress(ValueError):
            document = json.loads(payload)
            if isinstance(document, dict):
                return document
        return {}

    async def close(self) -> None:
        return None


def discovery_config(config: MqttBridgeConfig) -> tuple[str, str] | None:
    """The Home Assistant discovery config of the bridge's own sensor, and its topic."""
    prefix = config.broker.discovery_prefix
    if prefix is None:
        return None
    house = config.service.house
    state = f"{config.broker.prefix}/{house}/bridge"
    document = {
        "name": "bridge",
        "unique_id": f"heatmpc_{house}_bridge",
        "object_id": f"heatmpc_{house}_bridge",
        "state_topic": state,
        "value_template": "{{ value_json.source }}",
        "json_attributes_topic": state,
        "availability_topic": f"{config.broker.prefix}/{house}/bridge/availability",
        "device": {"identifiers": [f"heatmpc_{house}"], "name": f"heatmpc {house}"},
    }
    return f"{prefix}/sensor/heatmpc_{house}/bridge/config", json.dumps(document, sort_keys=True)


async def clock_slots(queue: asyncio.Queue[bytes]) -> AsyncIterator[int]:
    """A simulated house's slots: each new time on its clock topic (RFC 3339)."""
    last: int | None = None
    while True:
        payload = await queue.get()
        try:
            slot_s = parse_time(payload.decode().strip())
        except ValueError:
            continue
        if last is None or slot_s > last:
            last = slot_s
            yield slot_s


async def run_mqtt_bridge(
    config: MqttBridgeConfig, *, stop_after_idle_s: float | None = None
) -> int:
    """Serve slots until stopped (SIGTERM, SIGINT, or idle), then hand the device back."""
    key = load_key(config.service.key_file)
    loop = asyncio.get_running_loop()
    stopping = asyncio.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stopping.set)
    connection = Connection(config, loop)
    side = MqttSide(config, connection)
    link = MqttLink(connection)
    clock = config.simulation.clock_topic if config.simulation else None
    ticks = connection.listen(clock) if clock else None  # from the first, not after take-over
    endpoint = mqtt_endpoint(config.broker.url)
    connection.start(
        [*side.subscriptions(), *link.subscriptions(), *([clock] if clock else [])],
        endpoint.host,
        endpoint.port,
    )
    bridge = Bridge(
        side,
        link,
        Device(config.device),
        key=key,
        wait_s=config.service.wait_s,
        state_file=config.state_file,
    )
    try:
        while not connection.connected.is_set():
            if connection.refused is not None:
                raise BrokerRefusedError(connection.refused)
            if stopping.is_set():
                return 0
            await asyncio.sleep(0.05)
        discovery = discovery_config(config)
        if discovery is not None:
            await connection.publish(discovery[0], discovery[1], retain=True)
        await bridge.take_over()
        slots = clock_slots(ticks) if ticks is not None else wall_slots()
        while (slot_s := await next_slot(slots, stopping, stop_after_idle_s)) is not None:
            await bridge.serve_slot(slot_s)
        with contextlib.suppress(HouseUnavailableError):
            await bridge.hand_back()
    finally:
        connection.stop()
    bridge.log_stop()
    return 0
