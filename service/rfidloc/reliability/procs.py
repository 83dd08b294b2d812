"""Real processes for the reliability tests and long runs: the service, emulators, a router.

Every process is started with ``subprocess.Popen`` and stopped by its own PID (SIGTERM, then
SIGKILL); ``kill9`` is the crash under test. Zenoh sessions stay on loopback with multicast
scouting off (/work/shared/notes/zenoh.md).
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from prometheus_client.parser import text_string_to_metric_families

from rfidloc.ports import free_port

WRITE_TOKEN = "reliability-write-token-4f1c"
READ_TOKEN = "reliability-read-token-9a2e"
WRITE = {"Authorization": f"Bearer {WRITE_TOKEN}"}
READ = {"Authorization": f"Bearer {READ_TOKEN}"}


def stop_process(proc: subprocess.Popen[bytes] | None, timeout: float = 15.0) -> int | None:
    """SIGTERM, wait, then SIGKILL; returns the exit code (None if never started)."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    return proc.returncode


def kill9(proc: subprocess.Popen[bytes] | None) -> None:
    """SIGKILL (no clean-up of any kind) and reap."""
    if proc is not None and proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)


def rss_kib(pid: int) -> int:
    """Resident set size of a process, KiB (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for pid {pid}")


@dataclass
class Service:
    """A ``rfidloc serve`` subprocess with its own ports, database and log file."""

    db: Path
    log: Path
    sites: list[Path] = field(default_factory=list)
    env: dict[str, str] = field(default_factory=dict)
    tokens: bool = True
    http_port: int = field(default_factory=free_port)
    zenoh_port: int = field(default_factory=free_port)
    zenoh_connect: list[str] = field(default_factory=list)
    zenoh_mode: str = "peer"
    file_size_limit: int | None = None
    """``RLIMIT_FSIZE`` of the process, bytes: the kernel refuses to grow any file it writes
    beyond this (a full disk, as SQLite sees it)."""
    proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def zenoh_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    def environment(self) -> dict[str, str]:
        env = {
            **os.environ,
            "RFIDLOC_ZENOH_LISTEN": json.dumps([self.zenoh_endpoint]),
            "RFIDLOC_ZENOH_CONNECT": json.dumps(self.zenoh_connect),
            "RFIDLOC_ZENOH_MODE": self.zenoh_mode,
            "RFIDLOC_SNAPSHOT_INTERVAL_S": "1",
            "RFIDLOC_WS_KEEPALIVE_S": "0.5",
            "RFIDLOC_WORKERS": "2",
        }
        if self.tokens:
            env["RFIDLOC_API_TOKEN"] = WRITE_TOKEN
            env["RFIDLOC_READ_TOKEN"] = READ_TOKEN
        env.update(self.env)
        return env

    def start(self, *, wait_ready: bool = True, timeout: float = 40.0) -> None:
        cmd = [sys.executable, "-m", "rfidloc.cli", "serve", "--port", str(self.http_port)]
        cmd += ["--db", str(self.db)]
        for site in self.sites:
            cmd += ["--site", str(site)]
        limit = self.file_size_limit
        with self.log.open("ab") as log:
            self.proc = subprocess.Popen(
                cmd,
                env=self.environment(),
                stdout=log,
                stderr=subprocess.STDOUT,
                preexec_fn=None
                if limit is None
                else lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)),
            )
        if wait_ready:
            self.wait_ready(timeout)

    def wait_ready(self, timeout: float = 40.0) -> float:
        """Seconds until /ready answers 200 (raises if the process dies or time runs out)."""
        start = time.monotonic()
        while time.monotonic() - start < timeout:
            if self.proc is None or self.proc.poll() is not None:
                raise RuntimeError(f"service exited: {self.log_text()[-3000:]}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{self.url}/api/v1/ready", timeout=1).status_code == 200:
                    return time.monotonic() - start
            time.sleep(0.05)
        raise RuntimeError(f"service not ready: {self.log_text()[-3000:]}")

    def log_text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def client(self, headers: dict[str, str] | None = None) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=READ if headers is None else headers)

    def kill9(self) -> None:
        kill9(self.proc)
        self.proc = None

    def stop(self) -> int | None:
        proc, self.proc = self.proc, None
        return stop_process(proc)


def metric_samples(text: str, name: str, **labels: str) -> float:
    """Sum of the samples called ``name`` whose labels include ``labels``."""
    total = 0.0
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items()):
                total += sample.value
    return total


def metrics_by_label(text: str, name: str, label: str, **labels: str) -> dict[str, float]:
    """``{label value: sum}`` of the samples called ``name`` (filtered by ``labels``)."""
    out: dict[str, float] = {}
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items()):
                key = sample.labels.get(label, "")
                out[key] = out.get(key, 0.0) + sample.value
    return out


def wait_for(predicate: Callable[[], Any], timeout: float = 10.0, interval: float = 0.05) -> Any:
    """Poll until ``predicate()`` is truthy; return its value or raise AssertionError."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError("condition not met in time")


def emulator_unit(
    scenario: str,
    unit: str,
    connect: list[str],
    *,
    epoch: float,
    log: Path,
    seed: int = 1,
    speed: float = 1.0,
    duration_s: float | None = None,
) -> subprocess.Popen[bytes]:
    """One ``rfidloc.emulate.unit`` process (client mode) publishing ``unit`` of ``scenario``."""
    cmd = [sys.executable, "-m", "rfidloc.emulate.unit", "--scenario", scenario, "--unit", unit]
    cmd += ["--epoch", repr(epoch), "--seed", str(seed), "--speed", repr(speed)]
    if duration_s is not None:
        cmd += ["--duration", repr(duration_s)]
    for ep in connect:
        cmd += ["--connect", ep]
    with log.open("ab") as out:
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)


ROUTER_CODE = """
import signal, sys, threading, zenoh
from rfidloc.zenoh_config import router_config
conf = zenoh.Config.from_json5(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1] else None
if conf is None:
    conf = router_config([sys.argv[2]])
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *a: stop.set())
signal.signal(signal.SIGINT, lambda *a: stop.set())
session = zenoh.open(conf)
print("router up", flush=True)
try:
    stop.wait()
finally:
    session.close()
"""


def zenoh_router(endpoint: str, log: Path, *, json5: str | None = None) -> subprocess.Popen[bytes]:
    """A Python Zenoh router (stand-in for zenohd) listening on ``endpoint``, or on what
    ``json5`` (a whole config) says."""
    cmd = [sys.executable, "-c", ROUTER_CODE, json5 or "", endpoint]
    with log.open("ab") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
    wait_for(lambda: "router up" in log.read_text(errors="replace"), timeout=15)
    return proc
