"""Real parts for the service tests: `rfidloc serve` in a subprocess, a Zenoh peer on loopback.

Every process and session started here is stopped in ``finally`` blocks, by its own PID.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import pytest
import zenoh
from service_support import LAB, READ, Server

from rfidloc.ports import free_port
from rfidloc.zenoh_config import session_config


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """The service with the lab site, tokens on, SQLite in a temporary folder."""
    tmp = tmp_path_factory.mktemp("service")
    srv = Server(db=tmp / "db.sqlite3", log=tmp / "server.log", sites=[LAB])
    try:
        srv.start()
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def bus(server: Server) -> Iterator[zenoh.Session]:
    """A Zenoh peer of our own, connected to the service's endpoint (multicast off)."""
    conf = session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[server.zenoh_endpoint])
    session = zenoh.open(conf)
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not list(session.info.peers_zid()):
            time.sleep(0.05)
        yield session
    finally:
        session.close()


@pytest.fixture(scope="module")
def http(server: Server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, headers=READ, timeout=10) as client:
        yield client
