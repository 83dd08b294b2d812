"""Security of the HTTP/WebSocket surface against a real ``rfidloc serve`` process.

Tokens: writes without a valid token get 401 and change nothing; reads and the WebSocket
need the read token when it is set (401 / close 1008); the compare is constant-time
(``hmac.compare_digest``); neither token ever appears in the service's log output. Request
bodies over the limit get 413 (with and without Content-Length); error answers carry no
stack trace; CORS is closed by default.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterator
from unittest import mock

import httpx
import pytest
import websockets
from conftest import LAB, lab_service

from rfidloc.reliability.procs import READ, READ_TOKEN, WRITE, WRITE_TOKEN, Service
from rfidloc.service.api import deps

MAX_BODY = 60_000


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    env = {"RFIDLOC_MAX_BODY_BYTES": str(MAX_BODY), "RFIDLOC_MAX_PAYLOAD_BYTES": "20000"}
    with lab_service(tmp_path_factory.mktemp("security"), env=env) as service:
        yield service


BAD = [{}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {WRITE_TOKEN}"}]


@pytest.mark.parametrize("headers", [*BAD, READ], ids=["none", "wrong", "basic", "read-token"])
def test_writes_without_the_write_token_get_401_and_change_nothing(
    svc: Service, headers: dict[str, str]
) -> None:
    doc = json.loads(json.dumps(httpx.get(f"{svc.url}/api/v1/sites/lab", headers=READ).json()))
    changed = {**doc, "description": "intruder was here"}
    with httpx.Client(base_url=svc.url, headers=headers) as c:
        before = c.get("/metrics").text if not headers else None
        assert c.put("/api/v1/sites/lab", json=changed).status_code == 401
        assert c.put("/api/v1/sites/intruder", json={**doc, "name": "intruder"}).status_code == 401
        assert c.delete("/api/v1/sites/lab").status_code == 401
        rnd = {"v": 1, "reader_id": "fix0", "seq": 1, "t": 1.0, "antenna": 1}
        assert c.post("/api/v1/sites/lab/reads", json=rnd).status_code == 401
        act = "/api/v1/sites/lab/entities/r1/reset?estimator=hf_mcl"
        assert c.post(act).status_code == 401
        del before
    after = httpx.get(f"{svc.url}/api/v1/sites/lab", headers=READ).json()
    assert after == doc
    names = httpx.get(f"{svc.url}/api/v1/sites", headers=READ).json()
    assert [s["name"] for s in names["sites"]] == ["lab"]


@pytest.mark.parametrize(
    "path", ["/api/v1/sites", "/api/v1/sites/lab", "/api/v1/sites/lab/poses", "/metrics"]
)
def test_reads_need_the_read_token(svc: Service, path: str) -> None:
    for headers in BAD:
        r = httpx.get(svc.url + path, headers=headers, params={"token": "nope"})
        if path == "/metrics":
            continue  # Prometheus scrapes are not token-protected (documented)
        assert r.status_code == 401, (path, headers)
    assert httpx.get(svc.url + path, headers=READ).status_code == 200
    assert httpx.get(svc.url + path, headers=WRITE).status_code == 200
    assert httpx.get(svc.url + path, params={"token": READ_TOKEN}).status_code == 200


def test_websocket_without_the_read_token_is_closed_with_1008(svc: Service) -> None:
    ws_url = svc.url.replace("http", "ws") + "/api/v1/ws"

    async def closes(url: str, headers: dict[str, str] | None = None) -> int | None:
        async with websockets.connect(url, additional_headers=headers) as ws:
            try:
                await asyncio.wait_for(ws.recv(), 5)
            except websockets.ConnectionClosed as exc:
                return exc.rcvd.code if exc.rcvd else None
            return None

    async def first_message(url: str) -> dict[str, object]:
        async with websockets.connect(url) as ws:
            return json.loads(await asyncio.wait_for(ws.recv(), 5))  # type: ignore[no-any-return]

    assert asyncio.run(closes(ws_url)) == 1008
    assert asyncio.run(closes(ws_url + "?token=wrong")) == 1008
    assert asyncio.run(closes(ws_url, {"Authorization": "Bearer wrong"})) == 1008
    assert asyncio.run(first_message(ws_url + f"?token={READ_TOKEN}"))["type"] == "snapshot"


def test_tokens_are_compared_in_constant_time() -> None:
    with mock.patch.object(deps.hmac, "compare_digest", wraps=deps.hmac.compare_digest) as cmp:
        assert deps.token_matches("abc", deps.SecretStr("abc"))
        assert not deps.token_matches("abd", deps.SecretStr("abc"))
    assert cmp.call_count == 2


def test_bodies_over_the_limit_get_413_with_or_without_content_length(svc: Service) -> None:
    big = json.dumps({"pad": "x" * (2 * MAX_BODY)}).encode()
    with httpx.Client(base_url=svc.url, headers=WRITE) as c:
        r = c.put("/api/v1/sites/lab", content=big, headers={"Content-Type": "application/json"})
        assert r.status_code == 413

        def chunks() -> Iterator[bytes]:
            for i in range(0, len(big), 4096):
                yield big[i : i + 4096]

        r = c.put(
            "/api/v1/sites/lab", content=chunks(), headers={"Content-Type": "application/json"}
        )
        assert r.status_code == 413
        r = c.post("/api/v1/sites/lab/reads", content=chunks())
        assert r.status_code == 413
    assert httpx.get(f"{svc.url}/api/v1/ready").status_code == 200


def test_error_answers_carry_no_stack_trace(svc: Service) -> None:
    with httpx.Client(base_url=svc.url, headers=WRITE) as c:
        answers = [
            c.put("/api/v1/sites/lab", content=b"\xff{not json"),
            c.put("/api/v1/sites/lab", json={"v": 1, "name": "lab", "readers": [{"id": 1}]}),
            c.post("/api/v1/sites/lab/reads", content=b'{"v":1,"t":NaN}'),
            c.get("/api/v1/sites/lab/entities/r1/history?from=yesterday"),
            c.post("/api/v1/sites/lab/entities/box/initial_pose?estimator=hf_mcl", json={"x": 1}),
            c.get("/api/v1/sites/nowhere/poses"),
        ]
    for r in answers:
        assert 400 <= r.status_code < 500, (r.status_code, r.text)
        for marker in ("Traceback", 'File "', "site-packages", ".py", "Exception"):
            assert marker not in r.text, r.text


def test_cors_is_closed_by_default(svc: Service) -> None:
    origin = {"Origin": "https://evil.example", "Access-Control-Request-Method": "PUT"}
    pre = httpx.options(f"{svc.url}/api/v1/sites/lab", headers=origin)
    assert "access-control-allow-origin" not in pre.headers
    got = httpx.get(f"{svc.url}/api/v1/sites", headers={**READ, "Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in got.headers


def test_tokens_never_appear_in_the_log(svc: Service) -> None:
    # the tests above sent both tokens in headers and query strings, right and wrong
    httpx.get(f"{svc.url}/api/v1/sites", params={"token": READ_TOKEN})
    httpx.get(f"{svc.url}/api/v1/sites", params={"token": WRITE_TOKEN + "x"})
    text = svc.log_text()
    assert text, "the service wrote no log at all"
    assert READ_TOKEN not in text and WRITE_TOKEN not in text
    assert LAB.exists()


def _lab_doc() -> dict[str, object]:
    import yaml

    return yaml.safe_load(LAB.read_text())  # type: ignore[no-any-return]


def _object_on_unknown_reader(d: dict) -> None:  # type: ignore[type-arg]
    d["objects"][0]["observed_by"]["reader"] = "ghost"


def _two_objects_one_epc(d: dict) -> None:  # type: ignore[type-arg]
    twin = json.loads(json.dumps(d["objects"][0]))
    twin["id"] = "twin"
    d["objects"].append(twin)


def _robot_without_readers(d: dict) -> None:  # type: ignore[type-arg]
    d["readers"] = [r for r in d["readers"] if r.get("robot") is None]


def _lattice_zero_spacing(d: dict) -> None:  # type: ignore[type-arg]
    d["floor_maps"][0]["lattice"]["spacing_m"] = 0.0


@pytest.mark.parametrize(
    ("damage", "field"),
    [
        (_object_on_unknown_reader, "objects[0].observed_by.reader"),
        (_two_objects_one_epc, "objects[1].tags"),
        (_robot_without_readers, "robots[0]"),
        (_lattice_zero_spacing, "spacing_m"),
    ],
)
def test_inconsistent_site_documents_get_422_naming_the_field(
    svc: Service, damage: object, field: str
) -> None:
    doc = _lab_doc()
    damage(doc)  # type: ignore[operator]
    r = httpx.put(f"{svc.url}/api/v1/sites/lab", json=doc, headers=WRITE)
    assert r.status_code == 422
    assert field in json.dumps(r.json()["detail"]), r.text
    assert (
        httpx.get(f"{svc.url}/api/v1/sites/lab", headers=READ).json()["description"]
        == (_lab_doc()["description"])
    )


def _first_answer(url: str, request: bytes, timeout: float = 5.0) -> bytes:
    """Send ``request`` raw (a body it announces but never finishes) and read the status
    line the service answers with meanwhile."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    with socket.create_connection((parts.hostname, parts.port), timeout=timeout) as sock:
        sock.sendall(request)
        return sock.recv(4096).split(b"\r\n", 1)[0]


@pytest.mark.parametrize("framing", ["content-length", "chunked"])
@pytest.mark.parametrize(
    "path", ["/api/v1/sites/lab", "/api/v1/sites/lab/reads", "/api/v1/sites/lab/entities/r1/reset"]
)
def test_writes_are_refused_before_the_body_is_read(svc: Service, framing: str, path: str) -> None:
    """Without the token the answer is 401 at once, though the body never finishes: the
    service neither waits for it nor parses it (a deep JSON used to get 400, not 401)."""
    head = f"PUT {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
    if path.endswith(("/reads", "/reset")):
        head = head.replace("PUT", "POST", 1)
    if framing == "chunked":
        head += "Transfer-Encoding: chunked\r\n\r\n1000\r\n" + "[" * 100
    else:
        head += f"Content-Length: {MAX_BODY - 1}\r\n\r\n" + "[" * 100
    assert _first_answer(svc.url, head.encode()) == b"HTTP/1.1 401 Unauthorized"
    deep = b"[" * 25_000 + b"]" * 25_000  # 50 KB, under the body limit
    with httpx.Client(base_url=svc.url) as c:
        r = c.put("/api/v1/sites/lab", content=deep, headers={"Content-Type": "application/json"})
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        pose = "/api/v1/sites/lab/entities/r1/initial_pose?estimator=hf_mcl"
        assert c.post(pose, content=deep).status_code == 401
        assert c.put("/api/v1/sites/lab", content=deep, headers=WRITE).status_code in (400, 422)
