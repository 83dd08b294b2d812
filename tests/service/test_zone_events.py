"""Zone and entity events over the real service: ``rfidloc serve`` (uvicorn, SQLite) fed by a
Zenoh peer on loopback with the noiseless RSSI of crates driven across zone borders, moved
and jammed (the map matcher's estimate depends on the last round only, so each position
gives the same pose every time). Events are read back over REST (JSON and CSV), Zenoh
(``rfid/v1/{site}/events/**``) and the WebSocket; counts are exact.
"""

from __future__ import annotations

import asyncio
import csv
import io
import itertools
import json
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import websockets
import zenoh
from service_support import READ, READ_TOKEN, Server, metric

from rfidloc import wire
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.sites import load_site
from rfidloc.zenoh_config import session_config
from rfidloc_client import RfidlocClient

sys.path.insert(0, str(Path(__file__).parents[1] / "clients"))
from support import object_rssi

SITE_FILE = Path(__file__).parent / "data" / "zone-yard.yaml"
SITE = load_site(SITE_FILE)
PERIOD_S = 0.05
SEQ = itertools.count(int(time.time() * 1000))
OUT, IN = 1.64, 2.9
"""x of the crates outside (where the matcher converges) and well inside the zones (border
x = 2.2 m)."""
FLICKER = (2.19, 2.21)
"""Either side of the border: the inside probability stays between p_out and p_in."""


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    tmp = tmp_path_factory.mktemp("zones")
    srv = Server(db=tmp / "db.sqlite3", log=tmp / "server.log", sites=[SITE_FILE])
    try:
        srv.start()
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def bus(server: Server) -> Iterator[zenoh.Session]:
    conf = session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[server.zenoh_endpoint])
    session = zenoh.open(conf)
    try:
        wait_for(lambda: list(session.info.peers_zid()), 10.0, what="a Zenoh peer")
        yield session
    finally:
        session.close()


@pytest.fixture(scope="module")
def http(server: Server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, headers=READ, timeout=10) as client:
        yield client


def drive(
    bus: zenoh.Session, crate: str, path: list[tuple[float, float]], jam: bool = False
) -> None:
    """One read round per position of ``crate`` (x, y in the world), ``PERIOD_S`` apart;
    ``jam``: RSSIs no pose explains."""
    obj = SITE.object(crate)
    assert obj is not None
    reader = obj.observed_by.reader
    for x, y in path:
        if jam:
            rssi = {t.epc: v for t, v in zip(obj.tags, (-30.0, -95.0, -30.0), strict=True)}
        else:
            rssi = object_rssi(SITE, crate, (x, y, 0.0))
        rnd = wire.ReadRound(
            reader_id=reader,
            seq=next(SEQ),
            t=time.time(),
            antenna=1,
            reads=[wire.TagRead(epc=e, rssi_dbm=v) for e, v in rssi.items()],
        )
        bus.put(wire.reads_key(SITE.name, reader), wire.encode(rnd))
        time.sleep(PERIOD_S)


def hold(x: float, y: float, n: int = 12) -> list[tuple[float, float]]:
    return [(x, y)] * n


def flicker(y: float, n: int = 24) -> list[tuple[float, float]]:
    return [(FLICKER[i % 2], y) for i in range(n)]


def events_of(http: httpx.Client, entity: str) -> list[dict]:  # type: ignore[type-arg]
    r = http.get(f"/api/v1/sites/{SITE.name}/events", params={"entity": entity})
    r.raise_for_status()
    return r.json()  # type: ignore[no-any-return]


def settled(http: httpx.Client, entity: str, last: str, n_last: int = 1) -> list[dict]:  # type: ignore[type-arg]
    """The entity's events once ``n_last`` of type ``last`` are in, and one more second
    brought no other."""
    wait_for(
        lambda: sum(e["type"] == last for e in events_of(http, entity)) >= n_last,
        20.0,
        what=f"{n_last} {last} event(s) of {entity}",
    )
    time.sleep(1.0)
    return events_of(http, entity)


def counts(events: list[dict]) -> Counter[tuple[str, str | None]]:  # type: ignore[type-arg]
    return Counter((e["type"], e["zone"]) for e in events)


class EventTap:
    """Every event message on ``rfid/v1/{site}/events/**``: (key, decoded doc)."""

    def __init__(self, bus: zenoh.Session) -> None:
        self.got: list[tuple[str, dict]] = []  # type: ignore[type-arg]
        self._lock = threading.Lock()
        self._sub = bus.declare_subscriber(f"{wire.PREFIX}/{SITE.name}/events/**", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.got.append((str(sample.key_expr), json.loads(sample.payload.to_bytes())))

    def of(self, entity: str) -> list[tuple[str, dict]]:  # type: ignore[type-arg]
        with self._lock:
            return [(k, d) for k, d in self.got if d["entity"] == entity]

    def close(self) -> None:
        self._sub.undeclare()


class WsEvents:
    """A WebSocket client in a thread: the events it is sent. ``query`` opens it; a
    ``subscribe`` message (``subscribe``) is sent once the first snapshot arrived."""

    def __init__(self, server: Server, query: str, subscribe: dict | None = None) -> None:  # type: ignore[type-arg]
        self.events: list[dict] = []  # type: ignore[type-arg]
        self.snapshots = 0
        self._stop = threading.Event()
        self._ready = threading.Event()
        url = server.url.replace("http", "ws") + f"/api/v1/ws?token={READ_TOKEN}&{query}"

        async def listen() -> None:
            async with websockets.connect(url) as ws:
                while not self._stop.is_set():
                    try:
                        msg = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
                    except TimeoutError:
                        continue
                    if msg["type"] == "snapshot":
                        self.snapshots += 1
                        if subscribe is not None and self.snapshots == 1:
                            await ws.send(json.dumps({"type": "subscribe", **subscribe}))
                        else:
                            self._ready.set()
                    if msg["type"] == "events":
                        self.events.extend(msg["events"])

        self._thread = threading.Thread(target=lambda: asyncio.run(listen()), daemon=True)
        self._thread.start()
        assert self._ready.wait(10.0), "no snapshot on the WebSocket"

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


def test_an_entity_driven_across_a_border_with_flicker_enters_and_exits_once(
    server: Server, bus: zenoh.Session, http: httpx.Client
) -> None:
    tap = EventTap(bus)
    ws = WsEvents(server, f"site={SITE.name}&entities=crate-a&events=1")
    try:
        y = 0.0
        path = hold(OUT, y) + hold(IN, y) + flicker(y) + hold(IN, y) + flicker(y)
        path += hold(OUT, y) + flicker(y) + hold(OUT, y)
        drive(bus, "crate-a", path)
        events = settled(http, "crate-a", "exited")
        assert counts(events) == {
            ("appeared", None): 1,
            ("entered", "bay"): 1,
            ("exited", "bay"): 1,
        }
        zoned = [e for e in events if e["zone"] is not None]
        assert [e["type"] for e in zoned] == ["entered", "exited"]  # (appeared: when converged)
        entered, exited = zoned
        assert entered["probability"] >= 0.7 and entered["kind"] == "object"
        assert entered["pose"]["entity_id"] == "crate-a" and entered["pose"]["x"] > 2.2
        assert exited["probability"] < 0.3 and exited["duration_s"] > 0
        assert exited["t"] > entered["t"]
        assert len({e["id"] for e in events}) == 3

        # the same events on Zenoh, each under events/{zone or _}/{entity}
        wait_for(lambda: len(tap.of("crate-a")) >= 3, 10.0, what="the events on Zenoh")
        base = f"{wire.PREFIX}/{SITE.name}/events"
        keys = {d["id"]: k for k, d in tap.of("crate-a")}
        assert keys == {
            e["id"]: f"{base}/{e['zone'] or '_'}/crate-a" for e in events
        }  # the published order is the stored one
        assert [d["id"] for _, d in tap.of("crate-a")] == [e["id"] for e in events]
        # and on the WebSocket that asked for them
        wait_for(lambda: len(ws.events) >= 3, 10.0, what="the events on the WebSocket")
        assert [e["id"] for e in ws.events] == [e["id"] for e in events]

        # time range and CSV
        t_enter = entered["t"]
        r = http.get(
            f"/api/v1/sites/{SITE.name}/events",
            params={"entity": "crate-a", "start": t_enter, "end": t_enter},
        )
        assert [e["id"] for e in r.json()] == [entered["id"]]
        r = http.get(
            f"/api/v1/sites/{SITE.name}/events",
            params={"entity": "crate-a"},
            headers={"Accept": "text/csv"},
        )
        assert r.headers["content-type"].startswith("text/csv")
        rows = list(csv.DictReader(io.StringIO(r.text)))
        assert [(row["id"], row["type"], row["zone"]) for row in rows] == [
            (e["id"], e["type"], e["zone"] or "") for e in events
        ]
        row = next(row for row in rows if row["id"] == entered["id"])
        assert float(row["probability"]) == pytest.approx(entered["probability"])
        assert float(row["x"]) == pytest.approx(entered["pose"]["x"])
        assert metric(http, "rfidloc_events_total", site=SITE.name, type="entered") >= 1
    finally:
        ws.close()
        tap.close()


def test_dwell_once_per_stay_and_a_short_excursion_is_no_exit(
    server: Server, bus: zenoh.Session, http: httpx.Client
) -> None:
    y = 10.0
    # a client that asks for events by a subscribe message, of the dock only
    ws = WsEvents(server, "", {"site": SITE.name, "events": True, "zones": ["dock"]})
    # inside 1.2 s (dwell 1 s), out for 3 rounds (0.15 s < the 0.6 s exit delay), in again
    path = hold(OUT, y) + hold(IN, y, 24) + hold(OUT, y, 3) + hold(IN, y, 24)
    path += hold(OUT, y, 24)  # out 1.2 s: exited
    try:
        drive(bus, "crate-b", path)
        events = settled(http, "crate-b", "exited")
        wait_for(lambda: len(ws.events) >= 3, 10.0, what="the dock's events on the WebSocket")
        time.sleep(0.5)
    finally:
        ws.close()
    docked = [e for e in events if e["zone"] == "dock"]
    assert [e["id"] for e in ws.events] == [e["id"] for e in docked]
    # the Python client and the CLI give the same events
    with RfidlocClient(server.url, READ_TOKEN) as api:
        typed = api.events(SITE.name, entity="crate-b", zone="dock", types=["dwell", "exited"])
        assert [e.id for e in typed] == [e["id"] for e in docked if e["type"] != "entered"]
        assert [f.id for f in api.zones(SITE.name).features] == ["bay", "dock"]
    cli = [sys.executable, "-m", "rfidloc.cli", "events", "--site", SITE.name]
    cli += ["--entity", "crate-b", "--url", server.url, "--token", READ_TOKEN]
    for fmt in ("json", "csv"):
        out = subprocess.run([*cli, "--format", fmt], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        lines = out.stdout.splitlines()
        ids = (
            [json.loads(line)["id"] for line in lines]
            if fmt == "json"
            else [row["id"] for row in csv.DictReader(lines)]
        )
        assert ids == [e["id"] for e in events], fmt
    assert counts(events) == {
        ("appeared", None): 1,
        ("entered", "dock"): 1,
        ("dwell", "dock"): 1,
        ("exited", "dock"): 1,
    }
    dwell = next(e for e in events if e["type"] == "dwell")
    assert dwell["duration_s"] >= 1.0 and dwell["zone_kind"] == "dock_door"
    zones = http.get(f"/api/v1/sites/{SITE.name}/zones").json()
    assert zones["type"] == "FeatureCollection" and zones["crs"] == "local"
    by_id = {f["id"]: f for f in zones["features"]}
    assert by_id["dock"]["geometry"]["type"] == "MultiPolygon"
    assert "crate-b" not in by_id["dock"]["properties"]["occupants"]


def test_a_static_crate_moved_then_jammed_is_moved_once_lost_once_and_appears_again(
    bus: zenoh.Session, http: httpx.Client
) -> None:
    y = 20.0
    drive(bus, "crate-c", hold(1.0, y, 20))
    drive(bus, "crate-c", hold(2.8, y, 20))  # 1.8 m: beyond both poses' uncertainty
    events = settled(http, "crate-c", "moved")
    assert counts(events) == {("appeared", None): 1, ("moved", None): 1}
    moved = events[-1]
    assert moved["distance_m"] == pytest.approx(1.8, abs=0.3)
    assert moved["probability"] > 0.999
    drive(bus, "crate-c", hold(2.8, y, 6), jam=True)  # 3 invalid rounds: lost
    drive(bus, "crate-c", hold(1.0, y, 12))  # back where it converged: appeared, not moved
    events = settled(http, "crate-c", "appeared", 2)
    assert [e["type"] for e in events] == ["appeared", "moved", "lost", "appeared"]


def test_events_and_zones_refuse_what_they_do_not_know(http: httpx.Client) -> None:
    r = http.get(f"/api/v1/sites/{SITE.name}/events", params={"type": "entered,teleported"})
    assert r.status_code == 422 and "teleported" in r.json()["detail"]
    assert "entered, exited, dwell, moved, appeared, lost" in r.json()["detail"]
    r = http.get(f"/api/v1/sites/{SITE.name}/events", params={"start": "yesterday"})
    assert r.status_code == 422 and "start" in r.json()["detail"]
    assert http.get("/api/v1/sites/nowhere/zones").status_code == 404
    assert http.get("/api/v1/sites/nowhere/events").status_code == 404
    empty = http.get(f"/api/v1/sites/{SITE.name}/events", params={"entity": "nobody"})
    assert empty.status_code == 200 and empty.json() == []


@pytest.mark.long  # about 45 s, kernels compiled cold; quick form: test_kernels_map_match
def test_a_cold_start_sheds_no_round_and_misses_no_exit(tmp_path: Path) -> None:
    """On an empty numba cache (a fresh install) the map matcher's kernels compile at site
    load, before the service is ready, not in the first estimate: no round waits behind the
    compile until it is shed, so a crate driven into the bay and out has its exact events."""
    srv = Server(
        db=tmp_path / "db.sqlite3",
        log=tmp_path / "server.log",
        sites=[SITE_FILE],
        env={"NUMBA_CACHE_DIR": str(tmp_path / "numba")},
    )
    try:
        srv.start()
        conf = session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[srv.zenoh_endpoint])
        session = zenoh.open(conf)
        try:
            wait_for(lambda: list(session.info.peers_zid()), 10.0, what="a Zenoh peer")
            with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:
                drive(session, "crate-a", hold(OUT, 0.0) + hold(IN, 0.0) + hold(OUT, 0.0))
                events = settled(http, "crate-a", "exited")
                assert counts(events) == {
                    ("appeared", None): 1,
                    ("entered", "bay"): 1,
                    ("exited", "bay"): 1,
                }
                assert metric(http, "rfidloc_dropped_total") == 0
        finally:
            session.close()
    finally:
        srv.stop()
