"""Start-up refusals and warnings of a real ``rfidloc serve`` process.

A configuration that would leave the service open or inconsistent stops it before anything
listens, with exit code 2 and one line naming the setting; a configuration that is allowed
but open is said loudly in the log.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from rfidloc.reliability.procs import Service

SERVE = [sys.executable, "-m", "rfidloc.cli", "serve"]


def _clean_env(**settings: str) -> dict[str, str]:
    """This shell's environment without any ``RFIDLOC_*``, plus ``settings``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RFIDLOC_")}
    env["RFIDLOC_ZENOH_ENABLED"] = "false"
    return env | settings


def _refused(tmp_path: Path, *args: str, **settings: str) -> str:
    """Run ``rfidloc serve`` expecting a refusal: exit 2 within seconds; its one line."""
    proc = subprocess.run(
        [*SERVE, "--db", str(tmp_path / "db.sqlite3"), "--port", "0", *args],
        env=_clean_env(**settings),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


@pytest.mark.parametrize("name", ["RFIDLOC_API_TOKEN", "RFIDLOC_READ_TOKEN"])
@pytest.mark.parametrize("value", ["", "   "])
def test_an_empty_token_variable_is_a_configuration_error(
    tmp_path: Path, name: str, value: str
) -> None:
    line = _refused(tmp_path, **{name: value})
    assert line.startswith("rfidloc serve: ") and name in line and "empty" in line
    assert not (tmp_path / "db.sqlite3").exists(), "nothing opens before the settings hold"


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.0.2.10"])
def test_no_write_token_beyond_loopback_refuses_to_start(tmp_path: Path, host: str) -> None:
    line = _refused(tmp_path, "--host", host)
    assert f"RFIDLOC_HOST={host}" in line and "RFIDLOC_API_TOKEN" in line
    assert "RFIDLOC_ALLOW_OPEN_NETWORK" in line


def test_beyond_loopback_needs_a_write_token_or_an_explicit_setting() -> None:
    """The same rule, on the settings alone (no process may listen beyond loopback here)."""
    from pydantic import ValidationError

    from rfidloc.service.settings import ServiceSettings

    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.2"):
        assert ServiceSettings(host=host).api_token is None
    ServiceSettings(host="0.0.0.0", api_token="w")  # type: ignore[arg-type]
    ServiceSettings(host="0.0.0.0", allow_open_network=True)
    with pytest.raises(ValidationError):
        ServiceSettings(host="0.0.0.0", read_token="r")  # type: ignore[arg-type]


def test_a_second_instance_on_the_same_data_directory_refuses_to_start(
    tmp_path: Path, service_factory: list[Service]
) -> None:
    """Both used to start and write one history (1,045 rows for 570 seqs in 30 s)."""
    first = Service(db=tmp_path / "db.sqlite3", log=tmp_path / "first.log", tokens=False)
    service_factory.append(first)
    first.start()
    assert first.proc is not None
    line = _refused(tmp_path, "--db", str(tmp_path / "db.sqlite3"))
    assert f"pid {first.proc.pid}" in line and "RFIDLOC_DB_PATH" in line, line
    assert httpx.get(f"{first.url}/api/v1/ready").status_code == 200
    first.kill9()  # the kernel releases the lock of a crashed holder
    second = Service(db=tmp_path / "db.sqlite3", log=tmp_path / "second.log", tokens=False)
    service_factory.append(second)
    second.start()
