"""Emulators as real processes over real Zenoh sessions on loopback."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.zenoh_config import session_config

pytestmark = pytest.mark.slow


class Peer:
    """A stand-in for the service: a Zenoh peer listening on one loopback port."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(session_config(listen=[endpoint]))  # multicast off
        self.keys: list[str] = []
        self.alive: list[tuple[str, str]] = []
        self.lock = threading.Lock()
        self.subs = [
            self.session.declare_subscriber(f"{wire.PREFIX}/**", self._on_sample),
            self.session.liveliness().declare_subscriber(
                f"{wire.PREFIX}/*/alive/**", self._on_alive, history=True
            ),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.keys.append(str(sample.key_expr))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.alive.append((str(sample.key_expr), str(sample.kind)))

    def count(self, part: str) -> int:
        with self.lock:
            return sum(1 for k in self.keys if part in k)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def peer(endpoint: str) -> Iterator[Peer]:
    p = Peer(endpoint)
    try:
        yield p
    finally:
        p.close()


def _wait(cond, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.1)
    return False


def test_emulator_publishes_holds_liveliness_reconnects_and_stops(
    endpoint: str, started: list[subprocess.Popen[bytes]]
) -> None:
    peer = Peer(endpoint)
    try:
        cmd = [sys.executable, "-m", "rfidloc.cli", "emulate", "mi-8reader", "--connect", endpoint]
        proc = subprocess.Popen([*cmd, "--duration", "120"], stdout=subprocess.PIPE)
        started.append(proc)
        token = wire.alive_reader_key("mi-8reader", "mi-hf")
        assert _wait(lambda: peer.count("/reads/mi-hf") >= 20, 40), "no reads arrived"
        assert peer.count("/odom/mi") > 0 and peer.count("/truth/mi") > 0
        assert any(k == token and "PUT" in kind for k, kind in peer.alive)
        # HF rounds every 50 ms, real time: about 20 per second
        n0, t0 = peer.count("/reads/mi-hf"), time.monotonic()
        time.sleep(2.0)
        rate = (peer.count("/reads/mi-hf") - n0) / (time.monotonic() - t0)
        assert 12.0 < rate < 30.0
    finally:
        peer.close()
    # the "service" restarts on the same endpoint: the emulator reconnects by itself
    time.sleep(1.0)
    peer = Peer(endpoint)
    try:
        assert _wait(lambda: peer.count("/reads/mi-hf") >= 10, 20), "no reconnect"
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
        assert proc.returncode == 0
        assert b"stopped" in out
        assert _wait(lambda: any(k == token and "DELETE" in kind for k, kind in peer.alive), 5)
    finally:
        peer.close()


def test_speed_runs_faster_than_real_time(
    peer: Peer, endpoint: str, started: list[subprocess.Popen[bytes]]
) -> None:
    cmd = [sys.executable, "-m", "rfidloc.cli", "emulate", "mi-8reader", "--connect", endpoint]
    cmd += ["--duration", "20", "--speed", "10"]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    started.append(proc)
    assert proc.wait(timeout=60) == 0
    assert time.monotonic() - t0 < 20.0  # 20 simulated seconds well under 20 wall seconds
    # 20 s of 50 ms steps: 401 HF batches, nothing lost (BLOCK congestion control)
    assert _wait(lambda: peer.count("/reads/mi-hf") >= 401, 5)
    assert peer.count("/reads/mi-hf") == 401
