"""A slow WebSocket consumer is isolated: its buffer is bounded, it is told exactly what it
missed, and the other clients and ingestion do not slow down (issue 7).

The slow client really backs up. Before connecting, its socket gets a 4 KiB receive buffer
and a 1,400-byte MSS (a slow link): the service's kernel send buffer then stays small (with
loopback's 64 KiB segments it grew to ~2.9 MB and absorbed everything), so after ~110 KB the
transport passes uvicorn's 64 KiB write high-water mark and uvicorn's ``send`` waits. That
wait is the slow client's own coroutine; the hub only ``put_nowait``s into its bounded queue
(``ws_queue_max`` batches), counting the overflow.

The main test runs two phases side by side in one service: A with ``FAST`` reading clients,
B with the same clients plus the slow one, and compares the fast clients' delivery delay
(receive time minus the pose's ``t_update``) in B with A as a ratio. The second test drops a
client whose send stays blocked ``ws_send_timeout_s`` and counts what it never got.
"""

from __future__ import annotations

import asyncio
import json
import random
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import websockets
import yaml
import zenoh
from conftest import LAB, peer

from rfidloc import wire
from rfidloc.procs import wait_for
from rfidloc.reliability.procs import READ_TOKEN, Service, metric_samples

pytestmark = pytest.mark.timeout(150)

N_OBJECTS = 20
"""Boxes on the fixed reader; with ``max_batch`` 1 every round gives each of them a pose."""
ROUND_HZ = 20.0
FAST = 3
PHASE_S = 8.0
QUEUE_MAX = 40
"""Batches; a batch carries at most one pose per object (today all of one round: 2 s)."""
PIPE_MAX_BYTES = 1 << 20
"""Generous bound on what the service and both kernels hold for one stuck client (~110 KB)."""


def _service(tmp: Path, made: list[Service], **env: str) -> Service:
    """``rfidloc serve`` with the lab site carrying ``N_OBJECTS`` three-tag boxes on fix0."""
    doc = yaml.safe_load(LAB.read_text())
    box = doc["objects"][0]
    doc["objects"] = [
        {
            **box,
            "id": f"box{i:03d}",
            "tags": [{**t, "epc": e} for t, e in zip(box["tags"], tags, strict=True)],
        }
        for i, tags in enumerate(_epcs())
    ]
    site = tmp / "lab.yaml"
    site.write_text(yaml.safe_dump(doc))
    svc = Service(db=tmp / "db.sqlite3", log=tmp / "service.log", sites=[site])
    svc.env = {
        "RFIDLOC_WS_QUEUE_MAX": str(QUEUE_MAX),
        "RFIDLOC_WS_BATCH_S": "0.02",
        "RFIDLOC_MAX_BATCH": "1",
        **env,
    }
    made.append(svc)
    svc.start()
    return svc


def _epcs() -> list[list[str]]:
    return [[f"B{i:03d}{j:04d}" for j in range(3)] for i in range(N_OBJECTS)]


def _feed(bus: zenoh.Session, seq0: int, seconds: float) -> int:
    """Rounds reading every tag at ``ROUND_HZ`` for ``seconds`` (RSSI jittered); next seq."""
    rng = random.Random(seq0)
    epcs = [e for tags in _epcs() for e in tags]
    seq, start = seq0, time.monotonic()
    while time.monotonic() - start < seconds:
        reads = [wire.TagRead(epc=e, rssi_dbm=rng.uniform(-60.0, -50.0)) for e in epcs]
        rnd = wire.ReadRound(reader_id="fix0", seq=seq, t=time.time(), antenna=1, reads=reads)
        bus.put(wire.reads_key("lab", "fix0"), wire.encode(rnd))
        seq += 1
        pause = start + (seq - seq0) / ROUND_HZ - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    return seq


class Fast:
    """A client that reads everything and records each pose's delivery delay."""

    def __init__(self) -> None:
        self.poses = 0
        self.missed = 0
        self.delays: list[tuple[float, float]] = []  # (t_update, delay s)

    async def run(self, url: str, ready: asyncio.Event, stop: asyncio.Event) -> None:
        async with websockets.connect(url, max_size=None, compression=None) as ws:
            await ws.recv()  # snapshot
            ready.set()
            while not stop.is_set():
                try:
                    text = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                now = time.time()
                msg = json.loads(text)
                if msg["type"] == "poses":
                    self.poses += len(msg["poses"])
                    self.delays += [(p["t_update"], now - p["t_update"]) for p in msg["poses"]]
                elif msg["type"] == "missed":
                    self.missed += msg["poses"]


class Slow:
    """A client on a slow link that reads nothing until ``drain`` is set, then everything."""

    def __init__(self) -> None:
        self.poses = 0
        self.missed = 0
        self.missed_messages = 0
        self.bytes_before_missed = 0
        """What the pipeline held when the queue overflowed (sent before the first missed)."""
        self.poses_after_missed: int | None = None
        """Poses of the batch right after the first ``missed``: the bounded queue's content."""
        self.closed_by_server = False

    async def run(self, port: int, url: str, ready: asyncio.Event, drain: asyncio.Event) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # before connect: tiny window
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_MAXSEG, 1400)  # and small segments
        sock.connect(("127.0.0.1", port))
        async with websockets.connect(
            url, sock=sock, max_size=None, max_queue=1, compression=None, ping_interval=None
        ) as ws:
            await ws.recv()  # snapshot
            ready.set()
            await drain.wait()
            useful = time.monotonic()  # keepalives do not count: stop 2 s after the last pose
            try:
                while time.monotonic() - useful < 2.0:
                    text = await asyncio.wait_for(ws.recv(), 5.0)
                    self._take(text)
                    if json.loads(text)["type"] in ("poses", "missed"):
                        useful = time.monotonic()
            except websockets.ConnectionClosed:
                self.closed_by_server = True

    def _take(self, text: str) -> None:
        msg = json.loads(text)
        if msg["type"] == "missed":
            self.missed += msg["poses"]
            self.missed_messages += 1
        elif msg["type"] == "poses":
            self.poses += len(msg["poses"])
            if self.missed_messages == 0:
                self.bytes_before_missed += len(text)
            elif self.poses_after_missed is None:
                self.poses_after_missed = len(msg["poses"])


def _metrics(svc: Service) -> str:
    with svc.client() as http:
        return str(http.get("/metrics").text)


def _metric(svc: Service, name: str, **labels: str) -> float:
    return metric_samples(_metrics(svc), name, **labels)


def _published(svc: Service) -> float:
    return _metric(svc, "rfidloc_poses_published_total", site="lab")


async def _all_delivered(svc: Service, clients: list[Fast]) -> float:
    """Wait until every client got (or was told it missed) every published pose."""

    def done() -> float | None:
        published = _published(svc)
        return published if all(c.poses + c.missed >= published for c in clients) else None

    return float(await asyncio.to_thread(wait_for, done, 30.0, 0.2))


def _stats(delays: list[float]) -> dict[str, float]:
    ms = np.asarray(delays) * 1e3
    return {
        "n": len(ms),
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
    }


def test_a_slow_consumer_is_bounded_told_what_it_missed_and_slows_nobody(
    tmp_path: Path, service_factory: list[Service]
) -> None:
    svc = _service(tmp_path, service_factory)
    bus = peer(svc.zenoh_endpoint)
    url = svc.url.replace("http", "ws") + f"/api/v1/ws?site=lab&token={READ_TOKEN}"
    fast, slow = [Fast() for _ in range(FAST)], Slow()
    out: dict[str, Any] = {}

    async def main() -> None:
        stop, drain = asyncio.Event(), asyncio.Event()
        ready = [asyncio.Event() for _ in fast]
        tasks = [asyncio.create_task(c.run(url, r, stop)) for c, r in zip(fast, ready, strict=True)]
        for r in ready:
            await r.wait()
        out["a"] = time.time()
        seq = await asyncio.to_thread(_feed, bus, 0, PHASE_S)  # phase A: fast clients only
        out["published_a"] = await _all_delivered(svc, fast)
        slow_ready = asyncio.Event()
        slow_task = asyncio.create_task(slow.run(svc.http_port, url, slow_ready, drain))
        await slow_ready.wait()
        out["b"] = time.time()
        out["rounds"] = await asyncio.to_thread(_feed, bus, seq, PHASE_S)  # phase B: + slow
        out["b_end"] = time.time()
        await _all_delivered(svc, fast)
        out["clients_while_stuck"] = _metric(svc, "rfidloc_ws_clients")
        out["dropped_while_stuck"] = _metric(svc, "rfidloc_ws_poses_dropped_total")
        drain.set()
        await slow_task
        out["published"] = await _all_delivered(svc, fast)
        stop.set()
        await asyncio.gather(*tasks)

    try:
        asyncio.run(main())
        text = _metrics(svc)
    finally:
        bus.close()
    published, published_a = out["published"], out["published_a"]
    windows = {"A": (out["a"], out["b"]), "B": (out["b"], out["b_end"])}
    delays = {
        k: _stats([d for c in fast for t, d in c.delays if lo <= t < hi])
        for k, (lo, hi) in windows.items()
    }
    report = {
        "published_a": published_a,
        "published_b": published - published_a,
        "slow_got": slow.poses,
        "slow_told_missed": slow.missed,
        "slow_missed_messages": slow.missed_messages,
        "slow_bytes_before_missed": slow.bytes_before_missed,
        "slow_poses_after_missed": slow.poses_after_missed,
        "fast_missed": [c.missed for c in fast],
        **delays,
        "p50_ratio": delays["B"]["p50_ms"] / delays["A"]["p50_ms"],
        "p99_ratio": delays["B"]["p99_ms"] / delays["A"]["p99_ms"],
    }
    print(json.dumps(report))
    # (d) ingestion is not slowed: every round fed was accepted, none dropped as queue_full
    assert metric_samples(text, "rfidloc_rounds_received_total", site="lab") == out["rounds"]
    assert metric_samples(text, "rfidloc_dropped_total", reason="queue_full") == 0
    # (b) every fast client got every pose and was never told it missed one
    assert [c.missed for c in fast] == [0] * FAST, "a reading client lost poses"
    assert [c.poses for c in fast] == [published] * FAST
    # (a) the slow client backed up while it read nothing (still connected, poses counted)
    assert out["clients_while_stuck"] == FAST + 1
    assert out["dropped_while_stuck"] > 0, "the slow client never backed up: proves nothing"
    # ... its buffer was bounded: what reached it before the overflow is the pipeline, then at
    # most ws_queue_max batches ...
    assert 0 < slow.bytes_before_missed < PIPE_MAX_BYTES
    assert slow.poses_after_missed is not None
    assert slow.poses_after_missed <= QUEUE_MAX * N_OBJECTS
    # ... and it was told exactly what it missed, which is all the service counted
    assert slow.poses + slow.missed == published - published_a
    assert slow.missed == metric_samples(text, "rfidloc_ws_poses_dropped_total")
    assert not slow.closed_by_server
    # (c) the fast clients were not slowed. Generous bounds (a loaded, shared 2-core machine:
    # p99 ratios of 0.6-3.6 were seen); a sender blocked by the slow client would stall the
    # fast ones for the whole phase, i.e. ratios in the hundreds.
    assert report["p50_ratio"] < 3.0, report
    assert report["p99_ratio"] < 10.0, report


def test_a_client_stuck_beyond_the_send_timeout_is_dropped_and_counted(
    tmp_path: Path, service_factory: list[Service]
) -> None:
    svc = _service(tmp_path, service_factory, RFIDLOC_WS_SEND_TIMEOUT_S="7")
    bus = peer(svc.zenoh_endpoint)
    url = svc.url.replace("http", "ws") + f"/api/v1/ws?site=lab&token={READ_TOKEN}"
    fast, stuck = Fast(), Slow()
    out: dict[str, float] = {}

    async def main() -> None:
        stop, drain, ready, stuck_ready = (asyncio.Event() for _ in range(4))
        fast_task = asyncio.create_task(fast.run(url, ready, stop))
        stuck_task = asyncio.create_task(stuck.run(svc.http_port, url, stuck_ready, drain))
        await ready.wait()
        await stuck_ready.wait()
        # ~2,000 poses (~1.4 MB): the pipeline (~0.1-0.6 MB) fills, the send then blocks;
        # the feed ends before the 7 s timeout, so every pose is published while it is on
        await asyncio.to_thread(_feed, bus, 0, 5.0)
        out["published"] = await _all_delivered(svc, [fast])
        await asyncio.to_thread(wait_for, lambda: _metric(svc, "rfidloc_ws_clients") == 1, 15.0)
        drain.set()  # it reads again: it gets what was already in the pipeline, then EOF
        await stuck_task
        stop.set()
        await fast_task

    try:
        asyncio.run(main())
        text = _metrics(svc)
    finally:
        bus.close()
    dropped = metric_samples(text, "rfidloc_ws_poses_dropped_total")
    print(
        json.dumps(
            {**out, "stuck_got": stuck.poses, "stuck_told": stuck.missed, "dropped": dropped}
        )
    )
    assert metric_samples(text, "rfidloc_ws_clients_timed_out_total") == 1
    assert stuck.closed_by_server
    assert fast.missed == 0 and fast.poses == out["published"]
    # nothing lost uncounted: what it got plus what the service counted as not sent to it
    assert stuck.poses + dropped == out["published"]
    assert dropped > stuck.missed  # its queue and blocked batch were counted at the drop
