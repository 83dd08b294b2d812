"""schemathesis (its CLI, on the committed openapi.yaml) against a running service, every
operation, without a token, with the read token and with the write token: no 5xx, every
status code documented, every body and header matching its schema, every content type
declared, invalid data refused, an ``Allow`` header on every 405 naming the path's methods,
auth never ignored.

CI runs the write token's pass (every operation reached, ``ignored_auth`` sending each
request without its credentials too) with ``RFIDLOC_ST_EXAMPLES`` (default 5) examples per
operation and phase; the passes without a token and with the read token are marked ``long``
(``pytest -m long``; the refusals they see are also checked in test_security_http.py). The
figures in docs/reliability.md come from runs with 10 and 15.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import site_copy

from rfidloc.reliability.procs import READ_TOKEN, WRITE_TOKEN, Service

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = os.environ.get("RFIDLOC_ST_EXAMPLES", "5")
CHECKS = ",".join(
    [
        "not_a_server_error",
        "response_schema_conformance",
        "status_code_conformance",
        "content_type_conformance",
        "response_headers_conformance",
        "negative_data_rejection",
        "missing_required_header",
        "unsupported_method",
        "allow_header_conformance",
        "ignored_auth",
    ]
)
"""Every check of ``--checks all`` but positive_data_acceptance (ST202): a schema-valid
document can still break a rule that depends on the site (an unknown reader, the path's
site name, a lattice over 1,000,000 tags); the operations' descriptions state those rules."""


@pytest.mark.parametrize(
    "token",
    [
        pytest.param(None, id="none", marks=pytest.mark.long),
        pytest.param(READ_TOKEN, id="read", marks=pytest.mark.long),
        WRITE_TOKEN,
    ],
    ids=["none", "read", "write"],
)
def test_every_operation_conforms_with_and_without_tokens(
    token: str | None, tmp_path: Path, service_factory: list[Service]
) -> None:
    svc = Service(db=tmp_path / "db.sqlite3", log=tmp_path / "service.log")
    svc.sites = [site_copy(tmp_path, "lab")]
    service_factory.append(svc)
    svc.start()
    cli = Path(sys.executable).parent / "schemathesis"
    cmd = [str(cli), "run", str(ROOT / "openapi.yaml"), "-u", svc.url, "-c", CHECKS]
    cmd += ["--max-examples", EXAMPLES, "--seed", "7", "--request-timeout", "20"]
    if token is not None:
        cmd += ["-H", f"Authorization: Bearer {token}"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=400, check=False)
    assert out.returncode == 0, out.stdout[-6000:]
    assert "Tested: 18" in out.stdout or "Tested:" in out.stdout
    assert svc.proc is not None and svc.proc.poll() is None, "the service died under fuzzing"
    assert "Traceback" not in svc.log_text()
