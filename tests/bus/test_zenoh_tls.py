"""The bus over TLS with client certificates (docker/zenoh/router-tls.json5 and its clients).

The router and house demo's gateway run as processes, the service in this one with its real
bus and the settings ``heatmpc serve`` takes, each with its shipped file: only the paths of the
certificates and of the credentials are moved into the test's folder. The certificates are
made here: the deployment's CA, the router's and one per login, and a stranger's CA that
signed a certificate for house demo too. This test is house demo's sensors: its reading
reaches the database through the router, the service's command reaches the gateway, and a
client without a certificate, or with the stranger's, gets no session.
"""

import contextlib
import datetime
import ipaddress
import json
import queue
import secrets
import shutil
import subprocess
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from service.bus.zenoh_bus import PASSWORD_ENV, USER_ENV, make_config
from service.demo import Chain, free_port
from service.io.timeseries import parse_time
from service.schemas.common import from_s
from tests.support.services import in_process
from tests.support.waiting import wait_for
from tests.support.zenoh_sessions import wait_for_subscribers

ZENOH = Path(__file__).parents[2] / "docker" / "zenoh"
START = 1763856000
PASSWORDS = {"heatmpc-service": secrets.token_hex(12), "house-demo": secrets.token_hex(12)}
CLIENT_FILES = {"heatmpc-service": "service-tls.json5", "house-demo": "house-demo-tls.json5"}
"""Each login's TLS configuration in docker/zenoh."""
CERTIFICATE_PATHS = (
    "root_ca_certificate",
    "listen_certificate",
    "listen_private_key",
    "connect_certificate",
    "connect_private_key",
)


def json5_as_json(path: Path) -> dict:
    """The shipped files are JSON with ``//`` comment lines."""
    lines = [line for line in path.read_text().splitlines() if not line.lstrip().startswith("//")]
    return json.loads("\n".join(lines))


def test_the_tls_router_lets_in_whom_the_plain_one_does_and_listens_on_tls_alone():
    plain, tls = json5_as_json(ZENOH / "router.json5"), json5_as_json(ZENOH / "router-tls.json5")
    assert tls["access_control"] == plain["access_control"]
    assert tls["transport"]["auth"] == plain["transport"]["auth"]
    assert tls["transport"]["link"]["protocols"] == ["tls"]
    assert [e.split("/")[0] for e in tls["listen"]["endpoints"]] == ["tls"]
    assert tls["transport"]["link"]["tls"]["enable_mtls"] is True
    for client in CLIENT_FILES.values():
        # A client sends its certificate only with enable_mtls set on its side too.
        assert json5_as_json(ZENOH / client)["transport"]["link"]["tls"]["enable_mtls"] is True
    for name in ("router-tls.json5", *CLIENT_FILES.values()):
        assert "password" not in json.dumps(json5_as_json(ZENOH / name)), name


class Authority:
    """A certificate authority of EC P-256 keys, as the openssl recipe in router-tls.json5."""

    def __init__(self, name: str):
        self.key = ec.generate_private_key(ec.SECP256R1())
        self.name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
        self.certificate = (
            self._builder(self.name, self.key.public_key())
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .sign(self.key, hashes.SHA256())
        )

    def _builder(self, subject: x509.Name, public_key) -> x509.CertificateBuilder:
        now = datetime.datetime.now(datetime.UTC)
        return (
            x509.CertificateBuilder()
            .subject_name(subject)
            .issuer_name(self.name)
            .public_key(public_key)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(hours=1))
            .not_valid_after(now + datetime.timedelta(days=1))
        )

    def write_ca(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "ca.pem").write_bytes(self.certificate.public_bytes(serialization.Encoding.PEM))

    def issue(self, folder: Path, name: str, *, router: bool = False) -> None:
        """``{name}.pem`` and ``{name}-key.pem`` in ``folder``: a client's, or the router's."""
        key = ec.generate_private_key(ec.SECP256R1())
        subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
        usage = ExtendedKeyUsageOID.SERVER_AUTH if router else ExtendedKeyUsageOID.CLIENT_AUTH
        builder = (
            self._builder(subject, key.public_key())
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        )
        if router:  # the name its clients connect to: tls/127.0.0.1:PORT
            names = [x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
            builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
        certificate = builder.sign(self.key, hashes.SHA256())
        (folder / f"{name}.pem").write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
        pkcs8 = serialization.PrivateFormat.PKCS8
        pem = key.private_bytes(serialization.Encoding.PEM, pkcs8, serialization.NoEncryption())
        (folder / f"{name}-key.pem").write_bytes(pem)


def rendered(name: str, folder: Path) -> Path:
    """The shipped ``docker/zenoh/{name}`` with its certificates and credentials in ``folder``."""
    config = json5_as_json(ZENOH / name)
    tls = config["transport"]["link"]["tls"]
    for key in CERTIFICATE_PATHS:
        if key in tls:
            tls[key] = str(folder / Path(tls[key]).name)
    if "auth" in config["transport"]:
        config["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(folder / "credentials.txt")
    path = folder / name
    path.write_text(json.dumps(config))
    return path


def measurement(k: int = 0) -> str:
    row = {"time": from_s(START + 900 * k).isoformat(), "t_in_c": 20.4, "t_out_c": 1.0}
    return json.dumps({"schema_version": 1, "house": "demo", "samples": [row]})


def house_session(endpoint: str, file: Path) -> zenoh.Session:
    """House demo's sensors, with the right login: only the certificate decides."""
    config = make_config(
        "client", connect=[endpoint], file=file, user="house-demo", password=PASSWORDS["house-demo"]
    )
    config.insert_json5("connect/timeout_ms", "1000")
    return zenoh.open(config)


@pytest.mark.slow  # a router and a gateway as processes
def test_a_house_reaches_the_service_and_its_gateway_over_tls_and_a_stranger_is_refused(
    tmp_path, monkeypatch
):
    tls = tmp_path / "tls"
    ours = Authority("heatmpc CA")
    ours.write_ca(tls)
    ours.issue(tls, "router", router=True)
    for login in CLIENT_FILES:
        ours.issue(tls, login)
    stranger = tmp_path / "stranger"  # the CA's certificate to know the router; its own key
    ours.write_ca(stranger)
    Authority("another CA").issue(stranger, "house-demo")
    (tls / "credentials.txt").write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))

    chain = Chain(tmp_path, router=True)  # the router's and the gateway's processes
    chain.endpoint = f"tls/127.0.0.1:{free_port()}"
    chain.zenoh = ["--zenoh-mode", "client", "--connect", chain.endpoint]
    stack = contextlib.ExitStack()  # the service in process, the house's session
    try:
        chain.start_router("--zenoh-config", str(rendered("router-tls.json5", tls)))
        house_file = rendered("house-demo-tls.json5", tls)
        # The gateway's login comes from its environment; it waits for the router meanwhile.
        gateway_login = {USER_ENV: "house-demo", PASSWORD_ENV: PASSWORDS["house-demo"]}
        with monkeypatch.context() as environment:
            for name, value in gateway_login.items():
                environment.setenv(name, value)
            chain.start_gateway("demo", "--zenoh-config", str(house_file), "--wait-s", "60")
        service = in_process(  # its bus and its settings as heatmpc serve's
            f"sqlite:///{tmp_path / 'heatmpc.db'}",
            zenoh_enabled=True,
            zenoh_mode="client",
            zenoh_connect=[chain.endpoint],
            zenoh_config_file=rendered("service-tls.json5", tls),
            zenoh_user="heatmpc-service",
            zenoh_password=PASSWORDS["heatmpc-service"],
            command_secret=chain.secret,
        )
        client = stack.enter_context(service)
        wait_for(lambda: client.get("/health").json()["zenoh"], 60, what="the service's bus")
        assert client.post("/api/v1/houses", json={"id": "demo", "mode": "mpc"}).status_code == 201

        house = stack.enter_context(house_session(chain.endpoint, house_file))
        heartbeats: queue.Queue = queue.Queue()
        house.declare_subscriber(
            "heatmpc/demo/gateway", lambda s: heartbeats.put(json.loads(s.payload.to_bytes()))
        )
        wait_for_subscribers(house, "heatmpc/demo/measurements", "heatmpc/demo/command")
        house.put(
            "heatmpc/demo/measurements",
            measurement(),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        beat = heartbeats.get(timeout=60)
        assert (parse_time(beat["slot"]), beat["source"]) == (START, "command")
        assert beat["commands_applied"] == 1
        samples = client.get("/api/v1/houses/demo/samples").json()
        assert [parse_time(s["time"]) for s in samples] == [START]

        # No certificate (the CA's to know the router by, the right login): refused.
        bare = json5_as_json(house_file)
        for key in ("connect_certificate", "connect_private_key"):
            del bare["transport"]["link"]["tls"][key]
        (tmp_path / "bare.json5").write_text(json.dumps(bare))
        # A certificate of house demo's name from another CA: refused too.
        for file in (tmp_path / "bare.json5", rendered("house-demo-tls.json5", stranger)):
            with pytest.raises(zenoh.ZError):
                house_session(chain.endpoint, file)
    finally:
        stack.close()
        chain.stop()


def test_the_openssl_recipe_in_router_tls_json5_makes_certificates_the_router_takes(tmp_path):
    """The comment's commands, run as written, then every login's client lets in."""
    if shutil.which("openssl") is None:
        pytest.skip("no openssl on this machine (Debian's package openssl)")
    comment = [
        line.removeprefix("//")
        for line in (ZENOH / "router-tls.json5").read_text().splitlines()
        if line.startswith("//")
    ]
    first = next(i for i, line in enumerate(comment) if "mkdir -p tls" in line)
    last = next(i for i, line in enumerate(comment) if line.strip() == "rm ./*.csr")
    recipe = "\n".join(line.removeprefix("   ") for line in comment[first + 1 : last + 1])
    tls = tmp_path / "tls"
    tls.mkdir()
    done = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", recipe],
        cwd=tls,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in tls.iterdir()) == sorted(
        ["ca.pem", "ca-key.pem", "router.pem", "router-key.pem"]
        + [f"{login}{suffix}" for login in PASSWORDS for suffix in (".pem", "-key.pem")]
    )
    (tls / "credentials.txt").write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = make_config("router", listen=[endpoint], file=rendered("router-tls.json5", tls))
    with zenoh.open(router):
        for login in PASSWORDS:
            client = make_config(
                "client",
                connect=[endpoint],
                file=rendered(CLIENT_FILES[login], tls),
                user=login,
                password=PASSWORDS[login],
            )
            zenoh.open(client).close()
