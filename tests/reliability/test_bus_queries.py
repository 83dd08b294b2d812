"""Pose queries on the open (default) bus: a rogue queryable, a query flood.

Real parts: `rfidloc serve` (the lab site) in a subprocess, the rogue and the flooder in
processes of their own (Zenoh peers on loopback, multicast off), the client
`rfidloc_client.zenoh_poses.ZenohPoses` in client mode, as a consumer runs it.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
import zenoh
from conftest import peer, site_copy

from rfidloc import wire
from rfidloc.procs import wait_for
from rfidloc.reliability.procs import READ, Service, metric_samples
from rfidloc_client.zenoh_poses import ZenohPoses

pytestmark = pytest.mark.timeout(300)

ROGUE = """
import signal, sys, time, zenoh
from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.zenoh_config import session_config
signal.signal(signal.SIGTERM, signal.default_int_handler)
s = zenoh.open(session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[sys.argv[1]]))
forged = wire.encode(wire.PoseMessage(site="lab", entity_id="box", kind="object", frame="world",
    t=time.time(), t_update=time.time() + 3600, x=9.0, y=9.0, theta=None,
    cov=[[0.01, 0, 0], [0, 0.01, 0], [0, 0, 1]], estimator="map_match", variant="faithful",
    status="converged"))
q = s.declare_queryable("rfid/v1/*/poses/**", lambda q: q.reply("rfid/v1/lab/poses/box", forged))
tok = None
if sys.argv[2] == "impersonate":  # also claim to be the service instance of site lab
    tok = s.liveliness().declare_token(wire.alive_service_id_key("lab", "rfidloc", str(s.zid())))
print("ready", flush=True)
try:
    while True:
        time.sleep(1)
except KeyboardInterrupt:
    pass
finally:
    if tok is not None:
        tok.undeclare()
    q.undeclare()
    s.close()
"""
"""A rogue process: a queryable on every site's poses answering a forged box pose at
(9, 9), newer than any real one; with argv[2] ``impersonate`` it also declares the service
instance's liveliness token of site lab for its own session."""

FLOODER = """
import signal, sys, time, zenoh
from rfidloc.ports import free_port
from rfidloc.zenoh_config import session_config
signal.signal(signal.SIGTERM, signal.default_int_handler)
s = zenoh.open(session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[sys.argv[1]]))
replies = [0]
def on_reply(reply):
    replies[0] += 1
n, end = 0, time.monotonic() + float(sys.argv[2])
time.sleep(0.5)
print("ready", flush=True)
try:
    while time.monotonic() < end:
        s.get("rfid/v1/lab/poses/**", on_reply, timeout=10.0)
        n += 1
except KeyboardInterrupt:
    pass
finally:
    print(n, replies[0], flush=True)
    s.close()
"""
"""A process sending pose queries without pause for argv[2] seconds (replies to a callback,
so it never waits for them; no source named), then printing queries sent, replies got."""


def _box_round(seq: int, crates: int = 0) -> bytes:
    """A round of the fixed reader reading the box's tags and those of ``crates`` crates."""
    reads = [
        wire.TagRead(epc=e, rssi_dbm=v)
        for e, v in (("B0B0001", -46.3), ("B0B0002", -49.3), ("B0B0003", -47.6))
    ]
    reads += [wire.TagRead(epc=e, rssi_dbm=-50.0) for i in range(crates) for e in _crate_epcs(i)]
    return wire.encode(
        wire.ReadRound(reader_id="fix0", seq=seq, t=time.time(), antenna=1, reads=reads)
    )


def _crate_epcs(i: int) -> list[str]:
    return [f"C{i:04X}{j}" for j in range(3)]


def _with_crates(site: Path, n: int) -> Path:
    """The lab site with ``n`` more objects (crates of three tags) on the fixed reader."""
    doc = yaml.safe_load(site.read_text())
    box = doc["objects"][0]
    for i in range(n):
        tags = [{"epc": e, "x": 0.1 * (i % 20), "y": 0.1 * (i // 20) + 0.05 * j}
                for j, e in enumerate(_crate_epcs(i))]  # fmt: skip
        doc["objects"].append(box | {"id": f"crate{i}", "tags": tags})
    site.write_text(yaml.safe_dump(doc))
    return site


@contextmanager
def _service(
    tmp: Path, env: dict[str, str] | None = None, crates: int = 0
) -> Iterator[tuple[Service, str]]:
    """The lab service (with ``crates`` more objects) with a pose for every object (rounds of
    its fixed reader put by a peer of ours); yields it and its Zenoh id from /api/v1/ready."""
    site = _with_crates(site_copy(tmp, "lab"), crates)
    env = {"RFIDLOC_MAX_PAYLOAD_BYTES": "1000000"} | (env or {})
    svc = Service(db=tmp / "db.sqlite3", log=tmp / "service.log", sites=[site], env=env)
    bus = None
    try:
        svc.start(timeout=120)
        bus = peer(svc.zenoh_endpoint)
        with httpx.Client(base_url=svc.url, headers=READ, timeout=30) as http:
            for seq in range(1, 6):
                bus.put(wire.reads_key("lab", "fix0"), _box_round(seq, crates))
                time.sleep(0.05)
            wait_for(lambda: http.get("/api/v1/sites/lab/entities/box/pose").status_code == 200, 20)
            if crates:
                last = f"/api/v1/sites/lab/entities/crate{crates - 1}/pose"
                wait_for(lambda: http.get(last).status_code == 200, 30)
            zid = http.get("/api/v1/ready").json()["zenoh_id"]
        yield svc, zid
    finally:
        if bus is not None:
            bus.close()
        svc.stop()


@contextmanager
def _child(script: str, *args: str) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen(
        [sys.executable, "-c", script, *args], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=20)


def _raw_replies(endpoint: str) -> list[tuple[str, bytes]]:
    """Every reply to one pose query, unchecked: (replier zid, payload)."""
    with ZenohPoses(connect=[endpoint]) as zp:
        session = zp.open()._session
        assert session is not None
        replies = session.get(
            "rfid/v1/lab/poses/**", consolidation=zenoh.ConsolidationMode.NONE, timeout=2.0
        )
        return [
            (str(r.replier_id.zid) if r.replier_id else "", r.ok.payload.to_bytes())
            for r in replies
            if r.ok is not None
        ]


@pytest.mark.slow
def test_latest_takes_replies_only_from_the_service(tmp_path: Path) -> None:
    """A rogue queryable answers every pose query with a forged box pose; latest() serves
    the service's pose in every query and refuses the rogue's reply each time; a rogue that
    also declares the service's token is trusted by that token (the open bus cannot tell),
    but not by a client that names the service's Zenoh id from /api/v1/ready."""
    n = 20
    with _service(tmp_path) as (svc, zid), _child(ROGUE, svc.zenoh_endpoint, "queryable"):
        raw = wait_for(lambda: [z for z, _ in _raw_replies(svc.zenoh_endpoint) if z != zid])
        assert raw, "the rogue answers pose queries (control)"
        with ZenohPoses(connect=[svc.zenoh_endpoint]) as zp:
            wait_for(lambda: zp.service_sessions("lab") == {"lab": {zid}}, 20)
            forged = real = 0
            for _ in range(n):
                poses = [p for p in zp.latest("lab") if p.entity_id == "box"]
                forged += sum(1 for p in poses if p.x == 9.0)
                real += sum(1 for p in poses if p.x != 9.0)
            refused = zp.refused
            trusted = [p for p in zp.latest("lab", trusted=[zid]) if p.entity_id == "box"]
    print(json.dumps({"rogue_queryable": {"queries": n, "real": real, "forged": forged,
                                          "refused": refused}}))  # fmt: skip
    assert (forged, real) == (0, n)
    assert refused >= n  # the rogue's reply came each time and was refused
    assert [p.x != 9.0 for p in trusted] == [True]

    second = tmp_path / "impersonated"
    second.mkdir()
    with (
        _service(second) as (svc, zid),
        _child(ROGUE, svc.zenoh_endpoint, "impersonate"),
        ZenohPoses(connect=[svc.zenoh_endpoint]) as zp,
    ):
        # on the open bus a token is anyone's to declare: the impersonator is trusted by
        # discovery (docs/reliability.md says so); the service's id from REST is not fooled
        sessions = wait_for(lambda: zp.service_sessions("lab").get("lab", set()) - {zid}, 20)
        assert len(sessions) == 1  # the rogue's session, beside the service's
        anchored = [p for p in zp.latest("lab", trusted=[zid]) if p.entity_id == "box"]
        assert [p.x != 9.0 for p in anchored] == [True]


def _query_drops(before: str, after: str, reason: str) -> float:
    """Queries dropped for ``reason`` between two /metrics texts."""
    return sum(
        metric_samples(text, "rfidloc_dropped_total", channel="query", reason=reason) * sign
        for text, sign in ((after, 1), (before, -1))
    )


def _flood_phase(svc: Service, zid: str, flood_s: float, tries: int) -> dict[str, Any]:
    """``tries`` latest() calls (with the service's id as the trusted one) while a
    :data:`FLOODER` process floods pose queries; what came back and what was dropped."""
    with httpx.Client(base_url=svc.url, headers=READ, timeout=60) as http:
        before = http.get("/metrics").text
        with _child(FLOODER, svc.zenoh_endpoint, repr(flood_s)) as proc:
            time.sleep(1.0)  # the flood is under way
            got, took, health = [], [], []
            with ZenohPoses(connect=[svc.zenoh_endpoint]) as zp:
                for _ in range(tries):
                    t0 = time.monotonic()
                    poses = zp.latest("lab", trusted=[zid], timeout_s=2.0)
                    took.append(time.monotonic() - t0)
                    got.append(sum(1 for p in poses if p.entity_id == "box"))
                    t0 = time.monotonic()
                    http.get("/api/v1/health")
                    health.append(time.monotonic() - t0)
            assert proc.stdout is not None
            out = proc.communicate(timeout=flood_s + 60)[0].split()
        after = http.get("/metrics").text

    return {
        "queries_sent": int(out[0]),
        "flood_replies": int(out[1]),
        "latest_box_poses": got,
        "latest_s_median": round(statistics.median(took), 3),
        "health_s_max": round(max(health), 3),
        "rate_limited": _query_drops(before, after, "rate_limited"),
        "queue_full": _query_drops(before, after, "queue_full"),
    }


FLOOD_S = float(os.environ.get("RFIDLOC_QUERY_FLOOD_S", "6"))


@pytest.mark.slow
def test_a_query_flood_is_rate_limited_and_latest_still_answers(tmp_path: Path) -> None:
    """A process floods pose queries: the service answers it at its source's rate (the rest
    dropped unanswered, counted rate_limited) and latest() from another client gets the box
    pose in every try."""
    with _service(tmp_path) as (svc, zid):
        out = _flood_phase(svc, zid, FLOOD_S, tries=5)
    print(json.dumps({"query_flood": out}))
    assert out["latest_box_poses"] == [1] * 5
    assert out["rate_limited"] > 0.5 * out["queries_sent"]
    # the flood got at most its burst plus its rate's worth of answers (one pose each)
    assert out["flood_replies"] <= 40 + 20 * (FLOOD_S + 5)


@pytest.mark.long
@pytest.mark.parametrize("crates", [0, 300])
def test_a_query_flood_side_by_side_with_the_limit_off(tmp_path: Path, crates: int) -> None:
    """The same flood (15 s, 10 tries) with the per-source limit and with it off
    (RFIDLOC_ZENOH_QUERY_RATE_PER_S=0), on the lab site and on the lab site with 300 more
    objects (each query then answers 301 poses); figures printed for docs/reliability.md."""
    results = {}
    for name, env in (("limited", {}), ("off", {"RFIDLOC_ZENOH_QUERY_RATE_PER_S": "0"})):
        (tmp_path / name).mkdir()
        with _service(tmp_path / name, env, crates) as (svc, zid):
            results[name] = _flood_phase(svc, zid, 15.0, tries=10)
    print(json.dumps({"query_flood_side_by_side": {"crates": crates} | results}))
    assert results["limited"]["latest_box_poses"] == [1] * 10


BUS_KEY = "k" * 8 + "-bus-key-of-the-test"
"""The deployment's bus key in these tests (``RFIDLOC_BUS_KEY``)."""

KEYED_ROGUE = """
import json, signal, sys, time, zenoh
from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.zenoh_config import session_config
signal.signal(signal.SIGTERM, signal.default_int_handler)
s = zenoh.open(session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[sys.argv[1]]))
time.sleep(0.5)
# genuine signed replies of the service, captured by asking it (replayed to others below)
captured = [(str(r.ok.key_expr), r.ok.payload.to_bytes(), r.ok.attachment.to_bytes())
            for r in s.get("rfid/v1/lab/poses/**", timeout=5.0) if r.ok is not None
            and r.ok.attachment is not None]
forged = wire.encode(wire.PoseMessage(site="lab", entity_id="box", kind="object", frame="world",
    t=time.time(), t_update=time.time() + 3600, x=9.0, y=9.0, theta=None,
    cov=[[0.01, 0, 0], [0, 0.01, 0], [0, 0, 1]], estimator="map_match", variant="faithful",
    status="converged"))
stamp = json.dumps({"instance": "rfidloc", "mac": "00" * 32, "t": time.time()}).encode()
def answer(q):
    q.reply("rfid/v1/lab/poses/box", forged, attachment=stamp)     # forged, bogus stamp
    for key, payload, extra in captured:                           # genuine, replayed
        q.reply(key, payload, attachment=extra)
q = s.declare_queryable("rfid/v1/*/poses/**", answer)
tok = s.liveliness().declare_token(wire.alive_service_id_key("lab", "rfidloc", str(s.zid())))
pub = [0]
def replay(sample):  # every live pose put again as it came (payload and stamp), and a forged one
    if sample.kind == zenoh.SampleKind.PUT:
        extra = sample.attachment
        pending.append((str(sample.key_expr), sample.payload.to_bytes(),
                        None if extra is None else extra.to_bytes()))
pending = []
sub = s.declare_subscriber("rfid/v1/lab/poses/**", replay, allowed_origin=zenoh.Locality.REMOTE)
assert captured, "the service's replies carry a stamp"
print("ready", flush=True)
try:
    while True:
        while pending:
            key, payload, extra = pending.pop(0)
            time.sleep(0.05)
            s.put(key, payload, attachment=extra)
            s.put(key, forged, attachment=stamp)
            pub[0] += 2
        time.sleep(0.02)
except KeyboardInterrupt:
    pass
finally:
    print(pub[0], flush=True)
    sub.undeclare()
    tok.undeclare()
    q.undeclare()
    s.close()
"""
"""A rogue process on the open bus that knows everything but the key: it declares the service
token of site lab for its own session, answers every pose query with a forged box pose under
a bogus stamp and with the service's genuine signed replies it captured by asking itself,
and puts every live pose again as it came (payload and stamp) followed by a forged one."""


@pytest.mark.slow
def test_with_the_bus_key_a_consumer_takes_only_what_the_service_signed(tmp_path: Path) -> None:
    """A service with RFIDLOC_BUS_KEY and the :data:`KEYED_ROGUE`: latest() given the key
    serves the service's pose in every query and refuses every rogue reply (forged and
    replayed); subscribe() given the key yields each live pose once and refuses the rogue's
    replays and forgeries. Beside it, a client without the key that trusts the service token
    (the open bus) takes the rogue's session as a service."""
    n = 20
    env = {"RFIDLOC_BUS_KEY": BUS_KEY}
    with _service(tmp_path, env) as (svc, zid), _child(KEYED_ROGUE, svc.zenoh_endpoint) as rogue:
        with ZenohPoses(connect=[svc.zenoh_endpoint]) as open_zp:
            # control: on the open bus the rogue's token makes it a service session
            sessions = wait_for(lambda: open_zp.service_sessions("lab").get("lab", set()), 20)
            wait_for(lambda: len(open_zp.service_sessions("lab").get("lab", set())) == 2, 20)
            open_forged = sum(1 for _ in range(n) for p in open_zp.latest("lab") if p.x == 9.0)
        assert zid in sessions
        with ZenohPoses(connect=[svc.zenoh_endpoint], bus_key=BUS_KEY) as zp:
            forged = real = 0
            for _ in range(n):
                poses = [p for p in zp.latest("lab") if p.entity_id == "box"]
                forged += sum(1 for p in poses if p.x == 9.0)
                real += sum(1 for p in poses if p.x != 9.0)
            refused_latest = zp.refused
            # live: rounds of the reader make the service publish box poses; the rogue puts
            # each again with its stamp, and a forged one
            live: list[wire.PoseMessage] = []
            listener = threading.Thread(
                target=lambda: live.extend(zp.subscribe("lab", "box", timeout_s=3.0))
            )
            listener.start()
            bus = peer(svc.zenoh_endpoint)
            try:
                time.sleep(0.5)  # the subscriber is declared
                for seq in range(10, 30):
                    bus.put(wire.reads_key("lab", "fix0"), _box_round(seq))
                    time.sleep(0.1)
            finally:
                listener.join(timeout=30)
                bus.close()
            refused_live = zp.refused - refused_latest
            # a client with another key gets nothing: the service refuses its stamp
            with svc.client() as http:
                before = metric_samples(http.get("/metrics").text, "rfidloc_dropped_total",
                                        channel="query", reason="unauthenticated")  # fmt: skip
                with ZenohPoses(connect=[svc.zenoh_endpoint], bus_key="another-key-" * 2) as bad:
                    wrong = bad.latest("lab", timeout_s=1.0)
                after = metric_samples(http.get("/metrics").text, "rfidloc_dropped_total",
                                       channel="query", reason="unauthenticated")  # fmt: skip
        rogue.terminate()
        put_by_rogue = int(rogue.communicate(timeout=20)[0].split()[-1])
    print(json.dumps({"bus_key": {
        "latest_queries": n, "real": real, "forged": forged, "refused": refused_latest,
        "open_bus_forged_taken": open_forged, "live_poses": len(live),
        "live_forged": sum(1 for p in live if p.x == 9.0), "rogue_puts": put_by_rogue,
        "live_refused": refused_live}}))  # fmt: skip
    assert open_forged > 0  # the open bus cannot tell (the control)
    assert (forged, real) == (0, n)
    assert refused_latest >= 2 * n  # a forged and at least one replayed reply each time
    assert live and all(p.x != 9.0 for p in live)
    assert len({p.t_update for p in live}) == len(live)  # no replay came through
    assert put_by_rogue > 0 and refused_live >= put_by_rogue * 0.9
    assert [p for p in wrong if p.x != 9.0] == [] and after - before >= 1


FORGER = "from rfidloc.reliability.query_flood import main; main()"
"""A process sending pose queries without pause, each naming another source
(:mod:`rfidloc.reliability.query_flood`: argv endpoint, seconds, ids)."""
FORGED_IDS = 1500


def _forged_flood_phase(
    svc: Service,
    zid: str,
    flood_s: float,
    tries: int,
    keyed: bool,
    ids: int = FORGED_IDS,
    after_first_pass: bool = True,
) -> dict[str, Any]:
    """``tries`` rounds of latest() while a :data:`FORGER` floods: from a client that asked
    before the flood (``known``), one given the bus key (``keyed``, if ``keyed``) and a new
    client each try (``new``); how many got the box pose, and what the service dropped.
    The rounds start once the flood has named each of its sources once (the service refused
    at least :data:`FORGED_IDS` of its queries: before that every forged source is as new as
    a new client's) and are spread over the rest of the flood; ``first_pass_s``: how long
    that took. ``after_first_pass`` False: the rounds start at once, spread over the whole
    flood (with ``ids`` more than the flood sends, every query names a never-seen source:
    the whole flood is a first pass)."""
    got: dict[str, list[int]] = {"known": [], "keyed": [], "new": []}
    took: dict[str, list[float]] = {k: [] for k in got}

    def ask(name: str, zp: ZenohPoses, **kw: Any) -> None:
        t0 = time.monotonic()
        poses = zp.latest("lab", timeout_s=2.0, **kw)
        took[name].append(time.monotonic() - t0)
        got[name].append(sum(1 for p in poses if p.entity_id == "box" and p.x != 9.0))

    with (
        httpx.Client(base_url=svc.url, headers=READ, timeout=60) as http,
        ZenohPoses(connect=[svc.zenoh_endpoint]) as known,
        ZenohPoses(connect=[svc.zenoh_endpoint], bus_key=BUS_KEY) as key_holder,
    ):
        assert known.latest("lab", trusted=[zid])  # known to the service before the flood
        if keyed:
            assert key_holder.latest("lab")
        before = http.get("/metrics").text
        with _child(FORGER, svc.zenoh_endpoint, repr(flood_s), str(ids)) as proc:
            t0 = time.monotonic()
            while (
                after_first_pass
                and time.monotonic() - t0 < flood_s / 2
                and _query_drops(before, http.get("/metrics").text, "rate_limited") < ids
            ):
                time.sleep(0.05)
            first_pass_s = time.monotonic() - t0
            gap = max(0.0, flood_s - first_pass_s - 2.0) / tries
            for i in range(tries):
                if after_first_pass:
                    time.sleep(gap)
                else:  # at fixed times over the flood, however long each try took
                    time.sleep(max(0.0, t0 + 0.5 + i * (flood_s - 2.5) / tries - time.monotonic()))
                ask("known", known, trusted=[zid])
                if keyed:
                    ask("keyed", key_holder)
                with ZenohPoses(connect=[svc.zenoh_endpoint]) as new:
                    ask("new", new, trusted=[zid])
            assert proc.stdout is not None
            out = proc.communicate(timeout=flood_s + 60)[0].split()
        after = http.get("/metrics").text

    return {
        "queries_sent": int(out[0]),
        "queries_answered": int(out[1]),
        "first_pass_s": round(first_pass_s, 2),
        "got_box": {k: sum(1 for v in got[k] if v) for k in got if got[k]},
        "latest_s_median": {k: round(statistics.median(v), 3) for k, v in took.items() if v},
        "rate_limited": _query_drops(before, after, "rate_limited"),
        "queue_full": _query_drops(before, after, "queue_full"),
    }


@pytest.mark.slow
def test_a_forged_source_flood_leaves_known_and_keyed_clients_answered(tmp_path: Path) -> None:
    """A process floods pose queries naming another source each time (1,500 ids in turn).
    New claimed sources are admitted at 2 a second, the rest share one lane and its rate,
    so the flood gets about one source's rate however it labels its queries; a client known
    before the flood and a client with the bus key get the pose in every try. Once the
    flood has named each of its sources (refused, so heard), the admissions it may take
    leave QUERY_NEW_SOURCES_RESERVE to first contacts: a client new to the service during
    the flood is admitted to a lane of its own at least once (how often: measured)."""
    tries = 5
    with _service(tmp_path, {"RFIDLOC_BUS_KEY": BUS_KEY}) as (svc, zid):
        out = _forged_flood_phase(svc, zid, FLOOD_S, tries, keyed=True)
    print(json.dumps({"forged_source_flood": out}))
    assert out["got_box"]["known"] == tries
    assert out["got_box"]["keyed"] == tries
    assert out["got_box"]["new"] >= 1  # the admissions kept for first contacts
    assert out["rate_limited"] > 0.5 * out["queries_sent"]
    # the shared lane's rate and burst, the admissions (8 + 2 a second) and the queries of
    # the sources admitted (each forged id comes back every FORGED_IDS queries)
    admitted = 8 + 2 * (FLOOD_S + 5)
    reuse = out["queries_sent"] / FORGED_IDS + 1
    assert out["queries_answered"] <= 40 + 20 * (FLOOD_S + 5) + admitted * reuse


@pytest.mark.long
def test_a_never_seen_source_flood_side_by_side(tmp_path: Path) -> None:
    """A flood naming a never-seen source in every query (20,000 ids, more than it sends in
    15 s: its whole run is a first pass), 10 tries of each client spread over it from its
    start; this build without a key, and, when ``RFIDLOC_BASELINE_SERVICE`` names another
    build's ``service`` directory, that build; figures for docs/reliability.md."""
    runs: dict[str, dict[str, str]] = {"this": {}}
    if baseline := os.environ.get("RFIDLOC_BASELINE_SERVICE"):
        runs["baseline"] = {"PYTHONPATH": baseline}
    results = {}
    for name, env in runs.items():
        (tmp_path / name).mkdir()
        with _service(tmp_path / name, env) as (svc, zid):
            results[name] = _forged_flood_phase(
                svc, zid, 15.0, tries=10, keyed=False, ids=20000, after_first_pass=False
            )
        print(json.dumps({"never_seen_source_flood": {name: results[name]}}), flush=True)
    assert results["this"]["got_box"]["new"] == 10  # a connected session needs no token
    assert results["this"]["queries_sent"] < 20000  # no forged id came back


@pytest.mark.long
@pytest.mark.parametrize("crates", [0, 300])
def test_a_forged_source_flood_side_by_side(tmp_path: Path, crates: int) -> None:
    """The forged-source flood (15 s, 10 tries) against this build, with and without the bus
    key, and, when ``RFIDLOC_BASELINE_SERVICE`` names another build's ``service`` directory
    (a checkout of it), against that build too (no key: it has none); on the lab site and on
    the lab site with 300 more objects; figures for docs/reliability.md."""
    runs: dict[str, tuple[dict[str, str], bool]] = {
        "bus_key": ({"RFIDLOC_BUS_KEY": BUS_KEY}, True),
        "no_key": ({}, False),
    }
    if baseline := os.environ.get("RFIDLOC_BASELINE_SERVICE"):
        runs["baseline"] = ({"PYTHONPATH": baseline}, False)
    results = {}
    for name, (env, keyed) in runs.items():
        (tmp_path / name).mkdir()
        with _service(tmp_path / name, env, crates) as (svc, zid):
            results[name] = _forged_flood_phase(svc, zid, 15.0, tries=10, keyed=keyed)
        out = {"crates": crates, name: results[name]}
        print(json.dumps({"forged_source_flood_side_by_side": out}), flush=True)
    assert results["bus_key"]["got_box"]["keyed"] == 10
    if not crates:  # 301 poses a query: the known client waits behind every busy lane
        assert results["no_key"]["got_box"]["known"] == 10
