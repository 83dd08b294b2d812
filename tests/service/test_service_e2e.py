"""End to end with real parts: `rfidloc serve` subprocess, Zenoh on loopback, HTTP, WebSocket.

The tests in this module share one server and run in file order; the last one restarts it.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import httpx
import pytest
import yaml
import zenoh
from service_support import (
    EPC,
    LAB,
    MAX_BODY,
    MAX_PAYLOAD,
    READ,
    READ_TOKEN,
    SEQ,
    WRITE,
    Server,
    metric,
    odom,
    publish_everything,
    uhf_sweep,
)
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from rfidloc import wire
from rfidloc.procs import wait_for

pytestmark = pytest.mark.timeout(120)


def test_ready_and_site_from_file(server: Server, http: httpx.Client) -> None:
    ready = http.get("/api/v1/ready").json()
    assert ready["ready"] and ready["zenoh"] and ready["sites"] == ["lab"]
    assert http.get("/api/v1/health").json()["status"] == "ok"
    sites = http.get("/api/v1/sites").json()["sites"]
    assert sites[0]["name"] == "lab" and sites[0]["entities"] == 3
    assert "rfidloc serve: http://127.0.0.1" in server.log.read_text()


def test_reads_over_zenoh_become_poses_on_rest_ws_and_zenoh(
    server: Server, bus: zenoh.Session, http: httpx.Client
) -> None:
    seen_on_zenoh: dict[str, wire.PoseMessage] = {}
    lock = threading.Lock()

    def on_pose(sample: zenoh.Sample) -> None:
        pose = wire.decode_pose(sample.payload.to_bytes())
        with lock:
            seen_on_zenoh[str(sample.key_expr)] = pose

    sub = bus.declare_subscriber("rfid/v1/lab/poses/**", on_pose)
    ws_url = f"ws://127.0.0.1:{server.http_port}/api/v1/ws?site=lab&token={READ_TOKEN}"
    try:
        with connect(ws_url, open_timeout=10) as ws:
            first = json.loads(ws.recv(timeout=10))
            assert first["type"] == "snapshot"
            publish_everything(bus)
            ws_entities: set[str] = set()
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and len(ws_entities) < 3:
                msg = json.loads(ws.recv(timeout=10))
                if msg["type"] == "poses":
                    ws_entities |= {p["entity_id"] for p in msg["poses"]}
        assert ws_entities >= {"r1", f"r1/tags/{EPC}", "box"}
        keys = wait_for(lambda: set(seen_on_zenoh) if len(seen_on_zenoh) >= 3 else None)
    finally:
        sub.undeclare()
    assert keys >= {
        "rfid/v1/lab/poses/r1",
        f"rfid/v1/lab/poses/r1/tags/{EPC}",
        "rfid/v1/lab/poses/box",
    }
    tag = seen_on_zenoh[f"rfid/v1/lab/poses/r1/tags/{EPC}"]
    assert tag.kind == "tag" and tag.frame == "robot/r1" and tag.estimator == "uhf_tag_pf"
    assert tag.range_m == pytest.approx((tag.x**2 + tag.y**2) ** 0.5)

    robot = http.get("/api/v1/sites/lab/entities/r1/pose").json()
    assert (
        robot["kind"] == "robot" and robot["estimator"] == "hf_mcl" and robot["theta"] is not None
    )
    assert len(robot["cov"]) == 3 and robot["t"] <= robot["t_update"] + 1
    box = http.get("/api/v1/sites/lab/entities/box/pose").json()
    assert box["kind"] == "object" and box["estimator"] == "map_match"
    tags = http.get("/api/v1/sites/lab/robots/r1/tags").json()
    assert [p["entity_id"] for p in tags] == [f"r1/tags/{EPC}"]
    one = http.get(f"/api/v1/sites/lab/robots/r1/tags/{EPC.lower()}").json()
    assert one["source_seq"] is not None
    entities = {
        e["entity_id"]: e for e in http.get("/api/v1/sites/lab/entities").json()["entities"]
    }
    assert (
        entities["r1"]["updates"] >= 3 and entities[f"r1/tags/{EPC}"]["estimator"] == "uhf_tag_pf"
    )
    assert metric(http, "rfidloc_estimator_updates_total", estimator="map_match") >= 3


def test_ws_subscribe_changes_the_filter(server: Server, bus: zenoh.Session) -> None:
    url = f"ws://127.0.0.1:{server.http_port}/api/v1/ws?site=lab&kinds=object"
    with connect(url, open_timeout=10, additional_headers=READ) as ws:
        snap = json.loads(ws.recv(timeout=10))
        assert {p["kind"] for p in snap["poses"]} == {"object"}
        ws.send(json.dumps({"type": "subscribe", "kinds": ["tag"]}))
        snap = json.loads(ws.recv(timeout=10))
        while snap["type"] != "snapshot":
            snap = json.loads(ws.recv(timeout=10))
        assert {p["kind"] for p in snap["poses"]} == {"tag"}
        ws.send("not json")
        kinds: set[str] = set()
        got_error = got_keepalive = False
        deadline = time.monotonic() + 10
        publish_everything(bus, steps=1)
        while time.monotonic() < deadline and not (got_error and got_keepalive and kinds):
            msg = json.loads(ws.recv(timeout=10))
            got_error |= msg["type"] == "error"
            got_keepalive |= msg["type"] == "keepalive"
            if msg["type"] == "poses":
                kinds |= {p["kind"] for p in msg["poses"]}
        assert got_error and got_keepalive and kinds == {"tag"}


def test_queryable_answers_with_latest_poses(bus: zenoh.Session) -> None:
    replies = [r.ok for r in bus.get("rfid/v1/lab/poses/**", timeout=5.0) if r.ok is not None]
    keys = {str(r.key_expr) for r in replies}
    assert {
        "rfid/v1/lab/poses/r1",
        "rfid/v1/lab/poses/box",
        f"rfid/v1/lab/poses/r1/tags/{EPC}",
    } <= keys
    for r in replies:
        assert str(r.encoding).startswith("application/json")
        assert wire.decode_pose(r.payload.to_bytes()).site == "lab"
    only = [r.ok for r in bus.get("rfid/v1/lab/poses/box", timeout=5.0) if r.ok is not None]
    assert [str(r.key_expr) for r in only] == ["rfid/v1/lab/poses/box"]
    assert [r for r in bus.get("rfid/v1/other/poses/**", timeout=2.0) if r.ok is not None] == []


def test_bad_inputs_are_counted_by_reason_and_ingestion_continues(
    bus: zenoh.Session, http: httpx.Client
) -> None:
    t = time.time()
    good = uhf_sweep(t)
    last_seq = good[-1].seq
    bus.put(wire.reads_key("lab", "uhf0"), wire.encode(good))
    stale = uhf_sweep(t - 1000)
    future = uhf_sweep(t + 1000)
    ghost = wire.ReadRound(reader_id="ghost", seq=next(SEQ), t=t, antenna=1)
    bad_antenna = wire.ReadRound(reader_id="uhf0", seq=next(SEQ), t=t, antenna=9, tx_power_dbm=30)
    round_doc = good[0].model_dump(mode="json")
    cases: dict[str, tuple[str, bytes]] = {
        "malformed_json": (wire.reads_key("lab", "uhf0"), b'{"v": 1, "reader_id": '),
        "not_utf8": (wire.reads_key("lab", "uhf0"), b"\xff\xfe\x00"),
        "oversized": (wire.reads_key("lab", "uhf0"), b" " * (MAX_PAYLOAD + 1) + b"{}"),
        "wrong_version": (wire.reads_key("lab", "uhf0"), json.dumps(round_doc | {"v": 2}).encode()),
        "non_finite": (
            wire.reads_key("lab", "uhf0"),
            json.dumps(round_doc | {"t": float("nan")}).encode(),
        ),
        "invalid_field": (
            wire.reads_key("lab", "uhf0"),
            json.dumps(round_doc | {"antenna": 0}).encode(),
        ),
        "key_mismatch": (wire.reads_key("lab", "hf0"), wire.encode(good[0])),
        "unknown_reader": (wire.reads_key("lab", "ghost"), wire.encode(ghost)),
        "unknown_antenna": (wire.reads_key("lab", "uhf0"), wire.encode(bad_antenna)),
        "unknown_site": (wire.reads_key("nowhere", "uhf0"), wire.encode(good[0])),
        "duplicate": (wire.reads_key("lab", "uhf0"), wire.encode(good[-1])),
        "out_of_order": (wire.reads_key("lab", "uhf0"), wire.encode(good[0])),
        "stale": (wire.reads_key("lab", "uhf0"), wire.encode(stale[0])),
        "future": (wire.reads_key("lab", "uhf0"), wire.encode(future[0])),
        "unknown_robot": (
            wire.odom_key("lab", "r9"),
            wire.encode(odom(t).model_copy(update={"robot_id": "r9"})),
        ),
    }
    before = {r: metric(http, "rfidloc_dropped_total", reason=r) for r in cases}
    updates_before = metric(http, "rfidloc_estimator_updates_total", estimator="uhf_tag_pf")
    wait_for(
        lambda: http.get(f"/api/v1/sites/lab/robots/r1/tags/{EPC}").json()["source_seq"] == last_seq
    )
    for key, payload in cases.values():
        bus.put(key, payload)
    bus.put(wire.reads_key("lab", "uhf0"), wire.encode(uhf_sweep(time.time())))

    def all_counted() -> bool:
        return all(metric(http, "rfidloc_dropped_total", reason=r) > before[r] for r in cases)

    wait_for(all_counted, timeout=10)
    after = {r: metric(http, "rfidloc_dropped_total", reason=r) for r in cases}
    assert {r: after[r] - before[r] for r in cases} == {r: 1.0 for r in cases}
    # the good sweep after the garbage was still processed
    wait_for(
        lambda: (
            metric(http, "rfidloc_estimator_updates_total", estimator="uhf_tag_pf") > updates_before
        )
    )
    assert http.get("/api/v1/ready").status_code == 200


def test_http_reads_and_status_codes(http: httpx.Client) -> None:
    body = wire.encode(uhf_sweep(time.time()))
    assert http.post("/api/v1/sites/lab/reads", content=body).status_code == 401
    r = http.post("/api/v1/sites/lab/reads", content=body, headers=WRITE)
    assert r.status_code == 202 and r.json() == {"accepted": 4, "dropped": []}
    r = http.post("/api/v1/sites/lab/reads", content=b"{nope", headers=WRITE)
    assert r.status_code == 422 and r.json()["detail"]["reason"] == "malformed_json"
    dup = http.post("/api/v1/sites/lab/reads", content=body, headers=WRITE)
    assert dup.status_code == 422 and dup.json()["detail"]["reason"] == "out_of_order"
    big = b" " * (MAX_PAYLOAD + 10) + b"{}"
    assert http.post("/api/v1/sites/lab/reads", content=big, headers=WRITE).status_code == 413
    huge = b" " * (MAX_BODY + 10)
    assert http.post("/api/v1/sites/lab/reads", content=huge, headers=WRITE).status_code == 413
    r = http.post("/api/v1/sites/mars/reads", content=body, headers=WRITE)
    assert r.status_code == 404 and "mars" in r.json()["detail"]
    r = http.get("/api/v1/sites/lab/entities/ghost/pose")
    assert r.status_code == 404 and "ghost" in r.json()["detail"]
    r = http.get("/api/v1/sites/lab/robots/r1/tags/ABCDEF")
    assert r.status_code == 404 and "ABCDEF" in r.json()["detail"]
    # a 405 lists every method of the path, not only the first route's (RFC 9110 15.5.6)
    r = http.request("OPTIONS", "/api/v1/sites/lab")
    assert r.status_code == 405 and r.headers["allow"] == "DELETE, GET, PUT"
    r = http.request("PATCH", "/api/v1/sites/lab/reads", headers=WRITE)
    assert r.status_code == 405 and r.headers["allow"] == "POST"


def test_history_particles_and_actions(http: httpx.Client) -> None:
    hist = http.get("/api/v1/sites/lab/entities/r1/history", params={"limit": 5}).json()
    assert 1 <= len(hist) <= 5 and all(p["entity_id"] == "r1" for p in hist)
    assert [p["t_update"] for p in hist] == sorted(p["t_update"] for p in hist)
    t0 = hist[0]["t_update"]
    iso = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t0 + 3600))
    later = http.get("/api/v1/sites/lab/entities/r1/history", params={"from": iso}).json()
    assert later == []
    csv = http.get("/api/v1/sites/lab/entities/r1/history", params={"format": "csv", "to": t0})
    assert csv.headers["content-type"].startswith("text/csv")
    assert csv.text.splitlines()[0].startswith("t_update,t,x,y,theta")
    bad = http.get("/api/v1/sites/lab/entities/r1/history", params={"from": "yesterday"})
    assert bad.status_code == 422 and "from" in bad.json()["detail"]

    parts = http.get("/api/v1/sites/lab/entities/r1/particles", params={"max": 50}).json()
    assert parts["n"] == 50 and len(parts["theta"]) == 50
    assert sum(parts["w"]) == pytest.approx(1.0)
    tag_parts = http.get(
        "/api/v1/sites/lab/entities/r1/particles", params={"max": 20, "estimator": "uhf_tag_pf"}
    )
    assert tag_parts.status_code == 404  # tags are addressed by their own entity id
    tag_parts = http.get(f"/api/v1/sites/lab/entities/r1/tags/{EPC}/particles", params={"max": 20})
    assert tag_parts.status_code == 200 and tag_parts.json()["theta"] is None
    assert http.get("/api/v1/sites/lab/entities/box/particles").status_code == 409

    url = "/api/v1/sites/lab/entities/r1/initial_pose"
    assert http.post(url, json={"x": 0.5, "y": 0.5, "theta": 0.0}).status_code == 401
    r = http.post(
        url, json={"x": 0.5, "y": 0.5, "theta": 0.0, "std": [0.01, 0.01, 0.01]}, headers=WRITE
    )
    assert r.status_code == 200
    pose = r.json()[0]
    assert pose["x"] == pytest.approx(0.5, abs=0.05) and pose["y"] == pytest.approx(0.5, abs=0.05)
    assert http.post(url, json={"x": "here"}, headers=WRITE).status_code == 422
    for bad in ('{"x": NaN, "y": 0.5}', '{"x": 0.5, "y": Infinity}', '{"x": 1e309, "y": 0.5}'):
        r = http.post(url, content=bad, headers=WRITE | {"content-type": "application/json"})
        assert r.status_code == 422, bad  # non-finite numbers are refused, not turned into null
    r = http.post(url, json={"x": 1e308, "y": 0.5}, headers=WRITE)
    assert r.status_code == 422 and "off the floor map" in r.json()["detail"]
    r = http.post(url, json={"x": 0.5, "y": 0.5, "std": [0.1, 0.0, 0.1]}, headers=WRITE)
    assert r.status_code == 422  # a spread must be positive
    r = http.post("/api/v1/sites/lab/entities/r1/relocalise", headers=WRITE)
    assert r.status_code == 200 and r.json()[0]["status"] == "initialising"
    r = http.post("/api/v1/sites/lab/entities/r1/reset?estimator=uhf_tag_pf", headers=WRITE)
    assert r.status_code == 200
    r = http.post(
        "/api/v1/sites/lab/entities/box/initial_pose", json={"x": 1, "y": 1}, headers=WRITE
    )
    assert r.status_code == 409


def test_auth_is_enforced(server: Server) -> None:
    with httpx.Client(base_url=server.url, timeout=10) as anon:
        assert anon.get("/api/v1/health").status_code == 200
        assert anon.get("/api/v1/sites").status_code == 401
        assert (
            anon.get("/api/v1/sites", headers={"Authorization": "Bearer wrong"}).status_code == 401
        )
        assert anon.get("/api/v1/sites", params={"token": READ_TOKEN}).status_code == 200
        assert anon.get("/api/v1/sites", headers=WRITE).status_code == 200  # write implies read
        doc = yaml.safe_load(LAB.read_text())
        assert anon.put("/api/v1/sites/lab", json=doc, headers=READ).status_code == 401
        assert anon.delete("/api/v1/sites/lab").status_code == 401
        r = anon.post("/api/v1/sites/lab/entities/r1/reset", headers={"Authorization": "Basic x"})
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    with (
        connect(f"ws://127.0.0.1:{server.http_port}/api/v1/ws", open_timeout=5) as refused,
        pytest.raises(ConnectionClosed) as closed,
    ):
        refused.recv(timeout=5)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
    assert WRITE["Authorization"].split()[1] not in server.log.read_text()


def test_sites_over_rest(server: Server, bus: zenoh.Session, http: httpx.Client) -> None:
    doc: dict[str, Any] = yaml.safe_load(LAB.read_text())
    doc["name"] = "annex"
    mismatch = http.put("/api/v1/sites/other", json=doc, headers=WRITE)
    assert mismatch.status_code == 422 and "annex" in mismatch.json()["detail"]
    broken = json.loads(json.dumps(doc))
    broken["robots"][0]["estimators"][1]["params"]["p_miss"] = 5
    r = http.put("/api/v1/sites/annex", json=broken, headers=WRITE)
    assert r.status_code == 422 and "params.p_miss" in r.json()["detail"]
    invalid = json.loads(json.dumps(doc))
    invalid["floor_maps"][0]["lattice"]["spacing_m"] = 0
    r = http.put("/api/v1/sites/annex", json=invalid, headers=WRITE)
    assert r.status_code == 422 and "spacing_m" in json.dumps(r.json()["detail"])
    r = http.put("/api/v1/sites/annex", json=doc, headers=WRITE)
    assert r.status_code == 200
    assert r.json() | {"floor_discs": []} == {
        "name": "annex",
        "created": True,
        "entities": 3,
        "floor_discs": [],
        "notes": [],
    }
    assert [d["robot_id"] for d in r.json()["floor_discs"]] == ["r1"]
    assert http.get("/api/v1/sites/annex").json()["name"] == "annex"

    def alive() -> list[str]:
        return [
            str(r.ok.key_expr)
            for r in bus.liveliness().get("rfid/v1/annex/alive/service/*")
            if r.ok
        ]

    assert wait_for(alive) == ["rfid/v1/annex/alive/service/rfidloc"]
    assert http.delete("/api/v1/sites/annex", headers=WRITE).status_code == 204
    r = http.get("/api/v1/sites/annex")
    assert r.status_code == 404 and "annex" in r.json()["detail"]
    assert http.delete("/api/v1/sites/annex", headers=WRITE).status_code == 404
    wait_for(lambda: not alive())


def test_replacing_a_site_keeps_unchanged_estimators_live(http: httpx.Client) -> None:
    def updates() -> dict[str, int]:
        ents = http.get("/api/v1/sites/lab/entities").json()["entities"]
        return {e["entity_id"]: e["updates"] for e in ents if e["kind"] != "tag"}

    before = updates()
    assert before["r1"] > 0 and before["box"] > 0
    doc: dict[str, Any] = yaml.safe_load(LAB.read_text())
    r = http.put("/api/v1/sites/lab", json=doc, headers=WRITE)
    assert r.status_code == 200 and r.json()["created"] is False
    assert updates() == before
    doc["objects"][0]["estimator"]["params"]["lost_after_invalid"] = 20
    assert http.put("/api/v1/sites/lab", json=doc, headers=WRITE).status_code == 200
    after = updates()
    assert after["box"] == 0 and after["r1"] == before["r1"]
    assert http.get("/api/v1/sites/lab/entities/box/pose").status_code == 404  # no pose yet


def test_restart_resumes_site_and_estimators(server: Server, http: httpx.Client) -> None:
    before = {e["entity_id"]: e for e in http.get("/api/v1/sites/lab/entities").json()["entities"]}
    pose_before = http.get("/api/v1/sites/lab/entities/r1/pose").json()
    assert server.stop() == 0  # graceful: lifespan shutdown ran
    server.start(with_sites=False)  # the site comes from SQLite this time
    after = {e["entity_id"]: e for e in http.get("/api/v1/sites/lab/entities").json()["entities"]}
    assert set(after) == set(before)
    assert {k: v["updates"] for k, v in after.items()} == {
        k: v["updates"] for k, v in before.items()
    }
    assert metric(http, "rfidloc_snapshots_restored_total") == 3
    assert http.get("/api/v1/sites/lab/entities/r1/pose").json() == pose_before
    particles = http.get("/api/v1/sites/lab/entities/r1/particles", params={"max": 10})
    assert particles.status_code == 200
