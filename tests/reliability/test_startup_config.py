"""Start-up refusals and warnings of a real ``rfidloc serve`` process.

A configuration that would leave the service open or inconsistent stops it before anything
listens, with exit code 2 and one line naming the setting; a configuration that is allowed
but open is said loudly in the log.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from conftest import site_copy

from rfidloc.reliability.procs import WRITE, Service, wait_for

BOX = ("B0B0001", "B0B0002", "B0B0003")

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


def test_a_short_bus_key_is_a_configuration_error(tmp_path: Path) -> None:
    """RFIDLOC_BUS_KEY signs what the service puts on the bus: a guessable one is refused,
    without echoing it."""
    line = _refused(tmp_path, RFIDLOC_BUS_KEY="short-key")
    assert line.startswith("rfidloc serve: ") and "RFIDLOC_BUS_KEY" in line
    assert "16 characters" in line and "short-key" not in line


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


def test_a_full_disk_at_start_up_runs_read_only_in_memory_and_says_so(
    tmp_path: Path, service_factory: list[Service]
) -> None:
    """The stored site and a start-up file both load; reads become poses (in memory); /ready
    is 200 and says storage is read-only, with the reason (it was `Application startup
    failed`)."""
    db = tmp_path / "db.sqlite3"
    stored = Service(db=db, log=tmp_path / "first.log", sites=[site_copy(tmp_path, "stored")])
    service_factory.append(stored)
    stored.start()
    stored.stop()  # clean: the WAL is folded into the database, -wal and -shm removed
    size = db.stat().st_size
    full = Service(
        db=db,
        log=tmp_path / "full.log",
        sites=[site_copy(tmp_path, "lab")],
        file_size_limit=16 * 1024,  # below the database and SQLite's 32 KiB -shm: nothing grows
    )
    service_factory.append(full)
    full.start()
    assert db.stat().st_size == size
    with full.client() as http:
        ready = http.get("/api/v1/ready")
        assert ready.status_code == 200
        doc = ready.json()
        assert doc["storage"] is False and doc["storage_mode"] == "read-only", doc
        assert str(db) in doc["storage_error"] and doc["sites"] == ["lab", "stored"]
        assert http.get("/api/v1/sites/stored").status_code == 200
        reads = [{"epc": e, "rssi_dbm": -50.0 - 3 * i} for i, e in enumerate(BOX)]
        for seq in range(1, 4):
            rnd = {"v": 1, "reader_id": "fix0", "seq": seq, "t": time.time(), "antenna": 1}
            r = http.post("/api/v1/sites/lab/reads", json=rnd | {"reads": reads}, headers=WRITE)
            assert r.status_code == 202, r.text
        wait_for(lambda: http.get("/api/v1/sites/lab/entities/box/pose").status_code == 200)
        put = http.put(
            "/api/v1/sites/lab", json=http.get("/api/v1/sites/lab").json(), headers=WRITE
        )
        assert put.status_code == 503 and "storage unavailable" in put.json()["detail"]
    assert full.stop() in (0, -15)  # the final snapshots fail too, counted, not a crash
    assert "Traceback" not in full.log_text()
