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
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from datetime import date, timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from service.bus.signing import house_key
from service.core.comfort import ComfortSchedule
from service.core.identify import identify
from service.core.mpc import discomfort_kh
from service.emulator.epw import generated_oslo_epw
from service.emulator.plant import EnergyPlusPlant, emulate, prbs_controller
from service.gateway import KEY_ENV
from service.io.params_json import params_to_dict
from service.io.timeseries import parse_time
from service.schemas import from_s, sample_rows

HOUSE = "demo"
START = date(2025, 11, 1)


def free_port() -> int:
    """A TCP port free on loopback now, for processes started on it."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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

    def kill(self, name: str) -> None:
        """SIGKILL ``name``, as a power cut or the OOM killer would."""
        self.children[name].kill()
        self.children[name].wait(10)

    def wait_for(self, names: list[str], timeout_s: float) -> None:
        """Until the children ``names`` have ended well; any other one ending is an error."""
        deadline = time.monotonic() + timeout_s
        while any(self.children[name].poll() is None for name in names):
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
    peers. SQLite in ``workdir``, an API token and a command secret of its
    own; each gateway holds its house's command key.
    """

    def __init__(self, workdir: Path, *, router: bool = False):
        super().__init__(workdir)
        self.router = router
        self.token = secrets.token_hex(16)
        self.secret = secrets.token_hex(32)
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.zenoh = ["--zenoh-mode", "client" if router else "peer", "--connect", self.endpoint]

    def start_router(self, *options: str) -> None:
        """``heatmpc router`` on the chain's endpoint, once it accepts connections."""
        self.start("router", ["router", "--listen", self.endpoint, *options])
        host, port = self.endpoint.removeprefix("tcp/").rsplit(":", 1)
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

    def start_service(self, *options: str, bus: bool = True) -> httpx.Client:
        """``heatmpc serve`` in sim clock, once it answers (with ``bus``, connected); a client.

        The client carries the write token.
        """
        if self.router:
            zenoh = ["--zenoh-mode", "client", "--zenoh-connect", self.endpoint]
        else:
            zenoh = ["--zenoh-listen", self.endpoint]
        database = f"sqlite:///{self.workdir / 'heatmpc.db'}"
        self.start(
            "service",
            [
                "serve",
                "--clock",
                "sim",
                "--db",
                database,
                "--port",
                str(self.port),
                *zenoh,
                *options,
            ],
            env={"HEATMPC_API_TOKEN": self.token, "HEATMPC_COMMAND_SECRET": self.secret},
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


def run_demo(
    days: int, workdir: Path, epw: Path | None = None, *, router: bool = False
) -> dict[str, Any]:
    """The demo; with ``router`` every process is a Zenoh client of a router, as in compose."""
    workdir.mkdir(parents=True, exist_ok=True)
    for old in [*workdir.glob("heatmpc.db*"), *workdir.glob("*.log")]:  # each demo afresh
        old.unlink()
    if epw is None:
        epw = workdir / "generated_oslo.epw"
        generated_oslo_epw(epw)
    # A SIGTERM (a cancelled job, docker stop) unwinds like Ctrl-C: children are stopped.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    chain = Chain(workdir, router=router)
    started = time.perf_counter()
    try:
        if router:
            chain.start_router()
        client = chain.start_service()
        prepare_house(client, HOUSE, epw, START)
        chain.start_gateway(HOUSE, "--idle-exit-s", "120")
        chain.start_house(HOUSE, epw, START, days, "--stats", str(workdir / "house_stats.json"))
        chain.wait_for(["house"], timeout_s=120 + days * 120)  # far beyond a healthy run
        wait_stored(client, HOUSE, json.loads((workdir / "house_stats.json").read_text()))
        kpis = _kpis(client, workdir, days)
    finally:
        chain.stop()
    kpis["wall_s"] = time.perf_counter() - started
    kpis["errors"] = _errors(workdir)
    return kpis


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
    begin = parse_time(stats["start"])
    end = begin + days * 86400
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


def _errors(workdir: Path) -> int:
    count = 0
    for name in ("router", "service", "gateway", "house"):
        log = workdir / f"{name}.log"
        if log.exists():
            count += sum(" ERROR " in line for line in log.read_text(errors="replace").splitlines())
    return count
