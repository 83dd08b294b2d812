"""Real processes for the reliability tests and long runs: the service, emulators, a router.

Started and stopped by :mod:`rfidloc.procs` (by their own PID: SIGTERM, then SIGKILL;
``kill9`` is the crash under test). Zenoh sessions stay on loopback with multicast
scouting off.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Self

import httpx
from prometheus_client.parser import text_string_to_metric_families

from rfidloc.procs import ChildProcess, ServeProcess, wait_for
from rfidloc_client.local import router_process

WRITE_TOKEN = "reliability-write-token-4f1c"
READ_TOKEN = "reliability-read-token-9a2e"
WRITE = {"Authorization": f"Bearer {WRITE_TOKEN}"}
READ = {"Authorization": f"Bearer {READ_TOKEN}"}


def rss_kib(pid: int) -> int:
    """Resident set size of a process, KiB (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for pid {pid}")


_LIMITED = (
    "import os, resource, sys; n = int(sys.argv[1]); "
    "resource.setrlimit(resource.RLIMIT_FSIZE, (n, n)); os.execv(sys.argv[2], sys.argv[2:])"
)
"""Set ``RLIMIT_FSIZE`` to ``argv[1]``, then become the command after it (same PID)."""


@dataclass(kw_only=True)
class Service(ServeProcess):
    """``rfidloc serve`` with the reliability runs' settings: tokens on (``tokens``), a
    snapshot a second, a fast WebSocket keepalive, two workers (``env`` wins)."""

    tokens: bool = True
    file_size_limit: int | None = None
    """``RLIMIT_FSIZE`` of the process, bytes: the kernel refuses to grow any file it writes
    beyond this (a full disk, as SQLite sees it)."""

    def command(self) -> list[str]:
        cmd = super().command()
        if self.file_size_limit is None:
            return cmd
        return [sys.executable, "-c", _LIMITED, str(self.file_size_limit), *cmd]

    def environment(self) -> dict[str, str]:
        env = {
            "RFIDLOC_SNAPSHOT_INTERVAL_S": "1",
            "RFIDLOC_WS_KEEPALIVE_S": "0.5",
            "RFIDLOC_WORKERS": "2",
        }
        if self.tokens:
            env |= {"RFIDLOC_API_TOKEN": WRITE_TOKEN, "RFIDLOC_READ_TOKEN": READ_TOKEN}
        return env | super().environment()

    def start(self, *, wait_ready: bool = True, timeout: float = 40.0) -> Self:
        """Start it and, unless told not to, wait until it is ready."""
        super().start()
        if wait_ready:
            self.wait_ready(timeout)
        return self

    def log_text(self) -> str:
        """What it wrote so far."""
        return self.output()

    def client(self, headers: dict[str, str] | None = None) -> httpx.Client:
        """An HTTP client of it, with the read token unless ``headers`` says otherwise."""
        return httpx.Client(base_url=self.url, headers=READ if headers is None else headers)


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
) -> ChildProcess:
    """One ``rfidloc.emulate.unit`` process (client mode) publishing ``unit`` of ``scenario``,
    started."""
    cmd = [sys.executable, "-m", "rfidloc.emulate.unit", "--scenario", scenario, "--unit", unit]
    cmd += ["--epoch", repr(epoch), "--seed", str(seed), "--speed", repr(speed)]
    if duration_s is not None:
        cmd += ["--duration", repr(duration_s)]
    for ep in connect:
        cmd += ["--connect", ep]
    return ChildProcess(cmd, log).start()


def zenoh_router(endpoint: str, log: Path) -> ChildProcess:
    """The Python Zenoh router (stand-in for zenohd) listening on ``endpoint``, started and
    listening."""
    router = router_process(endpoint, log)
    seen = router.output().count("listening")  # the log may hold an earlier run's lines
    router.start()
    wait_for(
        lambda: router.output().count("listening") > seen or not router.running,
        15.0,
        what="the router listening",
    )
    if not router.running:
        raise RuntimeError(f"the Zenoh router exited: {router.output()[-2000:]}")
    return router
