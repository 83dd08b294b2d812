"""What a flood of valid 88 KB batches from another process costs the service's memory.

Real parts: `rfidloc serve` (the lab site, tokens on) in a subprocess, a flooding process of
our own publishing fresh valid batches of the fixed reader's rounds over Zenoh as fast as
Zenoh takes them (``CongestionControl.BLOCK``). RSS is read from /proc before, during and
after the flood; the service's memory diagnostic (``RFIDLOC_TRACEMALLOC_PATH``, one
``SIGUSR1``) gives the RSS after glibc's ``malloc_trim(0)`` at the end.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from conftest import site_copy

from rfidloc.procs import wait_for
from rfidloc.reliability.procs import READ, Service, metric_samples, rss_kib

pytestmark = pytest.mark.timeout(240)

FLOODER = """
import itertools, json, signal, sys, time, zenoh
from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.zenoh_config import session_config
signal.signal(signal.SIGTERM, signal.default_int_handler)
s = zenoh.open(session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[sys.argv[1]]))
pub = s.declare_publisher(sys.argv[2], congestion_control=zenoh.CongestionControl.BLOCK)
seq, n, nbytes = itertools.count(1), 0, 0
reads = [{"epc": e, "rssi_dbm": -47.0, "phase_rad": None, "channel_mhz": None, "count": 1}
         for e in ("B0B0001", "B0B0002", "B0B0003")]
end = time.monotonic() + float(sys.argv[3])
wire.decode_reads(json.dumps([{"v": 1, "reader_id": "fix0", "seq": 1, "t": time.time(),
    "antenna": 1, "tx_power_dbm": None, "reads": reads, "clock_offset_s": None}]).encode())
print("ready", flush=True)
try:
    while time.monotonic() < end:
        t = time.time()
        payload = json.dumps([{"v": 1, "reader_id": "fix0", "seq": next(seq), "t": t,
            "antenna": 1, "tx_power_dbm": None, "reads": reads, "clock_offset_s": None}
            for _ in range(240)]).encode()
        pub.put(payload)
        n, nbytes = n + 1, nbytes + len(payload)
except KeyboardInterrupt:
    pass
finally:
    print(n, nbytes, flush=True)
    s.close()
"""
"""Floods key argv[2] for argv[3] seconds with fresh valid batches of 240 fixed-reader
rounds (about 88 KB each, the wire format written by hand so the flooder is not slowed by
the models; one is decoded first as a check), then prints the payloads and bytes sent."""

FLOOD_S = float(os.environ.get("RFIDLOC_MEMFLOOD_S", "6"))
SETTLE_S = float(os.environ.get("RFIDLOC_MEMFLOOD_SETTLE_S", "8"))


def _flood(endpoint: str, pid: int, flood_s: float) -> tuple[int, int, int]:
    """One :data:`FLOODER` run: (payloads sent, bytes sent, peak RSS KiB of ``pid``)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", FLOODER, endpoint, "rfid/v1/lab/reads/fix0", repr(flood_s)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        peak = rss_kib(pid)
        while proc.poll() is None:
            peak = max(peak, rss_kib(pid))
            time.sleep(0.25)
        sent, sent_bytes = (int(v) for v in proc.stdout.read().split())
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=20)
    return sent, sent_bytes, peak


def _flood_memory(
    tmp: Path, flood_s: float, settle_s: float, env: dict[str, str], floods: int = 1
) -> dict[str, Any]:
    """``floods`` floods of ``flood_s`` s, each followed by ``settle_s`` s of quiet, against one
    service; RSS (MiB) at start, peak and after each settle, then after ``malloc_trim(0)``."""
    trace = tmp / "mem.jsonl"
    svc = Service(
        db=tmp / "db.sqlite3",
        log=tmp / "service.log",
        sites=[site_copy(tmp, "lab")],
        env={"RFIDLOC_TRACEMALLOC_PATH": str(trace)} | env,
    )
    mib = 1024.0
    sent = sent_bytes = 0
    peaks, settled = [], []
    try:
        svc.start(timeout=120)  # a loaded 2-core host
        with httpx.Client(base_url=svc.url, headers=READ, timeout=60) as http:
            time.sleep(2.0)  # the start-up settles (first snapshot)
            rss0 = rss_kib(svc.pid)
            for _ in range(floods):
                n, nb, peak = _flood(svc.zenoh_endpoint, svc.pid, flood_s)
                sent, sent_bytes = sent + n, sent_bytes + nb
                time.sleep(settle_s)
                peaks.append(round(peak / mib, 1))
                settled.append(round(rss_kib(svc.pid) / mib, 1))
            seen = len(trace.read_text().splitlines()) if trace.exists() else 0
            os.kill(svc.pid, signal.SIGUSR1)  # the first one: RSS before and after malloc_trim
            wait_for(
                lambda: trace.exists() and len(trace.read_text().splitlines()) > seen,
                timeout=20,
            )
            head: dict[str, Any] = json.loads(trace.read_text().splitlines()[seen])
            text = http.get("/metrics").text
            ready = http.get("/api/v1/ready").status_code
    finally:
        svc.stop()

    def drop(reason: str) -> float:
        return metric_samples(text, "rfidloc_dropped_total", channel="reads", reason=reason)

    return {
        "floods": floods,
        "flood_s": flood_s,
        "payloads_sent": sent,
        "mb_sent": round(sent_bytes / 1e6, 1),
        "payloads_received": metric_samples(
            text, "rfidloc_payloads_received_total", channel="reads"
        ),
        "rounds_applied": metric_samples(text, "rfidloc_rounds_received_total", site="lab"),
        "rate_limited": drop("rate_limited"),
        "queue_full": drop("queue_full"),
        "rss_before_mib": round(rss0 / mib, 1),
        "rss_peak_mib": peaks,
        "rss_after_settle_mib": settled,
        "rss_before_trim_mib": round(head["rss_kib"] / mib, 1),
        "rss_after_malloc_trim_mib": round(head["rss_after_malloc_trim_kib"] / mib, 1),
        "ready_after": ready,
        "env": env,
    }


def test_a_flood_of_valid_batches_is_limited_and_its_memory_bounded(tmp_path: Path) -> None:
    """The flood is mostly refused before decoding (counted rate_limited), the service stays
    ready, and what RSS keeps after the flood is bounded (figures printed, quoted in
    docs/reliability.md)."""
    out = _flood_memory(tmp_path, FLOOD_S, SETTLE_S, {})
    print(json.dumps({"ingest_flood_memory": out}))
    assert out["ready_after"] == 200
    assert out["payloads_received"] >= 0.5 * out["payloads_sent"]
    assert out["rate_limited"] > 0
    kept = out["rss_after_malloc_trim_mib"] - out["rss_before_mib"]
    assert kept < 100, out


@pytest.mark.slow
def test_repeated_floods_do_not_add_up(tmp_path: Path) -> None:
    """Three 20 s floods, 10 s apart: what RSS keeps is a high-water mark reached by the
    first, not a leak that each flood adds to (figures printed)."""
    out = _flood_memory(tmp_path, 20.0, 10.0, {}, floods=3)
    print(json.dumps({"ingest_flood_memory_repeated": out}))
    assert out["ready_after"] == 200
    first, last = out["rss_after_settle_mib"][0], out["rss_after_settle_mib"][-1]
    grown = first - out["rss_before_mib"]
    assert last - first < max(0.5 * grown, 20.0), out
