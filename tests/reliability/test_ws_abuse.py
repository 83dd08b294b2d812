"""Hostile WebSocket clients against a real ``rfidloc serve``: a malformed ``subscribe`` must
not blind anybody else, connections are capped, control messages are rate-limited, and the
service keeps answering meanwhile.

The probe this reproduces: ``{"type": "subscribe", "site": ["x"]}`` from one read-token
client made every flush of the pose hub raise ``TypeError: unhashable type: 'list'`` (850
tracebacks, 462 KB of log in 28 s), and every client that connected after it got no pose.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import websockets
from conftest import lab_service

from rfidloc.reliability.procs import READ_TOKEN, WRITE, Service, metric_samples, wait_for

MAX_CLIENTS = 6
BOX = ("B0B0001", "B0B0002", "B0B0003")


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    env = {
        "RFIDLOC_WS_MAX_CLIENTS": str(MAX_CLIENTS),
        "RFIDLOC_WS_CONTROL_RATE_PER_S": "2",
        "RFIDLOC_WS_CONTROL_BURST": "5",
        "RFIDLOC_WS_MAX_MESSAGE_BYTES": "4096",
        "RFIDLOC_ZENOH_ENABLED": "false",
    }
    with lab_service(tmp_path_factory.mktemp("ws-abuse"), env=env) as service:
        yield service


def _url(svc: Service) -> str:
    return svc.url.replace("http", "ws", 1) + f"/api/v1/ws?token={READ_TOKEN}"


_seq = iter(range(1, 1_000_000))


def _post_box_round(svc: Service) -> int:
    seq = next(_seq)
    reads = [{"epc": e, "rssi_dbm": -50.0 - 3 * i} for i, e in enumerate(BOX)]
    rnd = {"v": 1, "reader_id": "fix0", "seq": seq, "t": time.time(), "antenna": 1, "reads": reads}
    r = httpx.post(f"{svc.url}/api/v1/sites/lab/reads", json=rnd, headers=WRITE)
    assert r.status_code == 202, r.text
    return seq


async def _next(ws: Any, kind: str, timeout: float = 10.0) -> dict[str, Any]:
    """The next message of ``kind`` (skipping keepalives)."""
    deadline = time.monotonic() + timeout
    while True:
        msg = json.loads(await asyncio.wait_for(ws.recv(), max(0.01, deadline - time.monotonic())))
        if msg["type"] == kind:
            return msg  # type: ignore[no-any-return]
        assert msg["type"] == "keepalive", msg


async def _close_code(ws: Any, timeout: float = 10.0) -> int | None:
    try:
        while True:
            await asyncio.wait_for(ws.recv(), timeout)
    except websockets.ConnectionClosed as exc:
        return exc.rcvd.code if exc.rcvd else None


def _refused(svc: Service, reason: str) -> float:
    text = httpx.get(f"{svc.url}/metrics").text
    return metric_samples(text, "rfidloc_requests_refused_total", reason=reason)


def test_a_malformed_subscribe_is_refused_and_blinds_nobody(svc: Service) -> None:
    bad = [
        {"type": "subscribe", "site": ["x"]},
        {"type": "subscribe", "entities": [{"x": 1}]},
        {"type": "subscribe", "kinds": ["ghost"]},
        {"type": "subscribe", "site": "lab", "colour": "red"},
        {"type": "unsubscribe"},
        "not json",
    ]

    async def run() -> tuple[list[str], int, int]:
        async with websockets.connect(_url(svc) + "&site=lab") as attacker:
            await _next(attacker, "snapshot")
            errors = []
            for msg in bad:
                await attacker.send(msg if isinstance(msg, str) else json.dumps(msg))
                errors.append((await _next(attacker, "error"))["detail"])
                await asyncio.sleep(0.6)  # within the control-message rate
            async with websockets.connect(_url(svc)) as later:  # connected after the attack
                await _next(later, "snapshot")
                seq = await asyncio.to_thread(_post_box_round, svc)
                got = await _next(later, "poses")
                mine = await _next(attacker, "poses")  # its own filter still holds: site lab
        return errors, seq, max(p["source_seq"] for p in got["poses"] + mine["poses"])

    errors, seq, seen = asyncio.run(run())
    assert errors[0].startswith("site") and "entities.0" in errors[1]
    assert errors[2].startswith("kinds.0") and errors[3].startswith("colour")
    assert errors[4].startswith("type") and errors[5]
    assert seen == seq
    log = svc.log_text()
    assert "Traceback" not in log and "unhashable" not in log, log[-2000:]


def test_a_bad_filter_in_the_query_is_refused_with_the_field(svc: Service) -> None:
    async def first(query: str) -> tuple[dict[str, Any], int | None]:
        async with websockets.connect(_url(svc) + query) as ws:
            return json.loads(await asyncio.wait_for(ws.recv(), 10)), await _close_code(ws)

    (msg, code), (msg2, code2) = (
        asyncio.run(first("&kinds=robot,ghost")),
        asyncio.run(first("&site=no%20such%20site")),
    )
    assert msg["type"] == "error" and msg["detail"].startswith("kinds: unknown kind 'ghost'")
    assert code == 1003
    assert msg2["detail"].startswith("site") and code2 == 1008


def _open_clients(svc: Service) -> float:
    return metric_samples(httpx.get(f"{svc.url}/metrics").text, "rfidloc_ws_clients")


def test_websocket_connections_are_capped_and_counted(svc: Service) -> None:
    async def run() -> tuple[int | None, str, float]:
        clients = [await websockets.connect(_url(svc)) for _ in range(MAX_CLIENTS)]
        try:
            for ws in clients:
                await _next(ws, "snapshot")
            extra = await websockets.connect(_url(svc))
            code = await _close_code(extra)
            start = time.monotonic()
            health = await asyncio.to_thread(httpx.get, f"{svc.url}/api/v1/health")
            health_s = time.monotonic() - start
            assert health.status_code == 200
            await clients.pop().close()
            await asyncio.to_thread(wait_for, lambda: _open_clients(svc) == MAX_CLIENTS - 1)
            async with websockets.connect(_url(svc)) as again:  # a place is free again
                kind = (await _next(again, "snapshot"))["type"]
        finally:
            for ws in clients:
                await ws.close()
        return code, kind, health_s

    wait_for(lambda: _open_clients(svc) == 0)  # the earlier tests' are gone on its side too
    before = _refused(svc, "ws_max_clients")
    code, kind, _ = asyncio.run(run())
    assert code == 1013 and kind == "snapshot"
    assert _refused(svc, "ws_max_clients") == before + 1


def test_control_messages_are_rate_limited(svc: Service) -> None:
    async def run() -> tuple[int | None, int | None, str]:
        async with (
            websockets.connect(_url(svc)) as flooder,
            websockets.connect(_url(svc)) as calm,
        ):
            await _next(flooder, "snapshot")
            await _next(calm, "snapshot")
            msg = json.dumps({"type": "subscribe", "site": "lab"})
            for _ in range(50):  # a flood: each used to cost a snapshot
                await flooder.send(msg)
            flooded = await _close_code(flooder)
            async with websockets.connect(_url(svc)) as big:
                await _next(big, "snapshot")
                await big.send(json.dumps({"type": "subscribe", "entities": ["e" * 200] * 40}))
                too_big = await _close_code(big)
            await calm.send(msg)
            return flooded, too_big, (await _next(calm, "snapshot"))["type"]

    wait_for(lambda: _open_clients(svc) == 0)
    before = _refused(svc, "ws_control_rate")
    flooded, too_big, calm = asyncio.run(run())
    assert flooded == 1008 and too_big == 1009 and calm == "snapshot"
    assert _refused(svc, "ws_control_rate") == before + 1
    assert httpx.get(f"{svc.url}/api/v1/health").status_code == 200
