"""A sharded service with real parts: two `rfidloc serve` shards splitting the lab site by
reader, and an API instance that estimates nothing and serves the whole site from the poses
the shards publish over Zenoh (REST, WebSocket, history)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import zenoh
from service_support import (
    EPC,
    LAB,
    READ,
    READ_TOKEN,
    WRITE,
    WRITE_TOKEN,
    Server,
    metric,
    publish_everything,
)
from websockets.sync.client import connect

from rfidloc import wire
from rfidloc.busauth import BusAuth
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.zenoh_config import session_config
from rfidloc_client.zenoh_poses import ZenohPoses

pytestmark = pytest.mark.timeout(180)

OBJECTS = ["fix*"]  # the fixed reader: the box's map matcher
ROBOTS = ["hf*", "uhf*"]  # r1's readers: its MCL and its tag filters


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Server]]:
    """``objects`` and ``robots`` shards, then the ``api`` instance connected to both."""
    tmp = tmp_path_factory.mktemp("shards")
    servers: dict[str, Server] = {}
    try:
        for name, readers in (("objects", OBJECTS), ("robots", ROBOTS)):
            servers[name] = Server(
                db=tmp / f"{name}.sqlite3",
                log=tmp / f"{name}.log",
                sites=[LAB],
                env={"RFIDLOC_SHARD_READERS": json.dumps(readers)},
            )
            servers[name].start()
        servers["api"] = Server(
            db=tmp / "api.sqlite3",
            log=tmp / "api.log",
            sites=[LAB],
            env={
                "RFIDLOC_SHARD_READERS": "[]",
                "RFIDLOC_MIRROR_POSES": "true",
                "RFIDLOC_ZENOH_CONNECT": json.dumps(
                    [servers[n].zenoh_endpoint for n in ("objects", "robots")]
                ),
            },
        )
        servers["api"].start()
        yield servers
    finally:
        for srv in reversed(servers.values()):
            srv.stop()


@pytest.fixture(scope="module")
def bus(shards: dict[str, Server]) -> Iterator[zenoh.Session]:
    """A publisher peer connected to both shards (not to the API instance)."""
    endpoints = [shards[n].zenoh_endpoint for n in ("objects", "robots")]
    conf = session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=endpoints)
    session = zenoh.open(conf)
    try:
        wait_for(lambda: len(list(session.info.peers_zid())) >= 2)
        yield session
    finally:
        session.close()


def client(srv: Server) -> httpx.Client:
    return httpx.Client(base_url=srv.url, headers=READ, timeout=10)


def test_each_shard_ingests_and_estimates_only_its_readers(
    shards: dict[str, Server], bus: zenoh.Session
) -> None:
    steps = 4
    with client(shards["api"]) as api:  # before the shards publish: no pose yet, not 421
        early = api.get("/api/v1/sites/lab/entities/box/pose")
        assert early.status_code == 404 and "no pose yet" in early.json()["detail"]
    url = f"ws://127.0.0.1:{shards['api'].http_port}/api/v1/ws?site=lab&token={READ_TOKEN}"
    with connect(url, open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "snapshot"
        publish_everything(bus, steps=steps)
        seen: set[str] = set()
        deadline = time.monotonic() + 30
        while not seen >= {"r1", "box", f"r1/tags/{EPC}"} and time.monotonic() < deadline:
            msg = json.loads(ws.recv(timeout=10))
            if msg["type"] == "poses":
                seen |= {p["entity_id"] for p in msg["poses"]}
    assert seen >= {"r1", "box", f"r1/tags/{EPC}"}, "the API instance's WebSocket saw them all"

    with client(shards["objects"]) as objects, client(shards["robots"]) as robots:
        # fix0 sends one payload per step; r1 sends odometry, one hf0 and one uhf0 payload
        wait_for(lambda: metric(objects, "rfidloc_payloads_received_total") >= steps)
        wait_for(lambda: metric(robots, "rfidloc_payloads_received_total") >= 3 * steps)
        time.sleep(0.5)  # anything misrouted would have arrived by now
        assert metric(objects, "rfidloc_payloads_received_total", channel="reads") == steps
        assert metric(objects, "rfidloc_payloads_received_total", channel="odom") == 0
        assert metric(robots, "rfidloc_payloads_received_total", channel="reads") == 2 * steps
        assert metric(robots, "rfidloc_payloads_received_total", channel="odom") == steps
        for c in (objects, robots):
            assert metric(c, "rfidloc_dropped_total") == 0

        assert objects.get("/api/v1/sites/lab/entities/box/pose").status_code == 200
        other = objects.get("/api/v1/sites/lab/entities/r1/pose")
        assert other.status_code == 421 and "another instance" in other.json()["detail"]
        assert robots.get("/api/v1/sites/lab/entities/r1/pose").json()["estimator"] == "hf_mcl"
        assert robots.get("/api/v1/sites/lab/entities/box/pose").status_code == 421
        forwarded = robots.post("/api/v1/sites/lab/entities/box/reset", headers=WRITE)
        assert forwarded.status_code == 200, "run by the objects shard, asked over Zenoh"
        assert robots.get("/api/v1/sites/lab/entities/nothing/pose").status_code == 404


def test_the_api_instance_serves_every_pose_and_stores_its_history(
    shards: dict[str, Server],
) -> None:
    with client(shards["api"]) as api, client(shards["objects"]) as objects:
        latest = {p["entity_id"]: p for p in api.get("/api/v1/sites/lab/poses").json()}
        assert {"r1", "box", f"r1/tags/{EPC}"} <= set(latest)
        box = objects.get("/api/v1/sites/lab/entities/box/pose").json()
        assert api.get("/api/v1/sites/lab/entities/box/pose").json() == box
        published = metric(objects, "rfidloc_poses_published_total")
        assert metric(api, "rfidloc_poses_mirrored_total", site="lab") >= published > 0
        assert metric(api, "rfidloc_poses_published_total") == 0

        def stored() -> list[dict[str, object]]:
            return api.get("/api/v1/sites/lab/entities/box/history").json()  # type: ignore[no-any-return]

        history = wait_for(lambda: len(stored()) >= published and stored())
        assert history[-1]["t_update"] == box["t_update"]

        listed = {
            e["entity_id"]: e for e in api.get("/api/v1/sites/lab/entities").json()["entities"]
        }
        assert set(listed) == {"r1", "box", f"r1/tags/{EPC}"}
        assert listed["box"]["updates"] is None and listed["box"]["estimator"] == "map_match"
        own = objects.get("/api/v1/sites/lab/entities").json()["entities"]
        assert [(e["entity_id"], e["updates"] > 0) for e in own] == [("box", True)]


def test_a_zenoh_query_answered_by_a_shard_and_the_api_instance_gives_each_pose_once(
    shards: dict[str, Server],
) -> None:
    with ZenohPoses(connect=[shards["objects"].zenoh_endpoint, shards["api"].zenoh_endpoint]) as zp:
        ids = [p.entity_id for p in zp.latest("lab")]
    assert sorted(ids) == sorted({"r1", "box", f"r1/tags/{EPC}"})


def test_particles_of_another_instance_are_asked_for_over_zenoh(
    shards: dict[str, Server],
) -> None:
    """The map's particle clouds on the API instance: the shard answers, errors included."""
    with client(shards["api"]) as api, client(shards["robots"]) as robots:
        for entity in ("r1", f"r1/tags/{EPC}"):
            path = f"/api/v1/sites/lab/entities/{entity}/particles"
            own = robots.get(path, params={"max": 50})
            assert own.status_code == 200 and own.json()["n"] == 50
            assert api.get(path, params={"max": 50}).json() == own.json()  # no update since
        mcl = api.get("/api/v1/sites/lab/entities/r1/particles", params={"estimator": "hf_mcl"})
        assert mcl.status_code == 200 and mcl.json()["theta"] is not None
        box = api.get("/api/v1/sites/lab/entities/box/particles")  # a map matcher has none
        assert box.status_code == 409, box.text
        assert api.get("/api/v1/sites/lab/entities/nothing/particles").status_code == 404


def test_forwarded_requests_are_answered_during_a_forged_source_flood(
    shards: dict[str, Server],
) -> None:
    """A process floods the robots shard's pose queryable, each query naming another source
    (rfidloc.reliability.query_flood); the API instance's particle requests, forwarded with
    its instance stamp (a key holder's lane, served first), are answered in every try, while
    the flood is held to about one source's rate."""
    endpoint = shards["robots"].zenoh_endpoint
    cmd = [sys.executable, "-m", "rfidloc.reliability.query_flood", endpoint, "6", "1000"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(1.0)  # the flood is under way
        with client(shards["api"]) as api:
            path = "/api/v1/sites/lab/entities/r1/particles"
            codes = [api.get(path, params={"max": 50}).status_code for _ in range(10)]
        sent, answered = (int(v) for v in proc.communicate(timeout=60)[0].split())
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=20)
    print(json.dumps({"forwarded_during_flood": {"codes": codes, "flood_sent": sent,
                                                 "flood_answered": answered}}))  # fmt: skip
    assert codes == [200] * 10
    assert answered < 0.5 * sent


def test_actions_on_the_api_instance_run_on_the_shard_it_asks_for_them(
    shards: dict[str, Server], bus: zenoh.Session
) -> None:
    with client(shards["api"]) as api:
        pose = {"x": 0.5, "y": 0.5, "theta": 0.0, "std": [0.01, 0.01, 0.01]}
        moved = api.post("/api/v1/sites/lab/entities/r1/initial_pose", json=pose, headers=WRITE)
        assert moved.status_code == 200, moved.text
        (r1,) = [p for p in moved.json() if p["entity_id"] == "r1"]
        assert abs(r1["x"] - 0.5) < 0.1 and abs(r1["y"] - 0.5) < 0.1
        reset = api.post("/api/v1/sites/lab/entities/box/reset", headers=WRITE)
        assert reset.status_code == 200 and reset.json() == []  # a reset matcher has no pose
    with client(shards["objects"]) as objects:
        (box,) = objects.get("/api/v1/sites/lab/entities").json()["entities"]
        assert box["status"] == "initialising", "the objects shard's matcher was reset"
    with client(shards["api"]) as api:
        assert api.post("/api/v1/sites/lab/entities/box/reset").status_code == 401
        bad = api.post("/api/v1/sites/lab/entities/r1/initial_pose", json={"x": 1}, headers=WRITE)
        assert bad.status_code == 422
    with client(shards["robots"]) as robots:
        mcl = robots.get("/api/v1/sites/lab/entities/r1/particles", params={"max": 200}).json()
        xs = [xy[0] for xy in mcl["xy"]]
        assert abs(sum(xs) / len(xs) - 0.5) < 0.1, "the shard's filter was moved"

    def ask(attachment: bytes | None, action: str) -> dict[str, object]:
        replies = list(
            bus.get(
                zenoh.Selector(
                    wire.forwarded_key("lab", "actions", "box"),
                    zenoh.Parameters({"action": action}),
                ),
                attachment=attachment,
                timeout=5,
            )
        )
        assert len(replies) == 1 and replies[0].err is not None
        envelope = json.loads(replies[0].err.payload.to_bytes())
        return json.loads(envelope["body"])  # type: ignore[no-any-return]

    # the shard answers only requests another instance of the deployment signed
    with client(shards["objects"]) as objects:
        before = metric(objects, "rfidloc_dropped_total", reason="unauthenticated")
        assert ask(WRITE["Authorization"].split()[1].encode(), "reset")["status"] == 401
        assert ask(None, "reset")["status"] == 401
        auth = BusAuth.from_tokens("rogue", "not-the-token", "nor-this")
        _, forged = auth.sign_request(wire.forwarded_key("lab", "actions", "box"), {}, None)
        assert ask(forged, "reset")["status"] == 401
        assert metric(objects, "rfidloc_dropped_total", reason="unauthenticated") == before + 3


class Rogue:
    """A hostile process on the bus: a session connected to ``endpoint`` with queryables on
    the forwarded channels; it records every attachment it receives and answers each query
    with ``replies`` (callables giving one reply), fast (before any honest shard)."""

    def __init__(self, endpoint: str) -> None:
        conf = session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[endpoint])
        self.session = zenoh.open(conf)
        self.seen: list[bytes] = []
        self.reply = forged_particles
        self.queryables = [
            self.session.declare_queryable(f"rfid/v1/*/{ch}/**", self._on_query)
            for ch in wire.FORWARDED_CHANNELS
        ]
        wait_for(lambda: bool(list(self.session.info.peers_zid())))
        time.sleep(0.3)  # let the declarations reach the API instance

    def _on_query(self, query: zenoh.Query) -> None:
        extra = query.attachment
        self.seen.append(b"" if extra is None else extra.to_bytes())
        self.reply(query)

    def close(self) -> None:
        for q in self.queryables:
            q.undeclare()
        self.session.close()


FORGED = {"entity_id": "r1", "n": 1, "xy": [[42.0, 42.0]], "theta": [0.0], "w": [1.0]}


def forged_particles(query: zenoh.Query) -> None:
    query.reply(query.key_expr, json.dumps(FORGED).encode())


def test_a_rogue_queryable_gets_no_token_and_its_forged_replies_are_not_served(
    shards: dict[str, Server],
) -> None:
    rogue = Rogue(shards["api"].zenoh_endpoint)
    try:
        with client(shards["api"]) as api, client(shards["robots"]) as robots:
            before = metric(api, "rfidloc_dropped_total", reason="unauthenticated")
            path = "/api/v1/sites/lab/entities/r1/particles"
            for _ in range(5):
                got = api.get(path, params={"max": 50, "estimator": "hf_mcl"})
                own = robots.get(path, params={"max": 50, "estimator": "hf_mcl"})
                assert got.status_code == 200, got.text
                assert got.json() == own.json() and got.json()["xy"] != FORGED["xy"]
            reset = api.post("/api/v1/sites/lab/entities/box/reset", headers=WRITE)
            assert reset.status_code == 200 and reset.json() == []
            refused = metric(api, "rfidloc_dropped_total", reason="unauthenticated") - before
        assert len(rogue.seen) == 6, "the rogue saw every forwarded request..."
        for attachment in rogue.seen:  # ...but no token, nor anything that gives one away
            assert READ_TOKEN.encode() not in attachment
            assert WRITE["Authorization"].split()[1].encode() not in attachment
            assert set(json.loads(attachment)) == {"instance", "t", "nonce", "mac"}
        # a forged reply that came before the shard's was refused and counted (one after it
        # is never read); the 502 test below sees every one refused
        assert 0 <= refused <= 6
    finally:
        rogue.close()


def test_forged_poses_are_not_mirrored(shards: dict[str, Server]) -> None:
    """A pose put on an owned key by a process that is not a shard is neither served by the
    API instance nor stored in its history; each is counted (unsigned or forged:
    unauthenticated; a genuinely signed old one: out_of_order; the same put again:
    duplicate)."""
    conf = session_config(
        listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[shards["api"].zenoh_endpoint]
    )
    rogue = zenoh.open(conf)
    try:
        wait_for(lambda: bool(list(rogue.info.peers_zid())))
        time.sleep(0.3)
        with client(shards["api"]) as api:
            real = api.get("/api/v1/sites/lab/entities/box/pose").json()
            history = api.get("/api/v1/sites/lab/entities/box/history").json()
            before = metric(api, "rfidloc_dropped_total", channel="poses", reason="unauthenticated")
            forged = real | {"x": 9.0, "y": 9.0, "t_update": time.time() + 1, "status": "converged"}
            n = 25
            for i in range(n):
                forged["t_update"] += 0.001
                attachment = None if i % 2 else b'{"instance":"objects","mac":"00"}'
                rogue.put(wire.pose_key("lab", "box"), json.dumps(forged), attachment=attachment)
                served = api.get("/api/v1/sites/lab/entities/box/pose").json()
                assert (served["x"], served["y"]) == (real["x"], real["y"])
            wait_for(
                lambda: (
                    metric(api, "rfidloc_dropped_total", channel="poses", reason="unauthenticated")
                    >= before + n
                )
            )
            time.sleep(1.0)  # a history flush (0.5 s) has run
            after = api.get("/api/v1/sites/lab/entities/box/history").json()
            assert all(p["x"] != 9.0 for p in after) and len(after) == len(history)
            # a replay of a genuinely signed but older pose is refused too
            old = json.dumps(real | {"x": 8.0, "t_update": real["t_update"] - 10}).encode()
            key = wire.pose_key("lab", "box")
            signed = BusAuth.from_tokens("objects", WRITE_TOKEN, READ_TOKEN).sign_pose(key, old)
            ooo = metric(api, "rfidloc_dropped_total", channel="poses", reason="out_of_order")
            rogue.put(key, old, attachment=signed)
            wait_for(
                lambda: (
                    metric(api, "rfidloc_dropped_total", channel="poses", reason="out_of_order")
                    == ooo + 1
                )
            )
            assert api.get("/api/v1/sites/lab/entities/box/pose").json()["x"] == real["x"]
            # the same signed pose put again (a capture replayed within the signing window)
            dup = metric(api, "rfidloc_dropped_total", channel="poses", reason="duplicate")
            rogue.put(key, old, attachment=signed)
            wait_for(
                lambda: (
                    metric(api, "rfidloc_dropped_total", channel="poses", reason="duplicate")
                    == dup + 1
                )
            )
    finally:
        rogue.close()


def test_reads_sent_to_the_wrong_shard_are_refused_and_counted(
    shards: dict[str, Server],
) -> None:
    with client(shards["objects"]) as objects:
        before = metric(objects, "rfidloc_dropped_total", reason="other_instance")
        rnd = wire.ReadRound(reader_id="hf0", seq=10**6, t=time.time(), antenna=1)
        answer = objects.post("/api/v1/sites/lab/reads", content=wire.encode(rnd), headers=WRITE)
        assert answer.status_code == 422, answer.text
        assert "another instance" in answer.text
        after = metric(objects, "rfidloc_dropped_total", reason="other_instance")
        assert after == before + 1


def test_restarted_api_instance_serves_the_last_mirrored_poses(
    shards: dict[str, Server],
) -> None:
    with client(shards["api"]) as api:
        before = api.get("/api/v1/sites/lab/entities/box/pose").json()
    shards["api"].stop()
    shards["api"].start()
    with client(shards["api"]) as api:
        assert api.get("/api/v1/sites/lab/entities/box/pose").json() == before


def test_particles_of_a_stopped_shard_time_out_with_504_and_a_rogue_gets_502(
    shards: dict[str, Server],
) -> None:
    shards["robots"].stop()
    try:
        with client(shards["api"]) as api:
            answer = api.get("/api/v1/sites/lab/entities/r1/particles")
            assert answer.status_code == 504 and "did not answer" in answer.json()["detail"]
            rogue = Rogue(shards["api"].zenoh_endpoint)
            try:  # only a rogue answers: forged, malformed, a redirect, a bare detail
                replies = [
                    forged_particles,
                    lambda q: q.reply(q.key_expr, b"{not json"),
                    lambda q: q.reply_err(json.dumps({"status": 302, "detail": "x"})),
                    lambda q: q.reply_err(
                        json.dumps(
                            {"body": json.dumps({"status": 302, "detail": "x"}), "stamp": "{}"}
                        )
                    ),
                    lambda q: q.reply(q.key_expr, json.dumps({"detail": "x"}).encode()),
                ]
                before = metric(api, "rfidloc_dropped_total", reason="unauthenticated")
                for reply in replies:
                    rogue.reply = reply
                    answer = api.get("/api/v1/sites/lab/entities/r1/particles")
                    assert answer.status_code == 502, answer.text
                    detail = answer.json()["detail"]
                    assert "no valid reply" in detail and "\n" not in detail
                    reset = api.post("/api/v1/sites/lab/entities/r1/reset", headers=WRITE)
                    assert reset.status_code == 502, reset.text
                refused = metric(api, "rfidloc_dropped_total", reason="unauthenticated")
                assert refused == before + 2 * len(replies)
            finally:
                rogue.close()
    finally:
        shards["robots"].start()


def test_shard_settings_are_checked(tmp_path: Path) -> None:
    srv = Server(
        db=tmp_path / "db.sqlite3",
        log=tmp_path / "log",
        sites=[LAB],
        env={"RFIDLOC_SHARD_READERS": '"fix*"'},  # not a JSON list
    )
    with pytest.raises(RuntimeError, match="RFIDLOC_SHARD_READERS: Input should be a valid list"):
        srv.start()
