"""What a browser page on another origin, or a DNS-rebinding name, can do to a real
``rfidloc serve``: the ``Host`` and ``Origin`` checks, and the start-up warning of open writes.

The service here runs as a careless operator would start it: no tokens, on loopback.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterator

import httpx
import pytest
import websockets
from conftest import lab_service

from rfidloc.reliability.procs import Service, metric_samples

CONSOLE = "https://console.example"


@pytest.fixture(scope="module")
def open_svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    env = {"RFIDLOC_CORS_ORIGINS": json.dumps([CONSOLE])}
    with lab_service(tmp_path_factory.mktemp("guards"), tokens=False, env=env) as service:
        yield service


def _refused(svc: Service, reason: str) -> float:
    return metric_samples(
        httpx.get(f"{svc.url}/metrics").text, "rfidloc_requests_refused_total", reason=reason
    )


def _http_reads(svc: Service) -> float:
    text = httpx.get(f"{svc.url}/metrics").text
    return metric_samples(text, "rfidloc_payloads_received_total", transport="http")


def test_open_writes_are_said_loudly_at_start_up(open_svc: Service) -> None:
    log = open_svc.log_text()
    lines = [ln for ln in log.splitlines() if "WRITES ARE OPEN" in ln]
    assert len(lines) == 1 and "WARNING" in lines[0] and "RFIDLOC_API_TOKEN" in lines[0], log
    assert "reads are open" in log
    assert "RFIDLOC_BUS_KEY is unset" in log  # the bus's trust, said too


def test_a_cross_site_simple_post_is_refused_and_changes_nothing(open_svc: Service) -> None:
    """The probe: a page on evil.example POSTs text/plain (no CORS preflight) to the
    service's actions and reads; a browser sends its Origin, which is refused (403)."""
    evil = {"Origin": "https://evil.example", "Content-Type": "text/plain"}
    rnd = json.dumps({"v": 1, "reader_id": "fix0", "seq": 1, "t": 1.0, "antenna": 1})
    before, refused = _http_reads(open_svc), _refused(open_svc, "origin")
    with httpx.Client(base_url=open_svc.url) as c:
        act = c.post("/api/v1/sites/lab/entities/r1/relocalise?estimator=hf_mcl", headers=evil)
        reads = c.post("/api/v1/sites/lab/reads", content=rnd, headers=evil)
        put = c.delete("/api/v1/sites/lab", headers=evil)
        null = c.post("/api/v1/sites/lab/entities/r1/reset", headers={"Origin": "null"})
        assert [act.status_code, reads.status_code, put.status_code, null.status_code] == [403] * 4
        assert "Origin" in act.json()["detail"]
        assert c.get("/api/v1/sites/lab").status_code == 200  # not deleted
        assert c.get("/api/v1/sites", headers=evil).status_code == 200  # reads: CORS decides
        # the same requests from the dashboard's own origin, a listed origin, or no browser
        own = {"Origin": open_svc.url}
        assert c.post("/api/v1/sites/lab/entities/r1/relocalise?estimator=hf_mcl", headers=own)
        listed = c.post("/api/v1/sites/lab/entities/r1/reset", headers={"Origin": CONSOLE})
        assert listed.status_code == 200
        assert c.post("/api/v1/sites/lab/entities/r1/reset").status_code == 200
    assert _http_reads(open_svc) == before, "the refused round reached the decoder"
    assert _refused(open_svc, "origin") == refused + 4


def test_a_foreign_host_header_is_refused(open_svc: Service) -> None:
    """DNS rebinding: evil.example resolving to 127.0.0.1 makes the browser send
    ``Host: evil.example:PORT`` (and a matching Origin, which alone would pass)."""
    port = open_svc.http_port
    rebound = {"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"}
    refused = _refused(open_svc, "host")
    with httpx.Client(base_url=open_svc.url) as c:
        got = c.get("/api/v1/sites/lab/poses", headers=rebound)
        post = c.post("/api/v1/sites/lab/entities/r1/reset", headers=rebound)
        assert (got.status_code, post.status_code) == (400, 400)
        assert "RFIDLOC_ALLOWED_HOSTS" in got.json()["detail"]
        for name in ("localhost", "127.0.0.1", "[::1]"):
            assert c.get("/api/v1/health", headers={"Host": f"{name}:{port}"}).status_code == 200
    assert _refused(open_svc, "host") == refused + 2


def test_the_websocket_checks_origin_and_host(open_svc: Service) -> None:
    url = open_svc.url.replace("http", "ws") + "/api/v1/ws"
    port = open_svc.http_port

    async def first(origin: str | None = None, name: str = "127.0.0.1") -> str:
        try:
            async with websockets.connect(
                url.replace("127.0.0.1", name),  # the Host header; the socket goes to:
                host="127.0.0.1",
                port=port,
                origin=origin,  # type: ignore[arg-type]
            ) as ws:
                return str(json.loads(await asyncio.wait_for(ws.recv(), 5))["type"])
        except websockets.InvalidStatus as exc:
            return f"http {exc.response.status_code}"

    assert asyncio.run(first("https://evil.example")) == "http 403"
    assert asyncio.run(first(f"http://evil.example:{port}", "evil.example")) == "http 403"
    assert asyncio.run(first(f"http://127.0.0.1:{port}")) == "snapshot"
    assert asyncio.run(first(f"http://localhost:{port}", "localhost")) == "snapshot"
    assert asyncio.run(first(CONSOLE)) == "snapshot"
    assert asyncio.run(first()) == "snapshot"  # no browser, no Origin
