"""A Mosquitto broker of the test's own: Debian's ``/usr/sbin/mosquitto``, started as a process.

Its configuration is written by the test: two listeners on free loopback ports, both
refusing anonymous clients (``allow_anonymous false``) and taking the logins of a password
file made with ``mosquitto_passwd -b``: a plain one, and a TLS one whose certificate is
signed by a CA the test generates (with the ``cryptography`` package when it is installed,
else with the openssl command). Without mosquitto the test is skipped, and with ``CI=true``
it fails, as the PostgreSQL and browser tests do.
"""

from __future__ import annotations

import contextlib
import datetime
import getpass
import ipaddress
import os
import queue
import shutil
import socket
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from service.ports import free_port
from tests.support.waiting import wait_for

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
MOSQUITTO_PASSWD = shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd"
INSTALL = "apt-get install -y mosquitto"
START_TIMEOUT_S = 15.0

USERS = {
    "heatmpc-service": "service-secret-pw",
    "house-h1": "house-h1-pw",
}
"""The logins of the broker's password file: the service's and a house's."""


def require_mosquitto() -> None:
    """Return if Debian's mosquitto is installed; else skip, or fail with ``CI=true``."""
    if os.access(MOSQUITTO, os.X_OK) and os.access(MOSQUITTO_PASSWD, os.X_OK):
        return
    message = f"Mosquitto is not installed (no {MOSQUITTO}): {INSTALL}"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(message)
    pytest.skip(message)


@dataclass
class Broker:
    """A running broker: where it listens, its logins, the CA its TLS listener is signed by."""

    workdir: Path
    host: str = "127.0.0.1"
    port: int = field(default_factory=free_port)
    tls_port: int = field(default_factory=free_port)
    users: dict[str, str] = field(default_factory=lambda: dict(USERS))
    process: subprocess.Popen[bytes] | None = None

    @property
    def username(self) -> str:
        return "heatmpc-service"

    @property
    def password(self) -> str:
        return self.users[self.username]

    @property
    def ca_file(self) -> Path:
        return self.workdir / "ca.pem"

    @property
    def url(self) -> str:
        return f"mqtt://{self.host}:{self.port}"

    @property
    def tls_url(self) -> str:
        return f"mqtts://{self.host}:{self.tls_port}"

    @property
    def log_file(self) -> Path:
        return self.workdir / "mosquitto.log"

    def configure(self) -> None:
        """The password file, the certificates and ``mosquitto.conf`` in ``workdir``."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        passwords = self.workdir / "passwd"
        passwords.write_text("")
        for user, password in self.users.items():
            subprocess.run(
                [MOSQUITTO_PASSWD, "-b", str(passwords), user, password],
                check=True,
                capture_output=True,
            )
        write_certificates(self.workdir, self.host)
        (self.workdir / "mosquitto.conf").write_text(
            "\n".join(
                [
                    # Started as root, mosquitto would become the user "mosquitto", who may not
                    # read the test's files: it stays whoever started it.
                    f"user {getpass.getuser()}",
                    "per_listener_settings false",
                    "allow_anonymous false",
                    f"password_file {passwords}",
                    "persistence false",
                    # A subscriber's queue is 1000 messages by default, past which QoS 1
                    # messages are dropped: a burst of a test's (or a bench's) must all arrive.
                    "max_queued_messages 100000",
                    f"log_dest file {self.log_file}",
                    "log_type all",
                    "connection_messages true",
                    f"listener {self.port} {self.host}",
                    f"listener {self.tls_port} {self.host}",
                    f"cafile {self.ca_file}",
                    f"certfile {self.workdir / 'server.pem'}",
                    f"keyfile {self.workdir / 'server.key'}",
                    "",
                ]
            )
        )

    def start(self) -> None:
        """Start the broker; return once both listeners accept connections."""
        self.process = subprocess.Popen(
            [MOSQUITTO, "-c", str(self.workdir / "mosquitto.conf")],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        for port in (self.port, self.tls_port):
            wait_for(
                lambda port=port: self._accepts(port),
                START_TIMEOUT_S,
                what=f"mosquitto listening on {self.host}:{port} (log: {self.log_file})",
            )

    def _accepts(self, port: int) -> bool:
        if self.process is not None and self.process.poll() is not None:
            stderr = self.process.stderr.read().decode() if self.process.stderr else ""
            raise AssertionError(f"mosquitto exited with {self.process.returncode}: {stderr}")
        with contextlib.suppress(OSError), socket.create_connection((self.host, port), 0.5):
            return True
        return False

    def stop(self) -> None:
        """Stop the broker (SIGTERM, then SIGKILL) and wait until it has exited."""
        if self.process is None:
            return
        process, self.process = self.process, None
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)
        if process.stderr is not None:
            process.stderr.close()

    def restart(self) -> None:
        """Stop the broker and start it again on the same ports: every client is cut off."""
        self.stop()
        self.start()

    def log(self) -> str:
        return self.log_file.read_text(errors="replace") if self.log_file.exists() else ""


@contextlib.contextmanager
def running_broker(workdir: Path) -> Iterator[Broker]:
    """A configured and started broker in ``workdir``, stopped on leaving."""
    require_mosquitto()
    broker = Broker(workdir)
    broker.configure()
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()


def write_certificates(workdir: Path, host: str) -> None:
    """``ca.pem`` and ``server.pem``/``server.key`` (for ``host``, signed by the CA)."""
    try:
        import cryptography  # noqa: F401
    except ImportError:
        _openssl_certificates(workdir, host)
    else:
        _cryptography_certificates(workdir, host)


def _cryptography_certificates(workdir: Path, host: str) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)
    valid = (now - datetime.timedelta(hours=1), now + datetime.timedelta(days=1))
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "heatmpc test CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(valid[0])
        .not_valid_after(valid[1])
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    server_key = ec.generate_private_key(ec.SECP256R1())
    server = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, host)]))
        .issuer_name(ca_name)
        .public_key(server_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(valid[0])
        .not_valid_after(valid[1])
        .add_extension(
            x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address(host))]),
            critical=False,
        )
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
        )
        .sign(ca_key, hashes.SHA256())
    )
    pem = serialization.Encoding.PEM
    (workdir / "ca.pem").write_bytes(ca.public_bytes(pem))
    (workdir / "server.pem").write_bytes(server.public_bytes(pem))
    (workdir / "server.key").write_bytes(
        server_key.private_bytes(
            pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
    )


def _openssl_certificates(workdir: Path, host: str) -> None:
    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=workdir)

    curve = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    openssl(
        "req", "-x509", *curve, "-keyout", "ca.key", "-out", "ca.pem", "-days", "1",
        "-subj", "/CN=heatmpc test CA",
    )  # fmt: skip
    openssl(
        "req", *curve, "-keyout", "server.key", "-out", "server.csr", "-subj", f"/CN={host}",
    )  # fmt: skip
    (workdir / "server.ext").write_text(f"subjectAltName=IP:{host}\nbasicConstraints=CA:FALSE\n")
    openssl(
        "x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "server.pem", "-days", "1", "-extfile", "server.ext",
    )  # fmt: skip


def wait_for_log(broker: Broker, text: str, timeout_s: float = 10.0) -> str:
    """The broker's log once it holds ``text``."""
    return wait_for(lambda: broker.log() if text in broker.log() else "", timeout_s, what=text)


class Peer:
    """A client of the test on the broker (paho, as heatmpc builds its clients): what it
    hears on its subscriptions is in ``messages``, ``(topic, payload, retained)``; it
    subscribes again after every reconnection."""

    def __init__(
        self,
        broker: Broker,
        subscriptions: list[str],
        *,
        user: str = "house-h1",
        password: str | None = None,
        tls: bool = False,
    ):
        from service.bus.mqtt_bus import make_client

        self.messages: queue.Queue[tuple[str, bytes, bool]] = queue.Queue()
        self._aside: list[tuple[str, bytes, bool]] = []
        self.subscriptions = subscriptions
        self.subscribed = threading.Event()
        self.client = make_client(
            broker.tls_url if tls else broker.url,
            client_id=f"test-{user}-{uuid.uuid4().hex[:8]}",
            username=user,
            password=broker.users[user] if password is None else password,
            ca_file=broker.ca_file if tls else None,
        )
        self.client.on_connect = self._on_connect
        self.client.on_subscribe = lambda *_: self.subscribed.set()
        self.client.on_disconnect = lambda *_: self.subscribed.clear()
        self.client.on_message = lambda _c, _u, m: self.messages.put(
            (m.topic, bytes(m.payload), bool(m.retain))
        )
        self.client.connect_async(broker.host, broker.tls_port if tls else broker.port)
        self.client.loop_start()

    def _on_connect(self, client: Any, _u: Any, _f: Any, reason: Any, _p: Any) -> None:
        if reason.is_failure:
            return
        if self.subscriptions:
            client.subscribe([(topic, 1) for topic in self.subscriptions])
        else:
            self.subscribed.set()

    def wait_subscribed(self, timeout_s: float = 10.0) -> Peer:
        assert self.subscribed.wait(timeout_s), "the test's client never got its subscriptions"
        return self

    def publish(self, topic: str, payload: str | bytes) -> None:
        """Publish with QoS 1 and wait for the broker's acknowledgement."""
        info = self.client.publish(topic, payload, qos=1)
        info.wait_for_publish(timeout=10.0)
        assert info.is_published(), f"the broker did not acknowledge a publish on {topic}"

    def next(self, topic: str, timeout_s: float = 15.0) -> tuple[bytes, bool]:
        """The first message heard on ``topic`` and not taken yet (others stay for later)."""
        for i, (got, payload, retained) in enumerate(self._aside):
            if got == topic:
                del self._aside[i]
                return payload, retained
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"heard nothing on {topic} in {timeout_s} s")
            try:
                got, payload, retained = self.messages.get(timeout=left)
            except queue.Empty:
                continue
            if got == topic:
                return payload, retained
            self._aside.append((got, payload, retained))

    def heard(self) -> list[tuple[str, bytes, bool]]:
        """Everything heard and not yet taken."""
        out, self._aside = self._aside, []
        while True:
            try:
                out.append(self.messages.get_nowait())
            except queue.Empty:
                return out

    def take(self, wanted: Callable[[str], bool]) -> list[tuple[str, bytes, bool]]:
        """What was heard on the topics ``wanted`` says, taken; the rest stays for later."""
        heard = self.heard()
        self._aside = [m for m in heard if not wanted(m[0])]
        return [m for m in heard if wanted(m[0])]

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()
