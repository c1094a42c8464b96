"""MQTT: the service on a broker, speaking as it speaks on Zenoh.

Topics under the prefix (``mqtt_prefix``, by default ``zenoh_prefix``:
``heatmpc``), per house, with the payloads of :mod:`service.schemas.bus`:

==========================================  ===========  ==============================
``{prefix}/{house}/measurements``           in, QoS 1    as Zenoh's
``{prefix}/{house}/forecast``               in, QoS 1    as Zenoh's
``{prefix}/{house}/prices``                 in, QoS 1    as Zenoh's
``{prefix}/{house}/command``                out, QoS 1   the signed command, never retained
``{prefix}/{house}/plan``                   out, QoS 1   the plan
``{prefix}/{house}/status``                 out, QoS 1   the status document, retained
``{prefix}/{house}/state``                  out, QoS 1   the discovered sensors' values, retained
``{prefix}/service/availability``           out, QoS 1   ``online``/``offline`` (the will), retained
==========================================  ===========  ==============================

What arrives goes through the same path as Zenoh's payloads
(:class:`~service.bus.ingress.Ingress`): the client's network thread only
hands it on. A command is not retained: a retained one would be delivered
to a gateway that connects after its slot (which refuses it as stale
anyway); under the wall clock it also expires at the broker at its
``valid_until`` (MQTT 5's message expiry). While the broker is away the
client reconnects with back-off (``RETRY_FIRST_S`` to ``RETRY_MAX_S``) and
the steps go on: their commands are stored, not published, and never sent
later.

Home Assistant MQTT discovery (``mqtt_discovery_prefix``, ``homeassistant``):
for each house a device ``heatmpc {house}`` with six sensors whose retained
configs are ``{discovery}/sensor/heatmpc_{house}/{key}/config`` and whose
values are the fields of ``{prefix}/{house}/state`` (:data:`SENSORS`).

The client is paho-mqtt 2 (MQTT 5), built in one place (:func:`make_client`)
for the service and for whatever else of heatmpc speaks MQTT.
"""

from __future__ import annotations

import json
import logging
import secrets
import ssl
import threading
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion, MQTTProtocolVersion
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties
from paho.mqtt.reasoncodes import ReasonCode
from sqlalchemy.orm import Session, sessionmaker

from service.bus.ingress import MODELS, Ingress
from service.control.clock import Clock
from service.control.status import energy_today_kwh, house_status
from service.control.steps import StepResult
from service.io.timeseries import format_time
from service.settings import MqttEndpoint, Settings, mqtt_endpoint
from service.store.models import House

log = logging.getLogger(__name__)

QOS = 1
RETRY_FIRST_S = 0.5  # the back-off of a client whose broker went away
RETRY_MAX_S = 15.0
KEEPALIVE_S = 30
ONLINE, OFFLINE = "online", "offline"


@dataclass(frozen=True, slots=True)
class Topics:
    """The topics of heatmpc under ``prefix``: one house's, the service's, the subscriptions."""

    prefix: str = "heatmpc"

    def of(self, house: str, kind: str) -> str:
        """``{prefix}/{house}/{kind}``: ``measurements``, ``forecast``, ``prices`` (in);
        ``command``, ``plan``, ``status``, ``state`` (out)."""
        return f"{self.prefix}/{house}/{kind}"

    @property
    def availability(self) -> str:
        return f"{self.prefix}/service/availability"

    def inputs(self) -> list[str]:
        """What the service subscribes to: every house's measurements, forecast and prices."""
        return [f"{self.prefix}/+/{kind}" for kind in MODELS]

    def kind_of(self, topic: str) -> str | None:
        """The input kind of a topic of one house (``{prefix}/{house}/{kind}``), else None."""
        head, _, kind = topic.rpartition("/")
        if kind not in MODELS or not head.startswith(f"{self.prefix}/"):
            return None
        return kind if "/" not in head[len(self.prefix) + 1 :] else None


@dataclass(frozen=True, slots=True)
class Sensor:
    """A Home Assistant sensor of a house: its name, its field of the state, its kind."""

    name: str
    field: str
    unit: str | None = None
    device_class: str | None = None
    state_class: str | None = None
    icon: str | None = None


SENSORS: dict[str, Sensor] = {
    "mode": Sensor("Mode", "mode", icon="mdi:home-thermometer"),
    "power": Sensor("Next heating power", "q_heat_w", "W", "power", "measurement"),
    "setpoint": Sensor("Next setpoint", "setpoint_c", "°C", "temperature", "measurement"),
    "plan_status": Sensor("Plan status", "plan_status", icon="mdi:chart-timeline-variant"),
    "error_s": Sensor("ErrorS", "error_s", "K", None, "measurement", "mdi:sigma"),
    # Resets at the house's local midnight: what total_increasing means.
    "energy_today": Sensor("Energy today", "energy_today_kwh", "kWh", "energy", "total_increasing"),
    "model_version": Sensor("Active model version", "active_version", icon="mdi:counter"),
}
"""The sensors discovered for each house; ``power`` or ``setpoint`` after its ``command``."""


def sensor_keys(command: str) -> list[str]:
    """The sensors of a house that commands ``power`` or ``setpoint``."""
    other = "setpoint" if command == "power" else "power"
    return [key for key in SENSORS if key != other]


def discovery_configs(
    topics: Topics, discovery_prefix: str, house: str, command: str
) -> dict[str, str]:
    """Topic → retained payload of every discovery config of ``house``.

    The sensor a house does not use (its power, or its setpoint) gets the
    empty payload, which removes it from Home Assistant.
    """
    device = {
        "identifiers": [f"heatmpc_{house}"],
        "name": f"heatmpc {house}",
        "manufacturer": "heatmpc",
        "model": "MPC of home heating",
        "sw_version": version("heatmpc"),
    }
    node = f"heatmpc_{house}"
    configs: dict[str, str] = {}
    used = sensor_keys(command)
    for key, sensor in SENSORS.items():
        topic = f"{discovery_prefix}/sensor/{node}/{key}/config"
        if key not in used:
            configs[topic] = ""
            continue
        config: dict[str, Any] = {
            "name": sensor.name,
            "unique_id": f"{node}_{key}",
            "object_id": f"{node}_{key}",
            "state_topic": topics.of(house, "state"),
            "value_template": f"{{{{ value_json.{sensor.field} }}}}",
            "availability_topic": topics.availability,
            "payload_available": ONLINE,
            "payload_not_available": OFFLINE,
            "device": device,
        }
        for name in ("unit", "device_class", "state_class", "icon"):
            value = getattr(sensor, name)
            if value is not None:
                config["unit_of_measurement" if name == "unit" else name] = value
        configs[topic] = json.dumps(config, sort_keys=True)
    return configs


def make_client(
    url: str,
    *,
    client_id: str,
    username: str | None = None,
    password: str | None = None,
    ca_file: Path | None = None,
    will: tuple[str, str] | None = None,
) -> mqtt.Client:
    """The one place an MQTT client of heatmpc is built: MQTT 5, the login, TLS, the will.

    ``url`` is ``mqtt://host:port`` or ``mqtts://host:port`` (TLS, the
    certificate checked against ``ca_file``, else the system's CAs, and the
    host name against it); ``will`` a ``(topic, payload)`` published
    retained by the broker if the client goes away unannounced. The client
    reconnects by itself from ``RETRY_FIRST_S`` to ``RETRY_MAX_S`` apart;
    the caller connects it (``connect_async`` then ``loop_start``).
    """
    endpoint = mqtt_endpoint(url)
    client = mqtt.Client(
        CallbackAPIVersion.VERSION2, client_id=client_id, protocol=MQTTProtocolVersion.MQTTv5
    )
    if username:
        client.username_pw_set(username, password)
    if endpoint.tls:
        context = ssl.create_default_context(cafile=None if ca_file is None else str(ca_file))
        client.tls_set_context(context)
    if will is not None:
        client.will_set(will[0], will[1], qos=QOS, retain=True)
    client.reconnect_delay_set(int(RETRY_FIRST_S) or 1, int(RETRY_MAX_S))
    return client


def settings_client(settings: Settings, will: tuple[str, str] | None = None) -> mqtt.Client:
    """The service's client, from its settings (``mqtt_url`` set)."""
    assert settings.mqtt_url is not None
    password = settings.mqtt_password
    return make_client(
        settings.mqtt_url,
        client_id=settings.mqtt_client_id or f"heatmpc-service-{secrets.token_hex(4)}",
        username=settings.mqtt_username,
        password=None if password is None else password.get_secret_value(),
        ca_file=settings.mqtt_ca_file,
        will=will,
    )


def forget_unsent(client: mqtt.Client) -> int:
    """Drop what the client still holds of before its connection; how many messages.

    paho keeps a QoS 1 message published while the link is down (or not
    yet acknowledged when it broke) and sends it once connected again: a
    command would then arrive after its slot. Called from ``on_connect``,
    which paho runs before it re-sends. paho offers no public way to do this:
    its queue is read through its private names, and a paho without them
    keeps its own behaviour (a late command is refused by the gateway as
    stale).
    """
    messages = getattr(client, "_out_messages", None)
    lock = getattr(client, "_out_message_mutex", None)
    if not isinstance(messages, dict) or lock is None:
        return 0
    with lock:
        count = len(messages)
        messages.clear()
    return count


def connect_failure(reason: ReasonCode) -> str:
    """A refused connection, for a person: the broker's reason and what to check."""
    text = str(reason)
    if reason.value in (0x86, 0x87, 4, 5):  # bad user name or password; not authorised
        return f"{text}: check mqtt_username and mqtt_password (HEATMPC_MQTT_PASSWORD)"
    return text


class MqttBus:
    """The service's MQTT client: inputs handed to the shared ingress; each step published."""

    def __init__(
        self,
        settings: Settings,
        sessions: sessionmaker[Session],
        ingress: Ingress,
        clock: Clock | None = None,
    ):
        assert settings.mqtt_url is not None
        self.settings = settings
        self.sessions = sessions
        self.ingress = ingress
        self.clock = clock  # the wall clock: commands expire at the broker at valid_until
        self.endpoint: MqttEndpoint = mqtt_endpoint(settings.mqtt_url)
        self.topics = Topics(settings.mqtt_topic_prefix)
        self.discovery = settings.mqtt_discovery_prefix
        self.client = settings_client(settings, will=(self.topics.availability, OFFLINE))
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.on_message = self._on_message
        self.client.on_subscribe = self._on_subscribe
        self.client.on_connect_fail = self._on_connect_fail
        self._subscribing: int | None = None
        self.connected = threading.Event()  # connected, and the inputs subscribed
        self.connections = 0  # how many times it got there
        self.refusal: str | None = None  # the broker's last refusal, until a connection
        self.unpublished = 0  # steps taken while the client was not connected
        self._announced: dict[str, str] = {}  # house → the command its discovery configs are of
        self._state = threading.Lock()
        self._down_logged = False
        self._closing = False

    @property
    def is_open(self) -> bool:
        return self.connected.is_set()

    @property
    def where(self) -> str:
        scheme = "mqtts" if self.endpoint.tls else "mqtt"
        return f"{scheme}://{self.endpoint.host}:{self.endpoint.port}"

    def start(self) -> None:
        """Connect in the background: the client's own thread, reconnecting with back-off."""
        self.client.connect_async(self.endpoint.host, self.endpoint.port, keepalive=KEEPALIVE_S)
        self.client.loop_start()
        log.info("MQTT: connecting to %s as %r", self.where, self.settings.mqtt_username)

    def close(self) -> None:
        """Say offline (retained), disconnect, and stop the client's thread."""
        self._closing = True
        if self.connected.is_set():
            info = self.client.publish(self.topics.availability, OFFLINE, qos=QOS, retain=True)
            info.wait_for_publish(timeout=2.0)
        self.client.disconnect()
        self.client.loop_stop()
        self.connected.clear()

    # The client's network thread: hand on, nothing that blocks.
    def _on_connect(
        self,
        client: mqtt.Client,
        userdata: Any,
        flags: Any,
        reason: ReasonCode,
        properties: Properties | None,
    ) -> None:
        if reason.is_failure:
            why = connect_failure(reason)
            if why != self.refusal:  # once per reason, until it connects
                log.error("MQTT broker %s refused the connection: %s", self.where, why)
            self.refusal = why
            return
        forgotten = forget_unsent(client)
        if forgotten:
            log.info("MQTT: %d message(s) of before the connection not sent", forgotten)
        self._subscribing = client.subscribe([(t, QOS) for t in self.topics.inputs()])[1]
        self.refusal = None

    def _on_subscribe(
        self,
        client: mqtt.Client,
        userdata: Any,
        mid: int,
        reasons: list[ReasonCode],
        properties: Properties | None,
    ) -> None:
        if mid != self._subscribing:
            return
        refused = [str(r) for r in reasons if r.is_failure]
        if refused:  # the broker's access control: the service may not read the inputs
            log.error("MQTT broker %s refused the subscriptions: %s", self.where, refused)
            return
        # Online once the inputs are subscribed: what a house publishes from now on is taken.
        client.publish(self.topics.availability, ONLINE, qos=QOS, retain=True)
        with self._state:
            self._announced.clear()  # a broker restarted without persistence forgot them
        self.connections += 1
        self.connected.set()
        if self._down_logged or self.connections > 1:
            log.info("MQTT: connected to %s again", self.where)
        else:
            log.info("MQTT: connected to %s, inputs subscribed", self.where)
        self._down_logged = False
        if self.discovery is not None:
            self.ingress.hand_on_request(self.announce_all)

    def _on_connect_fail(self, client: mqtt.Client, userdata: Any) -> None:
        # paho does not pass the cause on: say what to check.
        why = "not reachable (check mqtt_url)"
        if self.endpoint.tls:
            why = "not reachable, or its certificate not trusted (check mqtt_url, mqtt_ca_file)"
        if why != self.refusal:  # once, until it connects
            log.warning("MQTT broker %s %s; retrying with back-off", self.where, why)
        self.refusal = why

    def _on_disconnect(
        self,
        client: mqtt.Client,
        userdata: Any,
        flags: Any,
        reason: ReasonCode,
        properties: Properties | None,
    ) -> None:
        was = self.connected.is_set()
        self.connected.clear()
        if was and not self._down_logged and not self._closing:
            self._down_logged = True
            log.warning(
                "MQTT: lost the broker %s (%s); reconnecting, steps go on unpublished",
                self.where,
                reason,
            )

    def _on_message(self, client: mqtt.Client, userdata: Any, message: mqtt.MQTTMessage) -> None:
        kind = self.topics.kind_of(message.topic)
        if kind is not None:
            self.ingress.hand_on("mqtt", kind, message.topic, bytes(message.payload))

    # Worker threads.
    def _publish(
        self, topic: str, payload: str, *, retain: bool = False, expiry_s: int | None = None
    ) -> None:
        properties = None
        if expiry_s is not None:
            properties = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
            properties.MessageExpiryInterval = expiry_s
        info = self.client.publish(topic, payload, qos=QOS, retain=retain, properties=properties)
        if info.rc != mqtt.MQTT_ERR_SUCCESS:
            raise ConnectionError(f"MQTT publish on {topic}: {mqtt.error_string(info.rc)}")

    def announce_all(self) -> None:
        """Every house's discovery configs (after a connection: the broker may have lost them)."""
        with self.sessions() as db:
            houses = [(h.id, h.command) for h in db.query(House).all()]
        for house_id, command in houses:
            self.announce(house_id, command)

    def announce(self, house_id: str, command: str) -> None:
        """The discovery configs of ``house_id``, unless sent already for its ``command``."""
        if self.discovery is None or not self.connected.is_set():
            return
        with self._state:
            if self._announced.get(house_id) == command:
                return
            self._announced[house_id] = command
        configs = discovery_configs(self.topics, self.discovery, house_id, command)
        for topic, payload in configs.items():
            self._publish(topic, payload, retain=True)

    def publish_step(self, result: StepResult) -> None:
        """The step's signed command, its plan, the house's status and state (worker thread).

        A step taken while the broker is away is not published, now or later.
        """
        if not self.connected.is_set():
            self.unpublished += 1
            log.log(
                logging.WARNING if self.unpublished == 1 else logging.DEBUG,
                "house %s, slot %s: stepped while the MQTT broker is away (%d so far); "
                "its command is stored, not published",
                result.house_id,
                format_time(result.slot_s),
                self.unpublished,
            )
            return
        house_id = result.house_id
        if result.command is not None:
            command = self.ingress.signed(result.command)
            self._publish(
                self.topics.of(house_id, "command"),
                command.model_dump_json(),
                expiry_s=self._expiry_s(int(command.valid_until.timestamp())),
            )
        if result.plan is not None:
            self._publish(self.topics.of(house_id, "plan"), json.dumps(result.plan))
        with self.sessions() as db:
            house = db.get(House, house_id)
            if house is None:  # removed meanwhile
                return
            status = {**house_status(db, house), "dropped": self.ingress.dropped_of(house_id)}
            state = self._state_of(result, house, energy_today_kwh(db, house, result.slot_s))
            command_kind = house.command
        self.announce(house_id, command_kind)
        self._publish(self.topics.of(house_id, "status"), json.dumps(status), retain=True)
        self._publish(self.topics.of(house_id, "state"), json.dumps(state), retain=True)

    def _expiry_s(self, valid_until_s: int) -> int | None:
        """Seconds until ``valid_until`` on the wall clock; None under the simulated one."""
        if self.clock is None:
            return None
        return max(1, valid_until_s - int(self.clock.now()))

    @staticmethod
    def _state_of(result: StepResult, house: House, energy_kwh: float) -> dict[str, Any]:
        decision = result.decision
        command = result.command
        return {
            "house": result.house_id,
            "slot": format_time(result.slot_s),
            "mode": house.mode,
            "q_heat_w": None if command is None else command.q_heat_w,
            "setpoint_c": None if command is None else command.setpoint_c,
            "plan_status": decision.status,
            "error_s": decision.error_s,
            "energy_today_kwh": round(energy_kwh, 3),
            "active_version": house.active_version,
        }
