"""``heatmpc gateway`` and ``heatmpc gateway-key`` as an operator runs them."""

import json
import os
import subprocess

import httpx

from service.bus.signing import house_key
from service.demo import free_port
from tests.support.cli import heatmpc_executable
from tests.support.waiting import wait_for

SECRET = "an operator's command secret of 32 characters or more"


def test_the_key_printed_for_a_house_is_the_one_its_commands_are_signed_with(
    heatmpc_here, tmp_path
):
    env_done = subprocess.run(
        [heatmpc_executable(), "gateway-key", "--house", "demo"],
        capture_output=True,
        text=True,
        env={**os.environ, "HEATMPC_COMMAND_SECRET": SECRET},
        check=False,
    )
    assert env_done.returncode == 0, env_done.stderr
    assert env_done.stdout.strip() == house_key(SECRET.encode(), "demo").hex()
    config = tmp_path / "settings.json"
    config.write_text(json.dumps({"command_secret": SECRET}))
    from_file = heatmpc_here("gateway-key", "--house", "demo", "--config", str(config))
    assert from_file.stdout == env_done.stdout
    other = heatmpc_here("gateway-key", "--house", "other", "--config", str(config))
    assert other.stdout != env_done.stdout  # each house its own key
    unset = heatmpc_here("gateway-key", "--house", "demo")
    assert unset.returncode == 2 and "HEATMPC_COMMAND_SECRET" in unset.stderr
    bad = heatmpc_here("gateway-key", "--house", "Bad House!", "--config", str(config))
    assert bad.returncode == 2 and "id" in bad.stderr


def test_a_gateway_without_its_key_does_not_start(heatmpc_here, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    done = heatmpc_here("gateway", "--house", "demo", "--connect", endpoint, "--idle-exit-s", "1")
    assert done.returncode == 2
    assert "--key-file" in done.stderr and "heatmpc gateway-key" in done.stderr
    (tmp_path / "key").write_text("abc")
    short = heatmpc_here("gateway", "--house", "demo", "--key-file", str(tmp_path / "key"))
    assert short.returncode == 2 and "64 hex digits" in short.stderr


def test_serve_with_no_zenoh_settings_listens_on_loopback_and_says_so(tmp_path):
    port = free_port()
    log = tmp_path / "serve.log"
    with open(log, "wb") as out:
        process = subprocess.Popen(
            [
                heatmpc_executable(),
                "serve",
                "--db",
                f"sqlite:///{tmp_path / 'h.db'}",
                "--port",
                str(port),
                "--clock",
                "sim",
            ],
            stdout=out,
            stderr=out,
        )
        try:
            wait_for(
                lambda: httpx.get(f"http://127.0.0.1:{port}/health").json()["zenoh"],
                60,
                what="the service's Zenoh session open",
                interval_s=0.2,
                ignoring=(httpx.TransportError,),
            )
        finally:
            process.terminate()
            process.wait(15)
    text = log.read_text()
    assert "listening on loopback only" in text
    assert "no command_secret" in text  # and no gateway would apply its commands
