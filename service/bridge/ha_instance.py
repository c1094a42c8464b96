"""A Home Assistant of our own: installed into a venv, configured for houses, started on loopback.

For the tests, the demo and a developer's machine; production talks to the user's own Home
Assistant. ``install`` puts one release of Home Assistant with its frontend into a venv on
the newest Python that release accepts; ``HomeAssistantInstance`` writes a configuration
for some houses, starts the process with ``--skip-pip`` (nothing is installed at start-up),
onboards an owner without a browser and hands back a long-lived access token.

The configuration lists the integrations used, not ``default_config`` (whose requirements
are heavy): the HTTP server on 127.0.0.1, the REST and WebSocket APIs, auth and onboarding,
and per house the entities a bridge drives or reads (``HouseEntities``). Home Assistant
2025.4 sets up its own ``DEFAULT_INTEGRATIONS`` whatever the configuration lists
(``frontend``, ``backup``, ``analytics``, ``person``, ``automation``, the ``input_*``…), all
of them on its own requirements; without the frontend package it falls into recovery mode,
hence ``install`` puts it in.

Installing needs the standard library alone (``.ci/run`` installs with the bare ``python3``
while the project's venv is being built): the HTTP clients are imported where an instance
is started or onboarded.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

HA_VERSION = "2025.4.4"
# What the integrations of ``config_yaml`` import beyond Home Assistant's own requirements
# (with --skip-pip nothing more is installed at start): for 2025.4.4, tried, nothing.
EXTRA_REQUIREMENTS: dict[str, tuple[str, ...]] = {"2025.4.4": ()}
# Home Assistant 2025.4 requires Python 3.13 or later.
MIN_PYTHON = (3, 13)
MARKER = "heatmpc-homeassistant.json"
TOKEN_FILE = "heatmpc-token"
LOG_FILE = "home-assistant.log"
OWNER = {"name": "heatmpc", "username": "heatmpc", "password": "heatmpc-owner", "language": "en"}


class InstallError(RuntimeError):
    """Home Assistant could not be installed: no suitable Python, or pip failed."""


def _python_version(python: Path) -> tuple[int, int] | None:
    try:
        done = subprocess.run(
            [str(python), "-c", "import sys; print(*sys.version_info[:2])"],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    major, minor = done.stdout.split()
    return int(major), int(minor)


def newest_python(minimum: tuple[int, int] = MIN_PYTHON) -> Path | None:
    """The newest ``python3.X`` at or above ``minimum``, on PATH or under ``~/.pyenv/versions``."""
    candidates: list[Path] = []
    for folder in os.environ.get("PATH", "").split(os.pathsep):
        candidates += Path(folder or ".").glob("python3.*")
    candidates += (Path.home() / ".pyenv" / "versions").glob("*/bin/python3.*")
    best: tuple[tuple[int, int], Path] | None = None
    for path in candidates:
        if not re.fullmatch(r"python3\.\d+", path.name) or not os.access(path, os.X_OK):
            continue
        found = _python_version(path)
        if found is not None and found >= minimum and (best is None or found > best[0]):
            best = (found, path)
    return best[1] if best else None


def default_venv() -> Path:
    """Where Home Assistant is installed unless told: ``HEATMPC_HA_VENV``, else a user cache."""
    configured = os.environ.get("HEATMPC_HA_VENV")
    if configured:
        return Path(configured)
    return Path.home() / ".cache" / "heatmpc" / f"homeassistant-{HA_VERSION}"


def venv_python(venv: Path) -> Path:
    """The interpreter of a venv."""
    return venv / "bin" / "python"


def constraint_pins(constraints: str) -> dict[str, str]:
    """``name: version`` of a constraints file's ``name==version`` lines (names lower-case)."""
    found = re.findall(r"^([A-Za-z0-9_.\-]+)==([^\s;#]+)", constraints, re.M)
    return {name.lower().replace("_", "-"): version for name, version in found}


def install(venv: Path, version: str = HA_VERSION, *, quiet: bool = True) -> Path:
    """Home Assistant ``version`` and its frontend in ``venv``; returns the venv's python.

    Home Assistant's own wheel pins its requirements but not theirs (``habluetooth`` under
    ``home-assistant-bluetooth``, for one), and pip backtracks through their releases for
    many minutes; the release's ``package_constraints.txt``, which its own installs use,
    pins them all. So the wheel comes first without requirements, then everything under
    those constraints, with the frontend they name.

    Idempotent: a marker in the venv names what was installed, and a venv that has it is
    left as it is. A venv without it is made anew on the newest Python 3.13 or later.
    """
    marker = venv / MARKER
    python = venv_python(venv)
    with contextlib.suppress(OSError, ValueError, KeyError):
        if json.loads(marker.read_text())["homeassistant"] == version and python.exists():
            return python
    base = newest_python()
    if base is None:
        raise InstallError(
            f"Home Assistant {version} needs Python {'.'.join(map(str, MIN_PYTHON))} or later "
            "(none on PATH or under ~/.pyenv/versions)"
        )
    if venv.exists():
        shutil.rmtree(venv)
    subprocess.run([str(base), "-m", "venv", str(venv)], check=True)
    pip = [str(python), "-m", "pip", "install", "--disable-pip-version-check"]
    pip += ["--quiet"] if quiet else []

    def pip_install(*arguments: str) -> None:
        done = subprocess.run([*pip, *arguments], check=False, capture_output=quiet, text=True)
        if done.returncode != 0:
            raise InstallError(f"pip install {' '.join(arguments)} failed:\n{done.stderr}")

    pip_install("--no-deps", f"homeassistant=={version}")
    located = subprocess.run(
        [
            str(python),
            "-c",
            "import homeassistant, os; print(os.path.dirname(homeassistant.__file__))",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    constraints = Path(located.stdout.strip()) / "package_constraints.txt"
    frontend = constraint_pins(constraints.read_text()).get("home-assistant-frontend")
    if frontend is None:
        raise InstallError(f"{constraints} pins no home-assistant-frontend")
    requirements = [f"homeassistant=={version}", f"home-assistant-frontend=={frontend}"]
    requirements += EXTRA_REQUIREMENTS.get(version, ())
    pip_install("--constraint", str(constraints), *requirements)
    marker.write_text(json.dumps({"homeassistant": version, "home-assistant-frontend": frontend}))
    return python


@dataclass(frozen=True)
class HouseEntities:
    """The entities a house has in Home Assistant, named after its id.

    ``heater_power`` (``input_number``, W, 0..``q_max_w``) takes a power; ``climate`` is a
    ``generic_thermostat`` that switches ``heater`` (``input_boolean``) by ``indoor``
    (a sensor whose state is set over REST, °C) with the tolerances below; ``relay`` is a
    template ``switch`` over ``input_boolean.<house>_relay`` for ``switch.turn_on/off``;
    ``weather`` is a template weather entity whose temperature is the state of ``outdoor``
    and whose hourly forecast is that sensor's ``forecast`` attribute (a list of
    ``{"datetime", "temperature", "condition"}``), both set over REST.
    """

    house_id: str
    q_max_w: float = 3000.0
    cold_tolerance_c: float = 0.3
    hot_tolerance_c: float = 0.3
    target_temp_c: float = 20.0

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[a-z][a-z0-9_]*", self.house_id):
            raise ValueError(f"house_id {self.house_id!r}: an entity id part, [a-z][a-z0-9_]*")
        if not self.q_max_w > 0:
            raise ValueError(f"q_max_w {self.q_max_w}: must be > 0 W")

    @property
    def heater_power(self) -> str:
        return f"input_number.{self.house_id}_heater_power"

    @property
    def heater(self) -> str:
        return f"input_boolean.{self.house_id}_heater"

    @property
    def climate(self) -> str:
        return f"climate.{self.house_id}"

    @property
    def indoor(self) -> str:
        return f"sensor.{self.house_id}_indoor_temperature"

    @property
    def outdoor(self) -> str:
        return f"sensor.{self.house_id}_outdoor_temperature"

    @property
    def relay(self) -> str:
        return f"switch.{self.house_id}_relay"

    @property
    def relay_state(self) -> str:
        return f"input_boolean.{self.house_id}_relay"

    @property
    def weather(self) -> str:
        return f"weather.{self.house_id}"

    @property
    def power(self) -> str:
        """A sensor of the heater's mean power over the slot before, W (set over REST)."""
        return f"sensor.{self.house_id}_heater_power"

    @property
    def clock(self) -> str:
        """A simulated house's clock: the start of its slot, RFC 3339 (set over REST)."""
        return f"sensor.{self.house_id}_clock"

    @property
    def bridge(self) -> str:
        """The bridge's own entity: what served the slot, the slot as an attribute."""
        return f"sensor.heatmpc_{self.house_id}_bridge"


def _q(value: object) -> str:
    """A YAML scalar: JSON's double-quoted strings and numbers are YAML's too."""
    return json.dumps(value)


def _template(expression: str) -> str:
    """A Jinja template printing ``expression``, as a YAML scalar."""
    return _q("{{ " + expression + " }}")


# Names inside the templates (f-strings of Python 3.11 cannot nest quotes).
ON, CONDITION, CLOUDY, HUMIDITY, FORECAST = "on", "condition", "cloudy", "humidity", "forecast"


def config_yaml(
    houses: Sequence[HouseEntities],
    port: int,
    *,
    time_zone: str = "Europe/Oslo",
    latitude: float = 59.94,
    longitude: float = 10.72,
) -> str:
    """A ``configuration.yaml`` for these houses, with HTTP on 127.0.0.1:``port``."""
    lines = [
        "# Written by heatmpc (service/bridge/ha_instance.py): a minimal Home Assistant",
        "# for the bridge, with only the integrations it uses.",
        "homeassistant:",
        "  name: heatmpc",
        f"  latitude: {latitude}",
        f"  longitude: {longitude}",
        "  elevation: 94",
        "  unit_system: metric",
        f"  time_zone: {_q(time_zone)}",
        "  currency: NOK",
        "  country: 'NO'",
        "http:",
        "  server_host: 127.0.0.1",
        f"  server_port: {port}",
        "api:",
        "websocket_api:",
        "auth:",
        "onboarding:",
        "logger:",
        "  default: warning",
        "input_boolean:",
    ]
    for h in houses:
        for entity, name in ((h.heater, "heater"), (h.relay_state, "relay")):
            lines += [f"  {entity.split('.')[1]}:", f"    name: {_q(f'{h.house_id} {name}')}"]
    lines.append("input_number:")
    for h in houses:
        lines += [
            f"  {h.heater_power.split('.')[1]}:",
            f"    name: {_q(f'{h.house_id} heater power')}",
            "    min: 0",
            f"    max: {h.q_max_w}",
            "    step: 1",
            "    unit_of_measurement: W",
            "    mode: box",
        ]
    lines.append("climate:")
    for h in houses:
        lines += [
            "  - platform: generic_thermostat",
            f"    name: {_q(h.house_id)}",
            f"    unique_id: {_q(f'heatmpc_{h.house_id}_climate')}",
            f"    heater: {h.heater}",
            f"    target_sensor: {h.indoor}",
            "    min_temp: 5",
            "    max_temp: 30",
            f"    target_temp: {h.target_temp_c}",
            f"    cold_tolerance: {h.cold_tolerance_c}",
            f"    hot_tolerance: {h.hot_tolerance_c}",
            "    initial_hvac_mode: heat",
            "    precision: 0.1",
            "    target_temp_step: 0.1",
        ]
    lines.append("switch:")
    for h in houses:
        target = f"{{entity_id: {h.relay_state}}}"
        lines += [
            "  - platform: template",
            "    switches:",
            f"      {h.relay.split('.')[1]}:",
            f"        friendly_name: {_q(f'{h.house_id} relay')}",
            f"        value_template: {_template(f'is_state({h.relay_state!r}, {ON!r})')}",
            f"        turn_on: {{action: input_boolean.turn_on, target: {target}}}",
            f"        turn_off: {{action: input_boolean.turn_off, target: {target}}}",
        ]
    lines.append("weather:")
    for h in houses:
        out = repr(h.outdoor)
        lines += [
            "  - platform: template",
            f"    name: {_q(h.house_id)}",
            f"    unique_id: {_q(f'heatmpc_{h.house_id}_weather')}",
            "    condition_template: "
            + _template(f"state_attr({out}, {CONDITION!r}) or {CLOUDY!r}"),
            f"    temperature_template: {_template(f'states({out}) | float(0)')}",
            f"    humidity_template: {_template(f'state_attr({out}, {HUMIDITY!r}) or 80')}",
            "    temperature_unit: °C",
            f"    forecast_hourly_template: {_template(f'state_attr({out}, {FORECAST!r}) or []')}",
        ]
    return "\n".join(lines) + "\n"


class HomeAssistantInstance:
    """A Home Assistant process on 127.0.0.1:``port`` with its configuration in ``config_dir``.

    Its log is ``config_dir/home-assistant.log``; the owner's long-lived token, once
    onboarded, is kept in ``config_dir/heatmpc-token`` (and in Home Assistant's own storage),
    so a restart, or a new instance on the same folder, keeps it.
    """

    def __init__(self, python: Path, config_dir: Path, port: int):
        self.python = python
        self.config_dir = config_dir
        self.port = port
        self._process: subprocess.Popen[bytes] | None = None
        self._output: IO[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def log_path(self) -> Path:
        return self.config_dir / LOG_FILE

    @property
    def token(self) -> str | None:
        path = self.config_dir / TOKEN_FILE
        return path.read_text().strip() if path.exists() else None

    def write_config(
        self, houses: Sequence[HouseEntities], *, time_zone: str = "Europe/Oslo"
    ) -> Path:
        """Write ``configuration.yaml`` for these houses."""
        self.config_dir.mkdir(parents=True, exist_ok=True)
        path = self.config_dir / "configuration.yaml"
        text = config_yaml(houses, self.port, time_zone=time_zone)
        path.write_text(text, encoding="utf-8")
        return path

    def start(self, timeout_s: float = 120.0) -> None:
        """Start the process; returns once its HTTP API answers (and, onboarded, it runs)."""
        if self._process is not None and self._process.poll() is None:
            raise RuntimeError("Home Assistant is running already")
        self._output = (self.config_dir / "process.log").open("ab")
        self._process = subprocess.Popen(
            [
                str(self.python),
                "-m",
                "homeassistant",
                "--config",
                str(self.config_dir),
                "--skip-pip",
                "--log-file",
                str(self.log_path),
            ],
            stdout=self._output,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self._wait_up(timeout_s)

    def _wait_up(self, timeout_s: float) -> None:
        import httpx

        deadline = time.monotonic() + timeout_s
        token = self.token
        with httpx.Client(base_url=self.url, timeout=5.0) as http:
            while True:
                assert self._process is not None
                if self._process.poll() is not None:
                    raise RuntimeError(
                        f"Home Assistant exited with {self._process.returncode}; "
                        f"see {self.log_path}"
                    )
                with contextlib.suppress(httpx.HTTPError, ValueError):
                    if token is None:
                        if http.get("/api/onboarding").status_code == 200:
                            return
                    else:
                        headers = {"Authorization": f"Bearer {token}"}
                        answer = http.get("/api/config", headers=headers)
                        if answer.status_code == 200 and answer.json()["state"] == "RUNNING":
                            return
                if time.monotonic() > deadline:
                    raise TimeoutError(
                        f"Home Assistant did not answer in {timeout_s} s; see {self.log_path}"
                    )
                time.sleep(0.1)

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop the process (SIGTERM, then SIGKILL after ``timeout_s``)."""
        process, self._process = self._process, None
        if process is not None and process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        if self._output is not None:
            self._output.close()
            self._output = None

    def kill(self) -> None:
        """Kill the process (SIGKILL), as a crash or a power cut would: nothing is closed."""
        if self._process is not None and self._process.poll() is None:
            self._process.kill()
            self._process.wait()
        self.stop()

    def restart(self, timeout_s: float = 120.0) -> None:
        """Stop and start again, on the same configuration, storage and token."""
        self.stop()
        self.start(timeout_s)

    def onboard(self) -> str:
        """The owner's long-lived access token: onboarded now, or the one kept from before.

        The onboarding API creates the owner and answers with an authorisation code; the
        code is exchanged for an access token (``/auth/token``), which asks over the
        WebSocket API for a long-lived token (``auth/long_lived_access_token``).
        """
        import httpx

        token = self.token
        if token is not None:
            return token
        client_id = f"{self.url}/"
        with httpx.Client(base_url=self.url, timeout=30.0) as http:
            created = http.post("/api/onboarding/users", json={"client_id": client_id, **OWNER})
            created.raise_for_status()
            granted = http.post(
                "/auth/token",
                data={
                    "grant_type": "authorization_code",
                    "code": created.json()["auth_code"],
                    "client_id": client_id,
                },
            )
            granted.raise_for_status()
        access_token = granted.json()["access_token"]
        token = asyncio.run(_long_lived_token(self.url, access_token))
        (self.config_dir / TOKEN_FILE).write_text(token)
        self._wait_up(60.0)
        self._wait_stored(token, 30.0)
        return token

    def _wait_stored(self, token: str, timeout_s: float) -> None:
        """Wait until Home Assistant has written the token's refresh token to its storage.

        It saves its auth store a second after a change; a kill before that (a test's crash)
        would lose the token. The token is a JWT whose issuer is that refresh token's id.
        """
        payload = token.split(".")[1]
        issuer = json.loads(base64.urlsafe_b64decode(payload + "=" * (-len(payload) % 4)))["iss"]
        stored = self.config_dir / ".storage" / "auth"
        deadline = time.monotonic() + timeout_s
        while not (stored.exists() and issuer in stored.read_text()):
            if time.monotonic() > deadline:
                raise TimeoutError(f"Home Assistant did not store its token in {timeout_s} s")
            time.sleep(0.1)

    def __enter__(self) -> HomeAssistantInstance:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


async def _long_lived_token(url: str, access_token: str) -> str:
    from service.bridge.ha_client import HomeAssistant

    async with await HomeAssistant.connect(url, access_token) as ha:
        token = await ha.command(
            "auth/long_lived_access_token", {"client_name": "heatmpc", "lifespan": 3650}
        )
    return str(token)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m service.bridge.ha_instance install [--venv DIR] [--version V]``."""
    parser = argparse.ArgumentParser(prog="python -m service.bridge.ha_instance")
    commands = parser.add_subparsers(dest="command", required=True)
    install_ = commands.add_parser("install", help="install Home Assistant into a venv")
    install_.add_argument(
        "--venv", type=Path, default=None, help="default: $HEATMPC_HA_VENV or ~/.cache/heatmpc/…"
    )
    install_.add_argument("--version", default=HA_VERSION)
    args = parser.parse_args(argv)
    try:
        python = install(args.venv or default_venv(), args.version, quiet=False)
    except (InstallError, subprocess.CalledProcessError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(python)
    return 0


if __name__ == "__main__":
    sys.exit(main())
