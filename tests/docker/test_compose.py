"""docker/compose.yaml, checked without a Docker engine."""

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from service.cli.main import build_parser

REPO = Path(__file__).resolve().parents[2]
COMPOSE = REPO / "docker" / "compose.yaml"


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose not installed")
def test_docker_compose_accepts_the_file():
    done = subprocess.run(
        ["docker-compose", "-f", str(COMPOSE), "config", "-q"], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr


def test_every_container_runs_a_valid_heatmpc_command_on_the_router():
    spec = yaml.safe_load(COMPOSE.read_text())
    services = spec["services"]
    assert set(services) == {"router", "service", "gateway", "house"}
    assert services["router"]["image"].startswith("eclipse/zenoh:")
    assert services["router"]["command"] == ["-c", "/etc/zenoh/router.json5"]
    assert "./zenoh:/etc/zenoh:ro" in services["router"]["volumes"]
    parser = build_parser()
    for name in ("service", "gateway", "house"):
        command = services[name]["command"]
        args = parser.parse_args(command)  # what the image's entrypoint will be given
        assert args.command == command[0]
        joined = " ".join(command)
        assert "tcp/router:7447" in joined
        assert "client" in joined  # clients of the router, as in a real deployment
        # Each logs in with a file the compose file mounts from docker/zenoh/.
        config = Path(args.zenoh_config_file if name == "service" else args.zenoh_config)
        assert (COMPOSE.parent / "zenoh" / config.name).exists()
        assert "./zenoh:/etc/heatmpc/zenoh:ro" in services[name]["volumes"]
    assert "heatmpc-data:/data" in services["service"]["volumes"]
    build = services["service"]["build"]
    assert (COMPOSE.parent / build["context"] / build["dockerfile"]).exists()
