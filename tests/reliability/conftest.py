"""Real parts for the reliability tests: ``rfidloc serve`` subprocesses, Zenoh on loopback.

Every process and session started here is stopped in ``finally`` blocks, by its own PID.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

from rfidloc.ports import free_port
from rfidloc.reliability.procs import Service
from rfidloc.zenoh_config import session_config

DATA = Path(__file__).parent / "data"
LAB = DATA / "lab.yaml"


def site_copy(tmp: Path, name: str) -> Path:
    """The lab site under another name, as a file in ``tmp``."""
    doc = yaml.safe_load(LAB.read_text())
    doc["name"] = name
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@contextmanager
def lab_service(tmp: Path, **options: Any) -> Iterator[Service]:
    """A started ``rfidloc serve`` of the lab site in ``tmp`` (``Service`` options), stopped
    on exit whatever happens."""
    service = Service(
        db=tmp / "db.sqlite3", log=tmp / "service.log", sites=[site_copy(tmp, "lab")], **options
    )
    try:
        service.start()
        yield service
    finally:
        service.stop()


def peer(endpoint: str) -> zenoh.Session:
    """A Zenoh peer of our own connected to ``endpoint`` (multicast off), once linked."""
    conf = session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[endpoint])
    session = zenoh.open(conf)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not list(session.info.peers_zid()):
        time.sleep(0.05)
    return session


@pytest.fixture
def service_factory(tmp_path: Path) -> Iterator[list[Service]]:
    """Append the :class:`Service` objects you create; they are stopped at teardown."""
    made: list[Service] = []
    try:
        yield made
    finally:
        for svc in made:
            svc.stop()


@pytest.fixture
def sessions() -> Iterator[list[zenoh.Session]]:
    """Append the Zenoh sessions you open; they are closed at teardown."""
    opened: list[zenoh.Session] = []
    try:
        yield opened
    finally:
        for s in opened:
            s.close()
