"""The Dockerfile and the compose files, checked without a Docker engine.

``docker-compose config`` validates each file (with the secrets given, and
refused without them); each container's command is parsed by heatmpc's own
command line, as the image's entrypoint will be given it.
"""

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from service.cli.main import build_parser

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"
COMPOSE = DOCKER / "compose.yaml"
HOME = DOCKER / "compose.home.yaml"
FLEET = DOCKER / "compose.fleet.yaml"
FILES = [COMPOSE, HOME, FLEET]
SECRETS = (
    "HEATMPC_API_TOKEN",
    "HEATMPC_COMMAND_SECRET",
    "HEATMPC_GATEWAY_KEY",
    "HEATMPC_ZENOH_SERVICE_PASSWORD",
    "HEATMPC_ZENOH_HOUSE_PASSWORD",
    "HEATMPC_PG_PASSWORD",
)
compose_cli = pytest.mark.skipif(
    shutil.which("docker-compose") is None, reason="docker-compose not installed"
)


def compose_config(path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    """``docker-compose config`` on ``path``, with no secret but those in ``env``."""
    clean = {k: v for k, v in os.environ.items() if k not in SECRETS}
    return subprocess.run(
        ["docker-compose", "--project-directory", str(DOCKER), "-f", str(path), "config"],
        capture_output=True,
        text=True,
        env={**clean, **env},
        # A docker/.env of the machine's own deployment must not leak into the check.
        cwd=REPO,
        check=False,
    )


def services_of(path: Path) -> dict:
    return yaml.safe_load(path.read_text())["services"]


@compose_cli
@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_docker_compose_accepts_each_file_with_its_secrets(path):
    if (DOCKER / ".env").exists():
        pytest.skip("docker/.env exists here: the refusal cannot be checked")
    done = compose_config(path, **dict.fromkeys(SECRETS, "not-a-real-secret"))
    assert done.returncode == 0, done.stderr
    refused = compose_config(path)
    assert refused.returncode != 0
    assert "docker/example.env" in refused.stderr  # says where the secrets go


def test_no_secret_has_a_default_in_any_file():
    for path in FILES:
        text = path.read_text()
        for name in SECRETS:
            for use in re.findall(r"\$\{" + name + r"[^}]*\}", text):
                assert use.startswith("${" + name + ":?"), (path.name, use)
        assert "demo-token" not in text
    example = (DOCKER / "example.env").read_text()
    assert re.findall(r"^(\w+)=(.*)$", example, re.M) == [(s, "") for s in SECRETS]
    ignored = (REPO / ".gitignore").read_text().split()
    assert "docker/.env" in ignored


def parse(command: list[str]):
    args = build_parser().parse_args(command)  # what the image's entrypoint is given
    assert args.command == command[0]
    return args


def test_every_demo_container_runs_a_valid_heatmpc_command_on_the_router():
    services = services_of(COMPOSE)
    assert set(services) == {"router", "service", "gateway", "house"}
    assert services["router"]["image"].startswith("eclipse/zenoh:")
    assert services["router"]["command"] == ["-c", "/etc/zenoh/router.json5"]
    assert "./zenoh:/etc/zenoh:ro" in services["router"]["volumes"]
    for name in ("service", "gateway", "house"):
        command = services[name]["command"]
        args = parse(command)
        joined = " ".join(command)
        assert "tcp/router:7447" in joined
        assert "client" in joined  # clients of the router, as in a real deployment
        # Each logs in with a file the compose file mounts from docker/zenoh/.
        config = Path(args.zenoh_config_file if name == "service" else args.zenoh_config)
        assert (COMPOSE.parent / "zenoh" / config.name).exists()
        assert "./zenoh:/etc/heatmpc/zenoh:ro" in services[name]["volumes"]
    assert parse(services["service"]["command"]).clock == "sim"
    assert "heatmpc-data:/data" in services["service"]["volumes"]
    # The service's image has no EnergyPlus; the house is built from the emulator target.
    assert services["service"]["build"]["target"] == "service"
    assert services["house"]["build"]["target"] == "emulator"
    for name in ("service", "house"):
        build = services[name]["build"]
        assert (COMPOSE.parent / build["context"] / build["dockerfile"]).exists()
    # What needs the service waits until it is healthy, not merely started.
    for name in ("gateway", "house"):
        assert services[name]["depends_on"]["service"] == {"condition": "service_healthy"}
    # The service signs with its secret, the gateway checks with its house's key;
    # each logs in to the router with its own password.
    assert "HEATMPC_COMMAND_SECRET" in services["service"]["environment"]
    assert "HEATMPC_GATEWAY_KEY" in services["gateway"]["environment"]
    for name in ("service", "gateway", "house"):
        assert "HEATMPC_ZENOH_PASSWORD" in services[name]["environment"]


def test_the_home_variant_runs_the_wall_clock_without_a_simulated_house():
    services = services_of(HOME)
    assert set(services) == {"router", "service"}
    args = parse(services["service"]["command"])
    assert args.clock == "wall"
    assert args.db_url == "sqlite:////data/heatmpc.db"
    assert "HEATMPC_COMMAND_SECRET" in services["service"]["environment"]


def test_the_fleet_runs_two_replicas_on_postgresql_once_it_is_healthy():
    services = services_of(FLEET)
    assert set(services) == {"postgres", "router", "replica-1", "replica-2"}
    assert re.fullmatch(r"postgres:\d+\.\d+-\w+", services["postgres"]["image"])
    assert "pg_isready" in services["postgres"]["healthcheck"]["test"]
    ports = set()
    for name in ("replica-1", "replica-2"):
        replica = services[name]
        args = parse(replica["command"])
        assert args.clock == "wall"
        # A plain postgresql:// URL, without a password: libpq takes PGPASSWORD.
        assert args.db_url == "postgresql://heatmpc@postgres:5432/heatmpc"
        assert "PGPASSWORD" in replica["environment"]
        assert args.zenoh_connect == ["tcp/router:7447"]
        assert replica["depends_on"]["postgres"] == {"condition": "service_healthy"}
        assert replica["build"]["target"] == "service"
        assert "HEATMPC_COMMAND_SECRET" in replica["environment"]
        ports |= set(replica["ports"])
    assert len(ports) == 2  # each replica its own port on the host


def test_the_images_run_as_a_user_with_a_health_check_and_a_small_context():
    dockerfile = (DOCKER / "Dockerfile").read_text()
    stages = re.findall(r"^FROM (\S+) AS (\w+)$", dockerfile, re.M)
    assert [name for _, name in stages] == ["base", "emulator", "service"]  # service: default
    base = re.search(r"^ARG PYTHON_IMAGE=(\S+)$", dockerfile, re.M)
    assert base and re.fullmatch(r"python:3\.11\.\d+-slim-\w+(@sha256:[0-9a-f]{64})?", base[1])
    service = dockerfile.split("AS service", 1)[1]
    emulator = dockerfile.split("AS emulator", 1)[1].split("FROM", 1)[0]
    assert "USER heatmpc" in service and "USER heatmpc" in emulator
    assert "HEALTHCHECK --interval" in service and "/health" in service
    assert "emulator" not in re.search(r"pip install (\S+)", service)[1]
    assert "emulator" in re.search(r"pip install (\S+)", emulator)[1]
    ignored = (REPO / ".dockerignore").read_text().split()
    for path in (".git", ".venv", "tests", "*.env", "*.db"):
        assert path in ignored
