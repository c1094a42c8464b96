"""``heatmpc demo``: the service, the gateway and the simulated house as separate processes.

On loopback, as in a house: ``heatmpc serve`` (sim clock, SQLite in the work
folder, an API token, Zenoh listening), ``heatmpc gateway`` and ``heatmpc
emulate --mode external`` (the EnergyPlus house) as Zenoh peers. The house
gets a week of history and an initial model identified from it (a PRBS
week of the same emulator); then the three run N days together and the
demo prints what happened, from the service's own REST API.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from datetime import UTC, date, datetime, timedelta
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

import httpx
import numpy as np

from service.bridge.ha_instance import (
    MARKER,
    HomeAssistantInstance,
    HouseEntities,
    default_venv,
    venv_python,
)
from service.bus.commands import KEY_ENV
from service.bus.signing import house_key
from service.core.comfort import ComfortSchedule
from service.core.identify import identify
from service.core.mpc import discomfort_kh
from service.core.prices import PriceSeries
from service.emulator.epw import read_epw
from service.emulator.house import HouseSpec
from service.emulator.plant import EnergyPlusPlant, emulate, prbs_controller
from service.io.params_json import params_to_dict
from service.io.timeseries import parse_time
from service.ports import free_port as free_port  # the demo's processes and its callers'
from service.schemas.common import from_s

HOUSE = "demo"
# Mid-January: the heart of the heating season on the weather file (a typical year), so a
# first run shows the house heating; the week before it is the history of the first model.
START = date(2025, 1, 15)


def sample_rows(series: Any) -> list[dict[str, Any]]:
    """A :class:`~service.core.series.Series` as the samples of a REST batch or Zenoh message."""
    rows = []
    for k in range(len(series)):
        t_in = float(series.t_in_c[k])
        rows.append(
            {
                "time": from_s(int(series.time_s[k])).isoformat(),
                "t_in_c": t_in if math.isfinite(t_in) else None,
                "t_out_c": float(series.t_out_c[k]),
                "ghi_wm2": max(float(series.ghi_wm2[k]), 0.0),
                "q_heat_w": float(series.q_heat_w[k]),
                "q_int_w": float(series.q_int_w[k]),
            }
        )
    return rows


def price_bodies(time_s: Any, price_per_kwh: Any) -> list[dict[str, Any]]:
    """A price series (a :class:`~service.core.prices.PriceSeries`'s arrays) as the bodies of
    ``PUT …/prices``, each within a batch's month: what the demo and the experiment send."""
    bodies: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    first = None
    for t, p in zip(time_s, price_per_kwh, strict=True):
        if first is not None and int(t) - first >= 30 * 86400:
            bodies.append({"prices": rows})
            rows, first = [], None
        first = int(t) if first is None else first
        rows.append({"time": from_s(int(t)).isoformat(), "price_per_kwh": float(p)})
    if rows:
        bodies.append({"prices": rows})
    return bodies


def _heatmpc() -> str:
    return str(Path(sys.executable).parent / "heatmpc")


class Processes:
    """Child ``heatmpc`` processes, each logging to ``{workdir}/{name}.log``, stopped on exit."""

    def __init__(self, workdir: Path):
        self.workdir = workdir
        self.children: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, args: list[str], env: dict[str, str] | None = None) -> None:
        """Start ``heatmpc args`` as ``name``; a restarted one appends to the same log."""
        log = open(self.log(name), "ab")  # noqa: SIM115 - the child keeps it
        self.children[name] = subprocess.Popen(
            [_heatmpc(), *args], stdout=log, stderr=log, env={**os.environ, **(env or {})}
        )

    def terminate(self, name: str, timeout_s: float = 30.0) -> None:
        """SIGTERM ``name`` and wait for it to end, as ``docker stop`` would."""
        self.children[name].send_signal(signal.SIGTERM)
        self.children[name].wait(timeout_s)

    def kill(self, name: str) -> None:
        """SIGKILL ``name``, as a power cut or the OOM killer would."""
        self.children[name].kill()
        self.children[name].wait(10)

    def wait_for(
        self, names: list[str], timeout_s: float, tick: Callable[[], None] | None = None
    ) -> None:
        """Until the children ``names`` have ended well; any other one ending is an error.

        ``tick`` is called about twice a second meanwhile (to show progress).
        """
        deadline = time.monotonic() + timeout_s
        while any(self.children[name].poll() is None for name in names):
            if tick is not None:
                tick()
            for name, child in self.children.items():
                if name not in names and child.poll() is not None:
                    raise RuntimeError(f"{name} stopped early: see {self.log(name)}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"took longer than {timeout_s:.0f} s: see {self.workdir}")
            time.sleep(0.5)
        for name in names:
            if self.children[name].returncode != 0:
                raise RuntimeError(f"{name} failed: see {self.log(name)}")

    def log(self, name: str) -> Path:
        return self.workdir / f"{name}.log"

    def stop(self) -> None:
        for process in self.children.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in self.children.values():
            try:
                process.wait(15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(5)


class Chain(Processes):
    """The processes of a deployment on loopback: service, gateways, simulated houses.

    With ``router``, a Zenoh router and every other process its client (the
    compose topology); without, the service listens and the others are its
    peers. The service's database at ``db_url`` (SQLite in ``workdir`` by
    default), an API token and a command secret of its own; each gateway
    holds its house's command key.
    """

    def __init__(self, workdir: Path, *, router: bool = False, db_url: str | None = None):
        super().__init__(workdir)
        self.router = router
        self.db_url = db_url or f"sqlite:///{workdir / 'heatmpc.db'}"
        self.token = secrets.token_hex(16)
        self.secret = secrets.token_hex(32)
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.zenoh = ["--zenoh-mode", "client" if router else "peer", "--connect", self.endpoint]

    def start_router(self, *options: str) -> None:
        """``heatmpc router`` on the chain's endpoint, once it accepts connections."""
        self.start("router", ["router", "--listen", self.endpoint, *options])
        host, port = self.endpoint.split("/", 1)[1].rsplit(":", 1)  # tcp/ or tls/
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            self._alive("router")
            try:
                socket.create_connection((host, int(port)), timeout=1).close()
                return
            except OSError:
                time.sleep(0.1)
        raise RuntimeError(f"no router on {self.endpoint}: see {self.log('router')}")

    def _alive(self, name: str) -> None:
        if self.children[name].poll() is not None:
            raise RuntimeError(f"{name} stopped: see {self.log(name)}")

    def start_service(
        self,
        *options: str,
        bus: bool = True,
        zenoh_on: bool = True,
        env: dict[str, str] | None = None,
    ) -> httpx.Client:
        """``heatmpc serve`` in sim clock, once it answers (with ``bus``, connected); a client.

        The client carries the write token. Without ``zenoh_on``, the service has no bus (its
        houses reach it over REST alone).
        """
        if not zenoh_on:
            zenoh, bus = ["--no-zenoh"], False
        elif self.router:
            zenoh = ["--zenoh-mode", "client", "--zenoh-connect", self.endpoint]
        else:
            zenoh = ["--zenoh-listen", self.endpoint]
        self.start(
            "service",
            [
                "serve",
                "--clock",
                "sim",
                "--db",
                self.db_url,
                "--port",
                str(self.port),
                *zenoh,
                *options,
            ],
            env={
                "HEATMPC_API_TOKEN": self.token,
                "HEATMPC_COMMAND_SECRET": self.secret,
                **(env or {}),
            },
        )
        client = httpx.Client(
            base_url=f"http://127.0.0.1:{self.port}",
            headers={"Authorization": f"Bearer {self.token}"},
            timeout=120,
        )
        wait_healthy(client, bus=bus, alive=lambda: self._alive("service"))
        return client

    def start_gateway(self, house: str, *options: str, name: str = "gateway") -> None:
        key = house_key(self.secret.encode(), house).hex()
        self.start(name, ["gateway", "--house", house, *self.zenoh, *options], {KEY_ENV: key})

    def start_house(
        self, house: str, epw: Path, start: date, days: int, *options: str, name: str = "house"
    ) -> None:
        """The EnergyPlus house of ``house`` in external mode."""
        self.start(
            name,
            [
                "emulate",
                "--mode",
                "external",
                "--house",
                house,
                "--start",
                start.isoformat(),
                "--days",
                str(days),
                "--epw",
                str(epw),
                *self.zenoh,
                *options,
            ],
        )


def prepare_house(client: httpx.Client, house: str, epw: Path, start: date) -> None:
    """Create ``house`` in the service with a week of history and a first model.

    Both come from the emulator itself: a safety-limited PRBS week before
    ``start``, identified with the core. An existing house is left as it is.
    """
    if client.get(f"/api/v1/houses/{house}").status_code == 200:
        return
    plant = EnergyPlusPlant(epw, start - timedelta(days=7), start - timedelta(days=1))
    try:
        history = emulate(plant, prbs_controller(plant.start_s))
    finally:
        plant.close()
    model = identify(history, seed=0)
    new = {"id": house, "mode": "mpc", "strategy": "full", "error_mode": "open_loop"}
    client.post("/api/v1/houses", json=new).raise_for_status()
    first_model = {**params_to_dict(model.params), "fit": model.fit.as_dict()}
    client.post(f"/api/v1/houses/{house}/parameter-sets", json=first_model).raise_for_status()
    body = {"samples": sample_rows(history)}
    client.post(f"/api/v1/houses/{house}/samples", json=body).raise_for_status()


def put_prices(client: httpx.Client, house: str, prices: PriceSeries) -> None:
    """The house's prices into the service, over REST, a month a request."""
    for body in price_bodies(prices.time_s, prices.price_per_kwh):
        client.put(f"/api/v1/houses/{house}/prices", json=body).raise_for_status()


def run_demo(
    days: int,
    workdir: Path,
    epw: Path,
    *,
    start: date = START,
    router: bool = False,
    progress: bool = True,
    prices: PriceSeries | None = None,
) -> dict[str, Any]:
    """The demo from ``start``; with ``router`` every process is a Zenoh client of a router.

    With ``prices`` the house's prices are put into the service over REST
    before the run (``PUT …/prices``, a month a request): the MPC plans for
    cost where they are known.

    With ``progress``, a bar on stderr counts the slots stepped (tqdm: off
    by itself when stderr is not a terminal). The run's figure is written
    to ``{workdir}/demo.png`` (and ``.svg``).
    """
    _afresh(workdir)
    chain = Chain(workdir, router=router)
    started = time.perf_counter()
    try:
        if router:
            chain.start_router()
        client = chain.start_service()
        if progress and sys.stderr.isatty():
            print("the house: a week of history and a first model ...", file=sys.stderr)
        prepare_house(client, HOUSE, epw, start)
        if prices is not None:
            put_prices(client, HOUSE, prices)
        chain.start_gateway(HOUSE, "--idle-exit-s", "120")
        chain.start_house(HOUSE, epw, start, days, "--stats", str(workdir / "house_stats.json"))
        first_s = run_start_s(epw, start)
        with SlotProgress(client, HOUSE, first_s, days * 96, enabled=progress) as bar:
            chain.wait_for(["house"], timeout_s=120 + days * 120, tick=bar.update)
        wait_stored(client, HOUSE, json.loads((workdir / "house_stats.json").read_text()))
        kpis = _kpis(client, workdir, days)
        if prices is not None:
            kpis["cost"] = _cost(client, workdir, days)
        kpis["figure"] = str(write_figure(client, workdir, days))
    finally:
        chain.stop()
    kpis["wall_s"] = time.perf_counter() - started
    kpis["errors"] = _errors(workdir)
    return kpis


def run_ha_demo(
    days: int,
    workdir: Path,
    epw: Path,
    *,
    start: date = START,
    device: str = "climate",
    ha_venv: Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """The demo through a real Home Assistant: the house's entities there, the bridge between.

    Home Assistant (installed in ``ha_venv``: ``python -m service.bridge.ha_instance install``)
    runs with a configuration written here: the house's sensors (set by the simulated house),
    its heater (``generic_thermostat`` switching an ``input_boolean`` for ``device="climate"``,
    an ``input_number`` in W for ``"number"``) and a weather entity. ``heatmpc serve`` (sim
    clock, REST only), ``heatmpc ha`` and ``heatmpc emulate --mode ha`` run as processes; the
    only way from the service to the radiators is Home Assistant.
    """
    venv = ha_venv or default_venv()
    if not (venv / MARKER).exists():
        raise RuntimeError(
            f"Home Assistant is not installed in {venv}: "
            f"python -m service.bridge.ha_instance install --venv {venv} (about 4 min)"
        )
    _afresh(workdir)
    chain = Chain(workdir)
    entities = HouseEntities(HOUSE, q_max_w=HouseSpec().q_max_w)
    ha = HomeAssistantInstance(venv_python(venv), workdir / "homeassistant", free_port())
    started = time.perf_counter()
    try:
        ha.write_config([entities])
        ha.start()
        ha_token = ha.onboard()
        client = chain.start_service(zenoh_on=False)
        command = "setpoint" if device == "climate" else "power"
        key_file = _bridged_house(chain, client, epw, start, command, progress)
        config = workdir / "bridge.toml"
        config.write_text(
            bridge_toml(f"http://127.0.0.1:{chain.port}", ha.url, key_file, entities, device),
            encoding="utf-8",
        )
        env = {"HA_TOKEN": ha_token, "HEATMPC_API_TOKEN": chain.token}
        chain.start("bridge", ["ha", "--config", str(config), "--idle-exit-s", "120"], env)
        stats_path = workdir / "house_stats.json"
        chain.start(
            "house",
            [
                *("emulate", "--mode", "ha", "--house", HOUSE, "--device", device),
                *("--start", start.isoformat(), "--days", str(days), "--epw", str(epw)),
                *("--ha-url", ha.url, "--stats", str(stats_path)),
            ],
            env,
        )
        kpis = _bridged_run(chain, client, epw, start, days, progress)
        kpis.update(via="ha", device=device)
    finally:
        chain.stop()
        ha.stop()
    kpis["wall_s"] = time.perf_counter() - started
    kpis["errors"] = _errors(workdir)
    return kpis


def run_mqtt_demo(
    days: int, workdir: Path, epw: Path, *, start: date = START, progress: bool = True
) -> dict[str, Any]:
    """The demo on an MQTT broker: the house as zigbee2mqtt devices, the bridge between.

    Debian's Mosquitto with a login of its own; ``heatmpc serve`` (sim clock, its MQTT bus
    on the broker), ``heatmpc mqtt`` and ``heatmpc emulate --mode mqtt`` as processes. The
    house's radiators are a TRV that heats to the last setpoint it was sent on its
    zigbee2mqtt topic; the service reaches it only through the broker and the bridge.
    """
    from service.emulator.broker import Mosquitto

    _afresh(workdir)
    chain = Chain(workdir)
    broker = Mosquitto(workdir / "mosquitto")
    started = time.perf_counter()
    try:
        broker.start()
        login = {"HEATMPC_MQTT_USERNAME": broker.username, "HEATMPC_MQTT_PASSWORD": broker.password}
        client = chain.start_service("--mqtt-url", broker.url, zenoh_on=False, env=login)
        key_file = _bridged_house(chain, client, epw, start, "setpoint", progress)
        config = workdir / "bridge.toml"
        config.write_text(mqtt_bridge_toml(broker.url, broker.username, key_file), encoding="utf-8")
        env = {"MQTT_PASSWORD": broker.password}
        chain.start("bridge", ["mqtt", "--config", str(config), "--idle-exit-s", "120"], env)
        stats_path = workdir / "house_stats.json"
        chain.start(
            "house",
            [
                *("emulate", "--mode", "mqtt", "--house", HOUSE, "--broker-url", broker.url),
                *("--mqtt-username", broker.username),
                *("--start", start.isoformat(), "--days", str(days), "--epw", str(epw)),
                *("--stats", str(stats_path)),
            ],
            env,
        )
        kpis = _bridged_run(chain, client, epw, start, days, progress)
        kpis.update(via="mqtt", device="climate")
    finally:
        chain.stop()
        broker.stop()
    kpis["wall_s"] = time.perf_counter() - started
    kpis["errors"] = _errors(workdir)
    return kpis


def _afresh(workdir: Path) -> None:
    """The work folder of a new demo run: its database and logs of a run before gone; a
    SIGTERM (a cancelled job, docker stop) unwinds like Ctrl-C, so children are stopped."""
    workdir.mkdir(parents=True, exist_ok=True)
    for old in [*workdir.glob("heatmpc.db*"), *workdir.glob("*.log")]:
        old.unlink()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))


def _bridged_house(
    chain: Chain, client: httpx.Client, epw: Path, start: date, command: str, progress: bool
) -> Path:
    """The demo's house in the service (history, first model, its ``command`` setting) for a
    bridge; the file of its command key, as ``heatmpc gateway-key`` prints it."""
    if progress and sys.stderr.isatty():
        print("the house: a week of history and a first model ...", file=sys.stderr)
    prepare_house(client, HOUSE, epw, start)
    client.patch(f"/api/v1/houses/{HOUSE}", json={"command": command}).raise_for_status()
    key_file = chain.workdir / f"{HOUSE}.key"
    key_file.write_text(house_key(chain.secret.encode(), HOUSE).hex(), encoding="utf-8")
    return key_file


def _bridged_run(
    chain: Chain, client: httpx.Client, epw: Path, start: date, days: int, progress: bool
) -> dict[str, Any]:
    """A bridged house's run to its end, its bridge stopped (it sends the last slot's heat
    and hands the device back), then the run's KPIs and figure."""
    first_s = run_start_s(epw, start)
    with SlotProgress(client, HOUSE, first_s, days * 96, enabled=progress) as bar:
        chain.wait_for(["house"], timeout_s=120 + days * 240, tick=bar.update)
    chain.terminate("bridge")
    wait_stored(client, HOUSE, json.loads((chain.workdir / "house_stats.json").read_text()))
    kpis = _kpis(client, chain.workdir, days)
    kpis["figure"] = str(write_figure(client, chain.workdir, days))
    return kpis


def mqtt_bridge_toml(broker_url: str, username: str, key_file: Path) -> str:
    """The MQTT bridge's file for the demo's house: a zigbee2mqtt sensor, meter and TRV."""
    from service.emulator.mqtt_house import topics

    names = topics(HOUSE)
    return f"""[broker]
url = {json.dumps(broker_url)}
username = {json.dumps(username)}
password_env = "MQTT_PASSWORD"

[service]
house = {json.dumps(HOUSE)}
key_file = {json.dumps(str(key_file))}

[sensors]
indoor = [{{ topic = {json.dumps(names["sensor"])}, field = "temperature" }}]
outdoor = {{ topic = {json.dumps(names["outdoor"])}, field = "temperature" }}
power = {{ topic = {json.dumps(names["meter"])}, field = "power" }}

[device]
kind = "climate"
template = "zigbee2mqtt"
name = {json.dumps(f"{HOUSE}_trv")}
q_max_w = {HouseSpec().q_max_w}

[simulation]
clock_topic = {json.dumps(names["clock"])}
"""


def bridge_toml(service_url: str, ha_url: str, key_file: Path, entities: Any, device: str) -> str:
    """The bridge's file for the demo's house: its entities in Home Assistant, its slots the
    simulated house's clock entity."""
    target = entities.climate if device == "climate" else entities.heater_power
    return f"""[service]
url = {json.dumps(service_url)}
house = {json.dumps(HOUSE)}
token_env = "HEATMPC_API_TOKEN"
key_file = {json.dumps(str(key_file))}

[home_assistant]
url = {json.dumps(ha_url)}
token_env = "HA_TOKEN"

[sensors]
indoor = [{json.dumps(entities.indoor)}]
outdoor = {json.dumps(entities.outdoor)}
weather = {json.dumps(entities.weather)}
power = {json.dumps(entities.power)}

[device]
kind = {json.dumps(device)}
entity = {json.dumps(target)}
q_max_w = {entities.q_max_w}

[simulation]
clock_entity = {json.dumps(entities.clock)}
"""


def run_start_s(epw: Path, start: date) -> int:
    """The emulated house's first slot: ``start``'s midnight in the weather's standard time."""
    midnight = datetime.combine(start, datetime.min.time(), UTC)
    return int(midnight.timestamp() - read_epw(epw).utc_offset_h * 3600)


class SlotProgress:
    """A progress bar of the slots the service has stepped, read from the house's status."""

    def __init__(
        self, client: httpx.Client, house: str, first_s: int, slots: int, *, enabled: bool
    ):
        from tqdm import tqdm

        self.client, self.house, self.first_s = client, house, first_s
        self.bar = tqdm(
            total=slots,
            unit="slot",
            desc="simulated slots",
            disable=None if enabled else True,  # None: off when stderr is not a terminal
            dynamic_ncols=True,
        )

    def update(self) -> None:
        if self.bar.disable:
            return
        try:
            last = self.client.get(f"/api/v1/houses/{self.house}/status").json()["last_slot"]
        except (httpx.HTTPError, KeyError, ValueError):
            return  # the bar waits for the next tick
        if last is not None:
            done = (parse_time(last) - self.first_s) // 900 + 1
            self.bar.update(max(0, min(done, int(self.bar.total)) - self.bar.n))

    def __enter__(self) -> SlotProgress:
        return self

    def __exit__(self, *_: object) -> None:
        self.bar.close()


def write_figure(client: httpx.Client, workdir: Path, days: int) -> Path:
    """``{workdir}/demo.png`` and ``.svg``: indoor against the band, heating, ErrorS, versions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.dates import DateFormatter

    begin, end = _run_span(workdir, days)
    params = {"start": from_s(begin).isoformat(), "end": from_s(end).isoformat()}
    steps = client.get(f"/api/v1/houses/{HOUSE}/steps", params={**params, "limit": 10000}).json()
    samples = client.get(f"/api/v1/houses/{HOUSE}/samples", params=params).json()
    versions = client.get(f"/api/v1/houses/{HOUSE}/parameter-sets").json()
    zone = ZoneInfo(client.get(f"/api/v1/houses/{HOUSE}").json()["time_zone"])
    time_s = np.array([parse_time(s["time"]) for s in samples], dtype=np.int64)
    when = [datetime.fromtimestamp(int(t), zone) for t in time_s]
    low, high = ComfortSchedule().band(time_s, zone.key)
    t_in = [np.nan if s["t_in_c"] is None else s["t_in_c"] for s in samples]
    q_kw = [(s["q_heat_w"] or 0.0) / 1000 for s in samples]
    step_at = [datetime.fromtimestamp(parse_time(s["slot"]), zone) for s in steps]
    error_s = [np.nan if s["error_s"] is None else s["error_s"] for s in steps]
    threshold = client.get(f"/api/v1/houses/{HOUSE}").json()["error_threshold_k"]

    fig, (ax_t, ax_q, ax_e) = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    ax_t.fill_between(when, low, high, step="post", color="tab:green", alpha=0.15, label="band")
    ax_t.plot(when, t_in, color="tab:red", lw=1.2, label="indoor")
    ax_t.set_ylabel("temperature (°C)")
    ax_q.step(when, q_kw, where="post", color="tab:orange", lw=1.0, label="heating applied")
    ax_q.set_ylabel("heating (kW)")
    ax_e.plot(step_at, error_s, color="tab:purple", lw=1.2, label="ErrorS")
    ax_e.axhline(threshold, color="tab:red", ls="--", lw=1.0, label="threshold")
    ax_e.set_ylabel("ErrorS (K)")
    for version in versions:
        made = version["training_end"]
        if made is None or not begin <= parse_time(made) <= end:
            continue
        moment = datetime.fromtimestamp(parse_time(made), zone)
        accepted = version["status"] == "accepted"
        for ax in (ax_t, ax_q, ax_e):
            ax.axvline(moment, color="tab:blue" if accepted else "tab:gray", ls=":", lw=1.0)
        ax_e.annotate(
            f"v{version['version']} {version['status']}",
            (moment, 1.0),
            xycoords=("data", "axes fraction"),
            rotation=90,
            va="top",
            ha="right",
            fontsize=8,
        )
    for ax in (ax_t, ax_q, ax_e):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    ax_e.set_xlabel(f"local time ({zone.key})")
    ax_e.xaxis.set_major_formatter(DateFormatter("%d %b %H:%M", tz=zone))  # type: ignore[no-untyped-call]
    fig.suptitle(f"heatmpc demo: {days} simulated days of house {HOUSE!r}")
    fig.tight_layout()
    path = workdir / "demo.png"
    fig.savefig(path, dpi=110)
    fig.savefig(path.with_suffix(".svg"))
    plt.close(fig)
    return path


def _run_span(workdir: Path, days: int) -> tuple[int, int]:
    """The run's first slot and its end (UTC seconds), from the house's own record."""
    stats = json.loads((workdir / "house_stats.json").read_text())
    begin = parse_time(stats["start"])
    return begin, begin + days * 86400


def wait_stored(client: httpx.Client, house: str, stats: dict[str, Any]) -> None:
    """Until the house's last slot is stored with the power applied (its last message)."""
    last = from_s(parse_time(stats["start"]) + (stats["slots"] - 1) * 900).isoformat()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        rows = client.get(f"/api/v1/houses/{house}/samples", params={"start": last}).json()
        if rows and rows[0]["q_heat_w"] is not None:
            return
        time.sleep(0.2)
    raise RuntimeError(f"the last sample of {house} did not reach the service")


def wait_healthy(
    client: httpx.Client, *, bus: bool = True, alive: Callable[[], None] | None = None
) -> None:
    """Until ``/health`` answers and (with ``bus``) the Zenoh session is open, or Zenoh off.

    ``alive`` raises if the server's process has stopped, so a server that
    could not start fails at once instead of at the deadline.
    """
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if alive is not None:
            alive()
        try:
            response = client.get("/health")
            if response.status_code == 200 and (
                not bus or response.json().get("zenoh") is not False
            ):
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise RuntimeError("heatmpc serve did not come up" + (" with its bus open" if bus else ""))


def _kpis(client: httpx.Client, workdir: Path, days: int) -> dict[str, Any]:
    stats = json.loads((workdir / "house_stats.json").read_text())
    begin, end = _run_span(workdir, days)
    params = {"start": from_s(begin).isoformat(), "end": from_s(end).isoformat()}
    steps = client.get(f"/api/v1/houses/{HOUSE}/steps", params={**params, "limit": 10000}).json()
    samples = client.get(f"/api/v1/houses/{HOUSE}/samples", params=params).json()
    versions = client.get(f"/api/v1/houses/{HOUSE}/parameter-sets").json()
    time_s = np.array([parse_time(s["time"]) for s in samples], dtype=np.int64)
    t_in = np.array([s["t_in_c"] for s in samples], dtype=float)
    q = np.array([s["q_heat_w"] or 0.0 for s in samples], dtype=float)
    low, high = ComfortSchedule().band(time_s, "Europe/Oslo")
    return {
        "days": days,
        "start": stats["start"],
        "control_steps": len(steps),
        "commands_applied": stats["commands_applied"],
        "slots": stats["slots"],
        "gateway_fallback_slots": stats["sources"].get("fallback", 0),
        "energy_kwh": float(q.sum() * 0.25 / 1000),
        "discomfort_kh": discomfort_kh(t_in, low, high, 0.25),
        "parameter_updates": sum(
            v["status"] == "accepted" and v["trigger"] == "error_s" for v in versions
        ),
        "workdir": str(workdir),
    }


def _cost(client: httpx.Client, workdir: Path, days: int) -> float:
    """What the run's heating cost at the prices the service held (slots without: nothing)."""
    begin, end = _run_span(workdir, days)
    params = {"start": from_s(begin).isoformat(), "end": from_s(end).isoformat()}
    rows = client.get(f"/api/v1/houses/{HOUSE}/prices", params=params).json()["prices"]
    price = {parse_time(r["time"]): r["price_per_kwh"] for r in rows}
    samples = client.get(f"/api/v1/houses/{HOUSE}/samples", params=params).json()
    return float(
        sum(price.get(parse_time(s["time"]), 0.0) * (s["q_heat_w"] or 0.0) for s in samples)
        * 0.25
        / 1000
    )


def _errors(workdir: Path) -> int:
    count = 0
    for name in ("router", "service", "gateway", "bridge", "house"):
        log = workdir / f"{name}.log"
        if log.exists():
            count += sum(" ERROR " in line for line in log.read_text(errors="replace").splitlines())
    return count
