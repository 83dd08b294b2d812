"""Helpers for the service tests: the server subprocess, metrics scraping, polling."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from prometheus_client.parser import text_string_to_metric_families

from rfidloc.ports import free_port

LAB = Path(__file__).parent / "data" / "lab.yaml"
WRITE_TOKEN = "write-secret-token"
READ_TOKEN = "read-secret-token"
WRITE = {"Authorization": f"Bearer {WRITE_TOKEN}"}
READ = {"Authorization": f"Bearer {READ_TOKEN}"}
MAX_PAYLOAD = 20_000
MAX_BODY = 60_000


@dataclass
class Server:
    """A running ``rfidloc serve`` subprocess."""

    db: Path
    log: Path
    sites: list[Path]
    http_port: int = field(default_factory=free_port)
    zenoh_port: int = field(default_factory=free_port)
    proc: subprocess.Popen[bytes] | None = None
    returncodes: list[int] = field(default_factory=list)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def zenoh_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    def start(self, *, with_sites: bool = True) -> None:
        env = {
            **os.environ,
            "RFIDLOC_ZENOH_LISTEN": json.dumps([self.zenoh_endpoint]),
            "RFIDLOC_API_TOKEN": WRITE_TOKEN,
            "RFIDLOC_READ_TOKEN": READ_TOKEN,
            "RFIDLOC_MAX_PAYLOAD_BYTES": str(MAX_PAYLOAD),
            "RFIDLOC_MAX_BODY_BYTES": str(MAX_BODY),
            "RFIDLOC_SNAPSHOT_INTERVAL_S": "0",
            "RFIDLOC_WS_KEEPALIVE_S": "0.5",
            "RFIDLOC_WORKERS": "2",
        }
        cmd = [sys.executable, "-m", "rfidloc.cli", "serve", "--port", str(self.http_port)]
        cmd += ["--db", str(self.db)]
        if with_sites:
            for site in self.sites:
                cmd += ["--site", str(site)]
        with self.log.open("ab") as log:
            self.proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 60  # generous: the machine is shared
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log.read_text()[-3000:]}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{self.url}/api/v1/ready", timeout=1).status_code == 200:
                    return
            time.sleep(0.1)
        raise RuntimeError(f"server not ready: {self.log.read_text()[-3000:]}")

    def stop(self) -> int | None:
        """SIGTERM (graceful: final snapshots), then SIGKILL if it hangs; returns the code."""
        proc, self.proc = self.proc, None
        if proc is None or proc.poll() is not None:
            return None if proc is None else proc.returncode
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
            raise
        self.returncodes.append(rc)
        return rc


def metric(client: httpx.Client, name: str, **labels: str) -> float:
    """Current value of a counter/gauge sample (0 when absent)."""
    text = client.get("/metrics").text
    total = 0.0
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items()):
                total += sample.value
    return total


def wait_for(predicate: Any, timeout: float = 10.0, interval: float = 0.05) -> Any:
    """Poll until ``predicate()`` is truthy; return its value or fail."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError("condition not met in time")
