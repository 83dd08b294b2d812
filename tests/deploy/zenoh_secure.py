"""Helpers of the secure-router tests: openssl certificates and Zenoh client configs.

Certificates come from openssl in a tmp dir (a CA, the router, and one client per role);
every session stays on loopback with multicast scouting off and explicit endpoints.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import zenoh

#: file stem -> certificate common name (the mTLS router's ACL subjects match these)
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


def client_config(
    endpoint: str,
    certs: Path,
    role: str | None = None,
    *,
    usrpwd: tuple[str, str] | None = None,
    mode: str = "client",
    keep_trying: bool = False,
) -> zenoh.Config:
    """A TLS session to ``endpoint`` that checks the router against ``certs/ca.pem``.

    ``role``: present that role's client certificate (mTLS); ``usrpwd``: authenticate with
    (user, password); ``keep_trying``: open even when the connection fails and keep retrying
    in the background (``exit_on_failure: false``; a peer then opens with no transport).
    """
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if keep_trying:
        conf.insert_json5("connect/exit_on_failure", "false")
    tls: dict[str, object] = {"root_ca_certificate": str(certs / "ca.pem")}
    if role is not None:
        tls |= {
            "connect_private_key": str(certs / f"{role}-key.pem"),
            "connect_certificate": str(certs / f"{role}.pem"),
            "enable_mtls": True,
        }
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    if usrpwd is not None:
        user, password = usrpwd
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return conf
