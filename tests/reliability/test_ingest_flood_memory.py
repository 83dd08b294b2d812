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


def _rss_parts(pid: int) -> dict[str, float]:
    """RssAnon (heap), RssFile (mapped files) and RssShmem (e.g. SQLite's -shm), MiB."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("RssAnon", "RssFile", "RssShmem"):
            out[name] = round(int(value.split()[0]) / 1024, 1)
    return out


def _signal_trace(pid: int, trace: Path) -> dict[str, Any]:
    """One ``SIGUSR1`` to the service's memory diagnostic; the line it appended."""
    seen = len(trace.read_text().splitlines()) if trace.exists() else 0
    os.kill(pid, signal.SIGUSR1)
    wait_for(lambda: trace.exists() and len(trace.read_text().splitlines()) > seen, timeout=60)
    line: dict[str, Any] = json.loads(trace.read_text().splitlines()[seen])
    return line


def _flood_memory(
    tmp: Path,
    flood_s: float,
    settle_s: float,
    env: dict[str, str],
    floods: int = 1,
    traced: bool = False,
) -> dict[str, Any]:
    """``floods`` floods of ``flood_s`` s, each followed by ``settle_s`` s of quiet, against one
    service; RSS (MiB) at start, peak and after each settle, then after ``malloc_trim(0)``.
    ``traced``: tracemalloc runs from the first settle on, and the result has what grew most
    (by traceback) over the later floods."""
    trace = tmp / "mem.jsonl"
    svc = Service(
        db=tmp / "db.sqlite3",
        log=tmp / "service.log",
        sites=[site_copy(tmp, "lab")],
        env={"RFIDLOC_TRACEMALLOC_PATH": str(trace), "RFIDLOC_TRACEMALLOC_FRAMES": "6"} | env,
    )
    mib = 1024.0
    sent = sent_bytes = 0
    peaks, settled, parts = [], [], []
    head: dict[str, Any] = {}
    grown: list[Any] = []
    try:
        svc.start(timeout=120)  # a loaded 2-core host
        with httpx.Client(base_url=svc.url, headers=READ, timeout=60) as http:
            time.sleep(2.0)  # the start-up settles (first snapshot)
            rss0 = rss_kib(svc.pid)
            for i in range(floods):
                n, nb, peak = _flood(svc.zenoh_endpoint, svc.pid, flood_s)
                sent, sent_bytes = sent + n, sent_bytes + nb
                time.sleep(settle_s)
                peaks.append(round(peak / mib, 1))
                settled.append(round(rss_kib(svc.pid) / mib, 1))
                parts.append(_rss_parts(svc.pid))
                if traced and i == 0:  # the first one: RSS before and after malloc_trim
                    head = _signal_trace(svc.pid, trace)
            if traced:
                grown = _signal_trace(svc.pid, trace)["top"][:8]
            else:
                head = _signal_trace(svc.pid, trace)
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
        "rss_before_trim_mib": round(head["rss_kib"] / mib, 1),  # after the first, if traced
        "rss_after_malloc_trim_mib": round(head["rss_after_malloc_trim_kib"] / mib, 1),
        "rss_parts_after_settle_mib": parts,
        "ready_after": ready,
        "env": env,
        **({"top_growth": grown} if traced else {}),
    }


@pytest.mark.long  # 40 s; the query flood and the per-key budgets stay in the default suite
def test_a_flood_of_valid_batches_is_limited_and_its_memory_bounded(tmp_path: Path) -> None:
    """Two flooding sessions one after the other: the flood is partly refused (counted
    rate_limited), the service stays ready, no peer's shared memory stays mapped in it
    (RssShmem), and what RSS keeps after the floods is bounded (figures printed)."""
    out = _flood_memory(tmp_path, FLOOD_S, SETTLE_S, {}, floods=2)
    print(json.dumps({"ingest_flood_memory": out}))
    assert out["ready_after"] == 200
    assert out["payloads_received"] >= 0.5 * out["payloads_sent"]
    assert out["rate_limited"] > 0
    assert all(p["RssShmem"] < 1.0 for p in out["rss_parts_after_settle_mib"]), out
    kept = out["rss_after_malloc_trim_mib"] - out["rss_before_mib"]
    assert kept < 100, out


@pytest.mark.long
@pytest.mark.timeout(900)
def test_repeated_floods_do_not_add_up(tmp_path: Path) -> None:
    """Four 20 s floods, each from a new session, 10 s apart, with Zenoh shared memory off
    (the default) and on: off, what RSS keeps is a high-water mark reached by the first
    floods, not growth that each adds to; on, every flooding session leaves its 16 MiB
    pool mapped (figures printed)."""
    results = {}
    for name, env in (("shm_off", {}), ("shm_on", {"RFIDLOC_ZENOH_SHARED_MEMORY": "true"})):
        (tmp_path / name).mkdir()
        results[name] = _flood_memory(tmp_path / name, 20.0, 10.0, env, floods=4)
    print(json.dumps({"ingest_flood_memory_repeated": results}))
    off, on = results["shm_off"], results["shm_on"]
    assert off["ready_after"] == 200
    second, last = off["rss_after_settle_mib"][1], off["rss_after_settle_mib"][-1]
    assert last - second < 20.0, off
    shm = [p["RssShmem"] for p in on["rss_parts_after_settle_mib"]]
    assert shm[-1] > shm[0] + 15.0, on  # the control: the pools of later sessions add up
