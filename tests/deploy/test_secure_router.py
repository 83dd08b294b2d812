"""docker/zenoh-router-secure.json5 for real: mTLS and access control on a loopback router.

Certificates come from openssl in tmp_path (a CA, the router, and one client per role);
the router and its clients are real Zenoh sessions over ``tls/localhost``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from rfidloc_client.local import free_port

SECURE = Path(__file__).parents[2] / "docker" / "zenoh-router-secure.json5"
ROLES = {
    "router": "router",
    "service": "rfidloc-service",
    "consumer": "consumer",
    "reader": "reader",
}


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)


def make_certs(d: Path) -> None:
    """A CA and one certificate per role (EC P-256), valid for localhost."""
    key = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    ca, ca_key = str(d / "ca.pem"), str(d / "ca-key.pem")
    _openssl("req", "-x509", *key, "-keyout", ca_key, "-out", ca, "-days", "2", "-subj", "/CN=ca")
    for name, cn in ROLES.items():
        ext = d / f"{name}.ext"
        ext.write_text(
            "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
            "keyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n"
        )
        csr, pem = str(d / f"{name}.csr"), str(d / f"{name}.pem")
        _openssl(
            "req", *key, "-keyout", str(d / f"{name}-key.pem"), "-out", csr, "-subj", f"/CN={cn}"
        )
        _openssl("x509", "-req", "-in", csr, "-CA", ca, "-CAkey", ca_key, "-CAcreateserial",
                 "-out", pem, "-days", "2", "-extfile", str(ext))  # fmt: skip


def client_config(endpoint: str, certs: Path, role: str | None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    tls: dict[str, object] = {"root_ca_certificate": str(certs / "ca.pem")}
    if role is not None:
        tls |= {
            "connect_private_key": str(certs / f"{role}-key.pem"),
            "connect_certificate": str(certs / f"{role}.pem"),
            "enable_mtls": True,
        }
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    return conf


@pytest.fixture
def secure_router(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make test certificates")
    make_certs(tmp_path)
    endpoint = f"tls/localhost:{free_port()}"
    text = SECURE.read_text().replace("/etc/zenoh/certs/", f"{tmp_path}/")
    conf = zenoh.Config.from_json5(text.replace("tls/[::]:7447", endpoint))
    router = zenoh.open(conf)
    try:
        yield endpoint, tmp_path
    finally:
        router.close()


def test_roles_are_enforced_by_the_router(secure_router: tuple[str, Path]) -> None:
    endpoint, certs = secure_router
    sessions = {
        role: zenoh.open(client_config(endpoint, certs, role))
        for role in ("service", "consumer", "reader")
    }
    service, consumer, reader = sessions["service"], sessions["consumer"], sessions["reader"]
    got: dict[str, list[str]] = {"service": [], "consumer": []}
    declared = []
    try:
        declared.append(
            service.declare_subscriber(
                "rfid/v1/*/reads/*", lambda s: got["service"].append(str(s.key_expr))
            )
        )
        declared.append(
            service.declare_queryable(
                "rfid/v1/*/poses/**", lambda q: q.reply("rfid/v1/lab/poses/r1", b"{}")
            )
        )
        declared.append(
            consumer.declare_subscriber(
                "rfid/v1/*/poses/**", lambda s: got["consumer"].append(str(s.key_expr))
            )
        )
        time.sleep(1.0)  # declarations propagate through the router
        reader.put("rfid/v1/lab/reads/fix0", b"{}")  # allowed: readers publish reads
        consumer.put("rfid/v1/lab/reads/forged", b"{}")  # denied: consumers only read poses
        reader.put("rfid/v1/lab/poses/fake", b"{}")  # denied: readers do not publish poses
        service.put("rfid/v1/lab/poses/r1", b"{}")  # allowed: the service publishes poses
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (got["service"] and got["consumer"]):
            time.sleep(0.05)
        time.sleep(0.5)  # let anything that should have been denied arrive, if it would
        assert got["service"] == ["rfid/v1/lab/reads/fix0"]
        assert got["consumer"] == ["rfid/v1/lab/poses/r1"]
        replies = [r.ok for r in consumer.get("rfid/v1/lab/poses/**", timeout=3.0)]
        assert [str(r.key_expr) for r in replies if r is not None] == ["rfid/v1/lab/poses/r1"]
    finally:
        for d in declared:
            d.undeclare()
        for s in sessions.values():
            s.close()


def test_a_client_without_a_certificate_is_refused(secure_router: tuple[str, Path]) -> None:
    endpoint, certs = secure_router
    with pytest.raises(zenoh.ZError):
        zenoh.open(client_config(endpoint, certs, None)).close()
