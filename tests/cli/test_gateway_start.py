"""``heatmpc gateway`` as a user starts it: before its router, or with a broken configuration."""

import os
import subprocess

from service.demo import free_port
from tests.support.cli import heatmpc_executable
from tests.support.waiting import wait_for

KEY = {"HEATMPC_GATEWAY_KEY": "ab" * 32}  # any well-formed key: no command comes here


def test_a_gateway_started_before_its_router_waits_for_it_and_then_runs(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "gateway.log"
    with open(log, "wb") as out:
        gateway = subprocess.Popen(
            [
                *(heatmpc_executable(), "gateway", "--house", "h1", "--zenoh-mode", "client"),
                *("--connect", endpoint, "--idle-exit-s", "1", "--wait-s", "0.2"),
            ],
            stdout=out,
            stderr=out,
            env={**os.environ, **KEY},
        )
    router = None
    try:

        def waiting_for_its_router():
            assert gateway.poll() is None, log.read_text()  # no traceback, no exit: it waits
            return "Zenoh not reachable" in log.read_text()

        wait_for(waiting_for_its_router, 30, what="the gateway to say Zenoh is not reachable")
        router = subprocess.Popen(
            [heatmpc_executable(), "router", "--listen", endpoint],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        assert gateway.wait(60) == 0, log.read_text()
    finally:
        for process in (gateway, router):
            if process is not None and process.poll() is None:
                process.terminate()
                process.wait(10)
    text = log.read_text()
    assert "Traceback" not in text
    assert "gateway of h1 up" in text and "gateway of h1 stops" in text


def test_a_broken_zenoh_configuration_stops_the_gateway_with_a_message(heatmpc, tmp_path):
    config = tmp_path / "zenoh.json5"
    config.write_text("{ mode: ")
    (tmp_path / "key").write_text(KEY["HEATMPC_GATEWAY_KEY"])
    key = ("--key-file", str(tmp_path / "key"))
    done = heatmpc("gateway", "--house", "h1", *key, "--zenoh-config", str(config))
    assert done.returncode == 2
    assert "the Zenoh configuration" in done.stderr and "Traceback" not in done.stderr
