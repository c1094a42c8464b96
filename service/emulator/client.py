"""The simulated house as a client of the running service, over Zenoh.

Each slot, in simulated time: publish the readings at the slot's start
(with the previous slot's sample completed by the power actually applied),
wait for the gateway's actuation of this slot on ``{prefix}/{house}/actuator``
(or its time-out), heat the EnergyPlus house with it for the slot, repeat.
Every 16 slots it publishes the weather forecast of the next 48 h. The
chain therefore runs as fast as it can and stays deterministic.

When no actuation comes within ``timeout_s`` (no gateway, or a dead one),
the radiators' own thermostat heats the slot, on-off at the band's lower
limit (+1 K), with the source ``local``: what an electric radiator does
when its controller is gone.

With ``prices``, the house publishes them on ``{prefix}/{house}/prices`` as a
day-ahead market would (:func:`~service.core.prices.known_until_s`): what
is known at the start, then each day's next day from ``price_publish_hour``
local time, before that slot's readings (a client fetching the market's
prices for the house does the same).

With ``warmup_h``, the house's own PI thermostat keeps the radiators for
its first hours, as in the paper's initialisation: the chain runs all the
same (the service steps, the gateway actuates), but the power applied and
reported is the thermostat's, with the source ``warmup``.
"""

from __future__ import annotations

import json
import logging
import queue
import time
from collections import Counter
from datetime import date, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from service.bus.zenoh_bus import make_config
from service.core.comfort import ComfortSchedule
from service.core.local_control import OnOffThermostat, PIController
from service.core.plant import Measurement
from service.core.prices import PUBLISH_HOUR, PriceSeries, known_until_s
from service.emulator.house import HouseSpec
from service.emulator.plant import EnergyPlusPlant
from service.io.timeseries import parse_time
from service.schemas.common import from_s

log = logging.getLogger(__name__)


def _sample(m: Measurement, q_heat_w: float | None) -> dict[str, Any]:
    return {
        "time": from_s(m.time_s).isoformat(),
        # Whole floats (JSON carries them exactly): the service sees what the in-process loop
        # sees, so that the experiment's two paths can agree.
        "t_in_c": m.t_in_c,
        "t_out_c": m.t_out_c,
        "ghi_wm2": max(m.ghi_wm2, 0.0),
        "q_int_w": m.q_int_w,
        "q_heat_w": q_heat_w,
    }


def _price_rows(prices: PriceSeries, start_s: int | None, end_s: int) -> list[dict[str, Any]]:
    """The rows of ``prices`` whose time lies in ``[start_s, end_s)`` (from the first)."""
    inside = prices.time_s < end_s
    if start_s is not None:
        inside &= prices.time_s >= start_s
    return [
        {"time": from_s(int(t)).isoformat(), "price_per_kwh": float(p)}
        for t, p in zip(prices.time_s[inside], prices.price_per_kwh[inside], strict=True)
    ]


def run_external_house(
    house: str,
    epw: Path,
    start: date,
    days: int,
    *,
    connect: list[str],
    mode: str = "peer",
    zenoh_config: Path | None = None,
    prefix: str = "heatmpc",
    timeout_s: float = 20.0,
    warmup_h: float = 0.0,
    stats_path: Path | None = None,
    progress: bool = False,
    prices: PriceSeries | None = None,
    price_publish_hour: int = PUBLISH_HOUR,
    spec: HouseSpec | None = None,
) -> dict[str, Any]:
    from tqdm import tqdm

    plant = EnergyPlusPlant(epw, start, start + timedelta(days=days - 1), spec=spec)
    thermostat = PIController(q_max_w=plant.spec.q_max_w)
    warmup_slots, integral_kh = round(warmup_h * 4), 0.0
    radiator, heating = OnOffThermostat(), False
    schedule = ComfortSchedule()
    timeline: list[list[Any]] = []  # [source, slots] runs, in order
    actuations: queue.Queue[dict[str, Any]] = queue.Queue()
    sources: Counter[str] = Counter()
    timeouts = 0
    started = time.perf_counter()
    try:
        with zenoh.open(make_config(mode, connect=connect, file=zenoh_config)) as session:
            base = f"{prefix}/{house}"
            session.declare_subscriber(
                f"{base}/actuator", lambda s: actuations.put(json.loads(s.payload.to_bytes()))
            )
            block = zenoh.CongestionControl.BLOCK
            measurements = session.declare_publisher(
                f"{base}/measurements", congestion_control=block
            )
            forecasts = session.declare_publisher(f"{base}/forecast", congestion_control=block)
            price_feed = session.declare_publisher(f"{base}/prices", congestion_control=block)
            published_until: int | None = None
            time.sleep(1.0)  # let the peers find each other
            previous: dict[str, Any] | None = None
            # The bar shows only on a terminal (tqdm's disable=None), never in a log file.
            slots = tqdm(range(days * 96), unit="slot", disable=None if progress else True)
            for k in slots:
                m = plant.measure()
                if k % 16 == 0:
                    f = plant.forecast(m.time_s, 192)
                    points = [
                        {
                            "time": from_s(int(t)).isoformat(),
                            "t_out_c": float(a),
                            "ghi_wm2": max(float(g), 0.0),
                            "q_int_w": float(q),
                        }
                        for t, a, g, q in zip(
                            f.time_s,
                            f.t_out_c,
                            f.ghi_wm2,
                            f.q_int_w if f.q_int_w is not None else plant.q_int_w(f.time_s),
                            strict=True,
                        )
                    ]
                    forecasts.put(json.dumps({"house": house, "forecast": points}))
                if prices is not None:
                    until = known_until_s(m.time_s, plant.time_zone, price_publish_hour)
                    if published_until is None or until > published_until:
                        # First, from the price in force at the start on: a day at a time.
                        since = published_until
                        if since is None:
                            first = int(np.searchsorted(prices.time_s, plant.start_s, "right"))
                            since = int(prices.time_s[max(0, first - 1)])
                        rows = _price_rows(prices, since, until)
                        if rows:
                            price_feed.put(json.dumps({"house": house, "prices": rows}))
                        published_until = until
                samples = [previous] if previous else []
                samples.append(_sample(m, None))
                measurements.put(json.dumps({"house": house, "samples": samples}))
                low = float(schedule.band(np.array([m.time_s]), plant.time_zone)[0][0])
                power, source = 0.0, "local"
                deadline = time.monotonic() + timeout_s
                while time.monotonic() < deadline:
                    try:
                        actuation = actuations.get(timeout=max(deadline - time.monotonic(), 0.01))
                    except queue.Empty:
                        break
                    if parse_time(actuation["slot"]) == m.time_s:
                        power, source = float(actuation["q_heat_w"]), str(actuation["source"])
                        break
                if source == "local":
                    timeouts += 1
                    heating = radiator.step(heating, m.t_in_c, low)
                    power = plant.spec.q_max_w if heating else 0.0
                if k < warmup_slots:
                    power, integral_kh = thermostat.step(integral_kh, m.t_in_c, low, 0.25)
                    source = "warmup"
                sources[source] += 1
                if timeline and timeline[-1][0] == source:
                    timeline[-1][1] += 1
                else:
                    timeline.append([source, 1])
                applied = plant.apply(power)
                previous = _sample(m, applied)
            if previous:
                measurements.put(json.dumps({"house": house, "samples": [previous]}))
                time.sleep(0.5)
    finally:
        plant.close()
    stats = {
        "start": from_s(plant.start_s).isoformat(),
        "slots": days * 96,
        "sources": dict(sources),
        "commands_applied": sources.get("command", 0) + sources.get("setpoint", 0),
        "timeouts": timeouts,
        "timeline": timeline,
        "energy_kwh": plant.applied_kwh,
        "wall_s": time.perf_counter() - started,
    }
    if stats_path is not None:
        stats_path.write_text(json.dumps(stats) + "\n", encoding="utf-8")
    return stats
