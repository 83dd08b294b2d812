"""Helpers for the service tests: the server subprocess, metrics scraping, polling."""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Self

import httpx
import zenoh

from rfidloc import wire
from rfidloc.procs import ServeProcess
from rfidloc.reliability.procs import metric_samples

LAB = Path(__file__).parent / "data" / "lab.yaml"
WRITE_TOKEN = "write-secret-token"
READ_TOKEN = "read-secret-token"
WRITE = {"Authorization": f"Bearer {WRITE_TOKEN}"}
READ = {"Authorization": f"Bearer {READ_TOKEN}"}
MAX_PAYLOAD = 20_000
MAX_BODY = 60_000


@dataclass(kw_only=True)
class Server(ServeProcess):
    """``rfidloc serve`` with the service tests' settings (tokens, small payload and body
    limits, snapshots only at stop, a fast WebSocket keepalive, two workers; ``env`` wins)."""

    def environment(self) -> dict[str, str]:
        return {
            "RFIDLOC_API_TOKEN": WRITE_TOKEN,
            "RFIDLOC_READ_TOKEN": READ_TOKEN,
            "RFIDLOC_MAX_PAYLOAD_BYTES": str(MAX_PAYLOAD),
            "RFIDLOC_MAX_BODY_BYTES": str(MAX_BODY),
            "RFIDLOC_SNAPSHOT_INTERVAL_S": "0",
            "RFIDLOC_WS_KEEPALIVE_S": "0.5",
            "RFIDLOC_WORKERS": "2",
        } | super().environment()

    def start(self, *, with_sites: bool = True) -> Self:
        """Start it (without its site files: the sites come from SQLite) and wait until it
        is ready (generous: the machine is shared)."""
        sites, self.sites = self.sites, self.sites if with_sites else []
        try:
            super().start()
        finally:
            self.sites = sites
        self.wait_ready(timeout=60)
        return self


def metric(client: httpx.Client, name: str, **labels: str) -> float:
    """Current value of a counter/gauge sample (0 when absent)."""
    return metric_samples(client.get("/metrics").text, name, **labels)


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
