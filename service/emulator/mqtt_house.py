"""The simulated house as zigbee2mqtt devices on a broker: a sensor, a meter, a TRV.

Each slot, in simulated time: publish the readings at the slot's start as zigbee2mqtt
devices do (``zigbee2mqtt/{house}_sensor`` ``{"temperature": …}``, the outdoor sensor,
the heating's meter with the slot before's mean ``power``, and the TRV's own state,
retained), every four hours the weather forecast on ``{prefix}/{house}/forecast`` (as a
weather provider would), then the slot's time on the clock topic; wait until the bridge
says it served the slot (``{prefix}/{house}/bridge``) or ``timeout_s``; then heat the
EnergyPlus house for the slot as the TRV does: its own PI towards the last setpoint it was
sent on ``zigbee2mqtt/{house}_trv/set``. heatmpc reaches the radiators only through the
broker.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections import Counter
from datetime import date, timedelta
from pathlib import Path
from typing import Any

from service.bus.mqtt_bus import make_client
from service.core.local_control import setpoint_follower
from service.emulator.house import HouseSpec
from service.emulator.plant import EnergyPlusPlant
from service.schemas.common import from_s
from service.settings import mqtt_endpoint

log = logging.getLogger(__name__)

QOS = 1


def topics(house: str, prefix: str = "heatmpc") -> dict[str, str]:
    """The house's topics on the broker, by what they carry."""
    return {
        "sensor": f"zigbee2mqtt/{house}_sensor",
        "outdoor": f"zigbee2mqtt/{house}_outdoor",
        "meter": f"zigbee2mqtt/{house}_meter",
        "trv": f"zigbee2mqtt/{house}_trv",
        "trv_set": f"zigbee2mqtt/{house}_trv/set",
        "clock": f"{prefix}/{house}/clock",
        "bridge": f"{prefix}/{house}/bridge",
        "availability": f"{prefix}/{house}/bridge/availability",
        "forecast": f"{prefix}/{house}/forecast",
    }


def run_mqtt_house(
    house: str,
    epw: Path,
    start: date,
    days: int,
    *,
    broker_url: str,
    username: str | None = None,
    password: str | None = None,
    prefix: str = "heatmpc",
    timeout_s: float = 30.0,
    own_setpoint_c: float = 20.0,
    stats_path: Path | None = None,
    spec: HouseSpec | None = None,
) -> dict[str, Any]:
    """Run the house ``days`` days through the broker; its stats (also to ``stats_path``)."""
    names = topics(house, prefix)
    plant = EnergyPlusPlant(epw, start, start + timedelta(days=days - 1), spec=spec)
    trv = setpoint_follower(plant.spec.q_max_w)
    setpoint, integral_kh, applied_w = own_setpoint_c, 0.0, 0.0
    setpoints: queue.Queue[float] = queue.Queue()
    served: queue.Queue[dict[str, Any]] = queue.Queue()
    sources: Counter[str] = Counter()
    timeouts = 0
    started = time.perf_counter()

    def on_message(client: Any, userdata: Any, message: Any) -> None:
        if message.topic == names["availability"]:
            if message.payload == b"online":
                bridge_online.set()
            return
        try:
            document = json.loads(message.payload)
        except ValueError:
            return
        if not isinstance(document, dict):
            return
        if message.topic == names["trv_set"] and "current_heating_setpoint" in document:
            value = document["current_heating_setpoint"]
            if isinstance(value, int | float):
                setpoints.put(float(value))
        elif message.topic == names["bridge"]:
            served.put(document)

    client = make_client(
        broker_url, client_id=f"house-{house}", username=username, password=password
    )
    client.on_message = on_message
    bridge_online = threading.Event()

    def on_connect(client: Any, *_: Any) -> None:
        for topic in (names["trv_set"], names["bridge"], names["availability"]):
            client.subscribe(topic, QOS)

    client.on_connect = on_connect
    endpoint = mqtt_endpoint(broker_url)
    client.connect(endpoint.host, endpoint.port)
    client.loop_start()

    def publish(topic: str, document: Any, *, retain: bool = False) -> None:
        text = document if isinstance(document, str) else json.dumps(document)
        client.publish(topic, text, QOS, retain=retain).wait_for_publish(10)

    try:
        if not bridge_online.wait(timeout_s):  # its will says "offline"; its start, "online"
            log.warning("no bridge online on %s: the slots go on without", names["availability"])
        publish(names["trv"], {"current_heating_setpoint": setpoint}, retain=True)
        time.sleep(0.5)  # the bridge takes the TRV's state as the user's own setting
        for k in range(days * 96):
            m = plant.measure()
            slot = from_s(m.time_s).isoformat()
            while not setpoints.empty():
                setpoint = setpoints.get_nowait()
            publish(names["sensor"], {"temperature": round(m.t_in_c, 3), "humidity": 40})
            publish(names["outdoor"], {"temperature": round(m.t_out_c, 3)})
            publish(names["meter"], {"power": applied_w})
            state = {"current_heating_setpoint": setpoint, "local_temperature": round(m.t_in_c, 2)}
            publish(names["trv"], state, retain=True)
            if k % 16 == 0:
                ahead = plant.forecast(m.time_s, 192)
                points = [
                    {
                        "time": from_s(int(t)).isoformat(),
                        "t_out_c": float(a),
                        "ghi_wm2": max(float(g), 0.0),
                    }
                    for t, a, g in zip(ahead.time_s, ahead.t_out_c, ahead.ghi_wm2, strict=True)
                ]
                publish(names["forecast"], {"house": house, "forecast": points})
            publish(names["clock"], slot)
            source = _wait_served(served, slot, timeout_s)
            if source is None:
                timeouts += 1
                source = "no bridge"
            while not setpoints.empty():
                setpoint = setpoints.get_nowait()
            sources[source] += 1
            power, integral_kh = trv.step(integral_kh, m.t_in_c, setpoint, 0.25)
            applied_w = plant.apply(power)
        publish(names["meter"], {"power": applied_w})
    finally:
        plant.close()
        client.loop_stop()
        client.disconnect()
    stats = {
        "start": from_s(plant.start_s).isoformat(),
        "slots": days * 96,
        "sources": dict(sources),
        "commands_applied": sum(sources[s] for s in ("command", "setpoint", "manual")),
        "timeouts": timeouts,
        "energy_kwh": plant.applied_kwh,
        "wall_s": time.perf_counter() - started,
    }
    if stats_path is not None:
        stats_path.write_text(json.dumps(stats) + "\n", encoding="utf-8")
    return stats


def _wait_served(served: queue.Queue[dict[str, Any]], slot: str, timeout_s: float) -> str | None:
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            document = served.get(timeout=remaining)
        except queue.Empty:
            return None
        if document.get("slot") == slot:
            return str(document.get("source"))
    return None
