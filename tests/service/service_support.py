"""Helpers for the service tests: the server subprocess, metrics scraping, polling."""

from __future__ import annotations

import contextlib
import itertools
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
import zenoh
from prometheus_client.parser import text_string_to_metric_families

from rfidloc import wire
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
    env: dict[str, str] = field(default_factory=dict)
    """More ``RFIDLOC_*`` settings (they win over the defaults below)."""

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
            **self.env,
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


EPC = "E2001234"
SEQ = itertools.count(1)
"""seq of the lab site's reader rounds (one counter: every reader's seq increases)."""
_odom_seq = itertools.count(1)


def uhf_sweep(t: float, seen_on: int = 1) -> list[wire.ReadRound]:
    """One UHF sweep of r1 (2 antennas x 2 power levels); the tag answers on ``seen_on``."""
    return [
        wire.ReadRound(
            reader_id="uhf0",
            seq=next(SEQ),
            t=t,
            antenna=ant,
            tx_power_dbm=pw,
            reads=[wire.TagRead(epc=EPC, rssi_dbm=-60.0)] if ant == seen_on else [],
        )
        for ant in (1, 2)
        for pw in (15.0, 30.0)
    ]


def odom(t: float) -> wire.Odometry:
    return wire.Odometry(robot_id="r1", seq=next(_odom_seq), t=t, dx=0.1, dy=0.0, dtheta=0.02)


def hf_round(t: float) -> wire.ReadRound:
    return wire.ReadRound(
        reader_id="hf0", seq=next(SEQ), t=t, antenna=1, reads=[wire.TagRead(epc="F1000012")]
    )


def box_round(t: float) -> wire.ReadRound:
    rssi = [-46.3, -49.3, -47.6]
    epcs = ["B0B0001", "B0B0002", "B0B0003"]
    return wire.ReadRound(
        reader_id="fix0",
        seq=next(SEQ),
        t=t,
        antenna=1,
        reads=[wire.TagRead(epc=e, rssi_dbm=v) for e, v in zip(epcs, rssi, strict=True)],
    )


def publish_everything(bus: zenoh.Session, steps: int = 3) -> None:
    """``steps`` rounds of every lab reader, plus odometry, 60 ms apart."""
    for _ in range(steps):
        t = time.time()
        bus.put(wire.odom_key("lab", "r1"), wire.encode(odom(t)))
        bus.put(wire.reads_key("lab", "uhf0"), wire.encode(uhf_sweep(t)))
        bus.put(wire.reads_key("lab", "hf0"), wire.encode(hf_round(t)))
        bus.put(wire.reads_key("lab", "fix0"), wire.encode(box_round(t)))
        time.sleep(0.06)
