"""Real servers for the service tests: `handgraph serve` subprocesses on 127.0.0.1 port 0.

A subprocess, not an in-process server, so that tests can send it signals (SIGTERM, SIGKILL)
and so that its worker processes are exactly what a user runs.
"""

from __future__ import annotations

import datetime
import os
from pathlib import Path

import pytest
from handgraph.estimators.simulation import simulate
from servers import ServerProcess, float32_detections


@pytest.fixture
def server_factory(tmp_path):
    started: list[ServerProcess] = []

    def make(*args: str, name: str = "data", workers: int = 2) -> ServerProcess:
        server = ServerProcess(tmp_path / name, *args, workers=workers)
        started.append(server)
        return server.start()

    yield make
    for server in started:
        server.stop()


@pytest.fixture(scope="module")
def shared_server(tmp_path_factory):
    """One plain server for the tests that need no special configuration."""
    server = ServerProcess(tmp_path_factory.mktemp("shared") / "data").start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    """One server with room for a thousand sessions, for the fuzz tests; still serving at the end."""
    folder = tmp_path_factory.mktemp("fuzz")
    config = folder / "server.toml"
    config.write_text("[limits]\nmax_sessions_per_principal = 1000\nmax_sessions = 1000\n")
    server = ServerProcess(folder / "data", "--config", str(config), workers=1).start()
    yield server
    assert server.health() == "SERVING", "the server is still serving after the fuzzing"
    server.stop()


@pytest.fixture(scope="session")
def stream_sequence():
    """60 frames, 4 cameras, 2 px noise with outliers and dropouts; float32 like the wire."""
    seq = simulate(60, 4, noise_px=2.0, outlier_fraction=0.03, dropout=0.05, seed=11)
    return seq.rig, float32_detections(seq.detections)


@pytest.fixture(scope="session")
def crew_sequence():
    """30 frames of level L3 (three people, 12 cameras): detections without identities (each
    view lists the hands it saw, under the detector's side labels), float32 like the wire."""
    from handgraph.estimators.simulation.operating_room import simulate_operating_room

    seq = simulate_operating_room("L3", frames=30, seed=1)
    return seq.rig, float32_detections(seq.detections)


@pytest.fixture(scope="session")
def long_sequence():
    """1,500 frames, 4 cameras: the reference method takes several times a deadline sized by
    the DLT upload of the same frames (test_service_errors). At 300 frames it took 1.6 s on an
    idle machine, as long as the deadline (1 s + 4 uploads), and sometimes ended between two
    progress steps after it: the deadline was then the client's alone, and no solve was given up."""
    seq = simulate(1500, 4, noise_px=2.0, seed=12)
    return seq.rig, float32_detections(seq.detections)


# ---- certificates ---------------------------------------------------------------------------


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _certificate(subject_cn: str, key, issuer_cn: str, issuer_key, ca: bool, san: bool = False):
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject_cn)]))
        .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer_cn)]))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
    )
    if san:
        builder = builder.add_extension(
            x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
    if not ca:
        builder = builder.add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False
        )
    return builder.sign(issuer_key, hashes.SHA256())


@pytest.fixture(scope="session")
def certificates(tmp_path_factory) -> dict[str, Path]:
    """A CA, a server certificate for 127.0.0.1 and a client certificate it signed, and a client
    certificate from an unrelated CA (untrusted). PEM files, made at test time."""
    from cryptography.hazmat.primitives import serialization

    folder = tmp_path_factory.mktemp("pki")
    paths: dict[str, Path] = {}

    def write(name: str, cert=None, key=None):
        if cert is not None:
            paths[f"{name}_cert"] = folder / f"{name}.pem"
            paths[f"{name}_cert"].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        if key is not None:
            paths[f"{name}_key"] = folder / f"{name}.key"
            paths[f"{name}_key"].write_bytes(
                key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
            )
            os.chmod(paths[f"{name}_key"], 0o600)

    ca_key = _key()
    write("ca", _certificate("handgraph test CA", ca_key, "handgraph test CA", ca_key, ca=True), ca_key)
    server_key = _key()
    write("server", _certificate("localhost", server_key, "handgraph test CA", ca_key, ca=False, san=True), server_key)
    client_key = _key()
    write("client", _certificate("skill-backend", client_key, "handgraph test CA", ca_key, ca=False), client_key)
    rogue_ca_key = _key()
    rogue_key = _key()
    write("rogue", _certificate("intruder", rogue_key, "rogue CA", rogue_ca_key, ca=False), rogue_key)
    return paths
