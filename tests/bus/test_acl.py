"""The deployment's Zenoh router configuration (docker/zenoh): a house reaches only its own keys.

The router runs ``docker/zenoh/router.json5`` as shipped (only its
listening port and the path of its credentials moved), with a credentials
file made as the operator makes it, from ``credentials.example.txt`` with
fresh passwords. The service logs in with ``service.json5`` and its login in
its settings, and this test is house "demo" with ``house-demo.json5`` and its
own login (a gateway takes it from ``HEATMPC_ZENOH_USER`` and
``HEATMPC_ZENOH_PASSWORD``, see tests/bus/test_zenoh.py).
"""

import json
import queue
import secrets
from pathlib import Path

import pytest
import zenoh

from service.bus.zenoh_bus import make_config
from service.demo import Chain
from service.io.timeseries import parse_time
from service.schemas.common import from_s
from tests.support.zenoh_sessions import wait_for_subscribers

pytestmark = pytest.mark.slow  # a router and its clients as processes

ZENOH = Path(__file__).parents[2] / "docker" / "zenoh"
START = 1763856000


def json5_as_json(path: Path) -> dict:
    """The shipped files are JSON with ``//`` comment lines."""
    lines = [line for line in path.read_text().splitlines() if not line.lstrip().startswith("//")]
    return json.loads("\n".join(lines))


def measurement(house: str, k: int = 0) -> str:
    row = {"time": from_s(START + 900 * k).isoformat(), "t_in_c": 20.4, "t_out_c": 1.0}
    return json.dumps({"schema_version": 1, "house": house, "samples": [row]})


PASSWORDS = {"heatmpc-service": secrets.token_hex(12), "house-demo": secrets.token_hex(12)}


def test_no_password_is_committed():
    assert not (ZENOH / "credentials.txt").exists()
    for name in ("service.json5", "house-demo.json5", "router.json5"):
        assert "password" not in json.dumps(json5_as_json(ZENOH / name)), name
    users = [
        line.split(":")[0] for line in (ZENOH / "credentials.example.txt").read_text().splitlines()
    ]
    assert users == list(PASSWORDS)


@pytest.fixture
def deployment(tmp_path):
    router = json5_as_json(ZENOH / "router.json5")
    credentials = "".join(f"{user}:{password}\n" for user, password in PASSWORDS.items())
    (tmp_path / "credentials.txt").write_text(credentials)
    router["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(tmp_path / "credentials.txt")
    (tmp_path / "router.json5").write_text(json.dumps(router))
    (tmp_path / "settings.json").write_text(
        json.dumps(
            {"zenoh_user": "heatmpc-service", "zenoh_password": PASSWORDS["heatmpc-service"]}
        )
    )
    chain = Chain(tmp_path, router=True)
    try:
        chain.start_router("--zenoh-config", str(tmp_path / "router.json5"))
        client = chain.start_service(
            "--zenoh-config",
            str(ZENOH / "service.json5"),
            "--config",
            str(tmp_path / "settings.json"),
        )
        for house in ("demo", "other"):
            assert (
                client.post("/api/v1/houses", json={"id": house, "mode": "mpc"}).status_code == 201
            )
        yield chain, client
    finally:
        chain.stop()


def login(chain: Chain, file: str, user: str | None = None) -> zenoh.Session:
    password = PASSWORDS[user] if user else None
    config = make_config(
        "client", connect=[chain.endpoint], file=ZENOH / file, user=user, password=password
    )
    return zenoh.open(config)


def listen(session: zenoh.Session, key: str) -> queue.Queue:
    heard: queue.Queue = queue.Queue()
    session.declare_subscriber(key, lambda s: heard.put(json.loads(s.payload.to_bytes())))
    return heard


def stored(client, house: str) -> list:
    return client.get(f"/api/v1/houses/{house}/samples").json()


def test_a_house_writes_and_hears_only_its_own_keys(deployment):
    chain, client = deployment
    house = login(chain, "house-demo.json5", "house-demo")
    watcher = login(chain, "service.json5", "heatmpc-service")  # sees what passes
    try:
        own_commands = listen(house, "heatmpc/demo/command")
        others_commands = listen(house, "heatmpc/other/command")
        on_the_bus = listen(watcher, "heatmpc/*/command")
        # The router passes the subscribers on to the service's login: as the watcher (and a
        # probe with the same login) see them, so does the service.
        wait_for_subscribers(watcher, "heatmpc/demo/command")  # the house's
        with login(chain, "service.json5", "heatmpc-service") as probe:
            wait_for_subscribers(probe, "heatmpc/other/command")  # the watcher's
        # (The house is told of no subscriber outside its keys, the service's wildcard among
        # them; a client's puts go to its router all the same.)

        house.put("heatmpc/demo/measurements", measurement("demo"))
        command = own_commands.get(timeout=15)
        assert command["house"] == "demo"
        assert on_the_bus.get(timeout=5)["house"] == "demo"
        assert len(stored(client, "demo")) == 1

        # Another house's keys: its readings and its commands are out of reach.
        house.put("heatmpc/other/measurements", measurement("other", k=1))
        house.put("heatmpc/demo/command", json.dumps({"house": "demo", "spoofed": True}))
        body = {"samples": [json.loads(measurement("other"))["samples"][0]]}
        assert client.post("/api/v1/houses/other/samples", json=body).status_code == 200
        assert on_the_bus.get(timeout=15)["house"] == "other"  # the service did command it
        # A command of house demo after it, through the router on the same links: what the
        # router let through before it has arrived when it does.
        body = {"samples": [json.loads(measurement("demo", k=2))["samples"][0]]}
        assert client.post("/api/v1/houses/demo/samples", json=body).status_code == 200
        # House demo heard its own put (a session delivers to its own subscribers), then this.
        assert own_commands.get(timeout=15) == {"house": "demo", "spoofed": True}
        assert parse_time(own_commands.get(timeout=15)["slot"]) == START + 1800
        assert on_the_bus.get(timeout=15)["house"] == "demo"
        assert others_commands.empty()  # ...but house demo did not hear house other's
        assert on_the_bus.empty()  # and its spoofed command went nowhere
        # Only the sample that came by REST: none at the slot house demo wrote to.
        assert [parse_time(s["time"]) for s in stored(client, "other")] == [START]
    finally:
        house.close()
        watcher.close()


@pytest.mark.parametrize(("user", "password"), [("house-demo", "guess"), (None, None)])
def test_a_wrong_or_missing_password_is_refused_at_the_door(deployment, user, password):
    chain, _ = deployment
    config = make_config(
        "client",
        connect=[chain.endpoint],
        file=ZENOH / "house-demo.json5",
        user=user,
        password=password,
    )
    config.insert_json5("connect/timeout_ms", "2000")
    with pytest.raises(zenoh.ZError):
        zenoh.open(config)
