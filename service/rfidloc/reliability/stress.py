"""What hostile clients and a long history cost a real service, measured from outside.

``python -m rfidloc.reliability.stress bodies|ws-idle|ws-subscribe|history|startup [--json OUT]``

Each run starts one ``rfidloc serve`` (tokens on, loopback, the ``warehouse-demo`` site, no
emulators) and probes ``GET /api/v1/health`` every 50 ms, first for ``--idle`` seconds alone,
then for ``--duration`` seconds while the clients below run; it prints the probe latencies
(median, p99, max, both phases) and what the clients got. ``--service-path DIR`` runs the
service from another source tree (``DIR/service`` first on its ``PYTHONPATH``), so the same
clients measure an older commit side by side.

- ``bodies``: ``--clients`` threads PUT a 1 MiB site document without a token, in a loop.
- ``ws-idle``: ``--clients`` WebSocket clients connect (read token) and never read.
- ``ws-subscribe``: ``--clients`` WebSocket clients send ``subscribe`` messages as fast as
  they can (each answered by a snapshot).
- ``history``: ``--clients`` threads GET ``--rows`` poses of one entity's history, in a
  loop, from a history of ``--rows`` rows written once the service runs.
- ``latest``: no service; for each of ``--rows`` (comma-separated) a history of that many
  rows over the site's robots and objects, and the seconds of reading every entity's newest
  pose with ``Store.latest_poses`` and with the correlated subquery it replaced
  (``--old-up-to``: only for histories up to that size; it grows with their square).
- ``startup``: no clients; a history of ``--rows`` rows over the site's robots and objects
  is written first, then the seconds from starting the process to ``/ready``, and of one
  ``PUT`` of the unchanged site, are measured.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import os
import statistics
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from rfidloc.reliability.procs import READ, READ_TOKEN, WRITE, Service, rss_kib
from rfidloc.scenarios.schema import load_scenario
from rfidloc.sites import dump_site

SITE = "warehouse"
"""The site of the ``warehouse-demo`` scenario."""
HEALTH_PERIOD_S = 0.05
HEALTH_TIMEOUT_S = 30.0


def _summary(latencies: list[float]) -> dict[str, float]:
    """Median, p99 and max in milliseconds."""
    ordered = sorted(latencies)
    p99 = ordered[min(len(ordered) - 1, round(0.99 * (len(ordered) - 1)))]
    return {
        "n": len(ordered),
        "median_ms": round(1000 * statistics.median(ordered), 2),
        "p99_ms": round(1000 * p99, 2),
        "max_ms": round(1000 * ordered[-1], 2),
    }


def probe_health(url: str, seconds: float) -> list[float]:
    """Latencies of ``GET /health`` every 50 ms for ``seconds`` (a timeout counts as 30 s)."""
    out = []
    end = time.monotonic() + seconds
    with httpx.Client(timeout=HEALTH_TIMEOUT_S) as client:
        while time.monotonic() < end:
            start = time.perf_counter()
            try:
                client.get(f"{url}/api/v1/health")
                out.append(time.perf_counter() - start)
            except httpx.HTTPError:
                out.append(HEALTH_TIMEOUT_S)
            time.sleep(max(0.0, HEALTH_PERIOD_S - (time.perf_counter() - start)))
    return out


Counter = Callable[[str, int], None]
"""``count(key, n)``: add ``n`` to what the clients report under ``key`` (thread-safe)."""


def _threads(n: int, work: Callable[[threading.Event, Counter], None]) -> Callable[[], Any]:
    """Start ``n`` threads running ``work(stop, count)``; the returned call stops them and
    gives the counts (kept as they happen, so a client stuck in a request loses none)."""
    stop = threading.Event()
    lock = threading.Lock()
    counts: dict[str, int] = {}

    def count(key: str, k: int = 1) -> None:
        with lock:
            counts[key] = counts.get(key, 0) + k

    threads = [threading.Thread(target=work, args=(stop, count), daemon=True) for _ in range(n)]
    for th in threads:
        th.start()

    def finish() -> dict[str, int]:
        stop.set()
        deadline = time.monotonic() + 60
        for th in threads:
            th.join(timeout=max(0.0, deadline - time.monotonic()))
        with lock:
            return counts | {"clients_still_busy": sum(th.is_alive() for th in threads)}

    return finish


def big_site_document(n_bytes: int) -> bytes:
    """A site document of about ``n_bytes`` bytes: many readers, valid field by field."""
    readers: list[dict[str, Any]] = []
    size = 0
    while size < n_bytes - 200:
        reader = {"id": f"r{len(readers)}", "antennas": [{"port": 1, "pose": {"x": 1.5}}]}
        readers.append(reader)
        size += len(json.dumps(reader, separators=(",", ":"))) + 1
    doc = {"v": 1, "name": SITE, "readers": readers}
    return json.dumps(doc, separators=(",", ":")).encode()


def flood_bodies(url: str, clients: int) -> Callable[[], Any]:
    body = big_site_document(1024 * 1024 - 1024)

    def work(stop: threading.Event, count: Counter) -> None:
        with httpx.Client(timeout=60) as client:
            while not stop.is_set():
                try:
                    r = client.put(
                        f"{url}/api/v1/sites/{SITE}",
                        content=body,
                        headers={"Content-Type": "application/json"},
                    )
                    count(str(r.status_code), 1)
                except httpx.HTTPError as exc:
                    count(type(exc).__name__, 1)

    return _threads(clients, work)


def flood_history(url: str, clients: int, entity: str, rows: int) -> Callable[[], Any]:
    path = f"{url}/api/v1/sites/{SITE}/entities/{entity}/history"

    def work(stop: threading.Event, count: Counter) -> None:
        with httpx.Client(timeout=120, headers=READ) as client:
            while not stop.is_set():
                try:
                    r = client.get(path, params={"limit": rows})
                except httpx.HTTPError as exc:
                    count(type(exc).__name__, 1)
                    continue
                count(str(r.status_code), 1)
                count("bytes", len(r.content))
                count("poses", len(r.json()) if r.status_code == 200 else 0)

    return _threads(clients, work)


def flood_websockets(url: str, clients: int, subscribe: bool) -> Callable[[], Any]:
    """``clients`` WebSocket clients on one event loop in a thread: idle (connected, never
    reading) or sending ``subscribe`` messages without pause."""
    import websockets

    ws_url = url.replace("http", "ws", 1) + f"/api/v1/ws?token={READ_TOKEN}"
    stop = threading.Event()
    counts = {"connected": 0, "refused": 0, "closed": 0, "sent": 0}

    async def one() -> None:
        try:
            ws = await websockets.connect(ws_url, max_queue=1, open_timeout=30)
        except Exception:
            counts["refused"] += 1
            return
        counts["connected"] += 1
        try:
            msg = json.dumps({"type": "subscribe", "site": SITE})
            while not stop.is_set():
                if subscribe:
                    await ws.send(msg)
                    counts["sent"] += 1
                else:
                    await asyncio.sleep(0.2)
        except websockets.ConnectionClosed:
            counts["closed"] += 1
        finally:
            ws.transport.abort()

    async def main() -> None:
        await asyncio.gather(*(one() for _ in range(clients)))

    thread = threading.Thread(target=lambda: asyncio.run(main()), daemon=True)
    thread.start()

    def finish() -> dict[str, int]:
        stop.set()
        thread.join(timeout=60)
        return counts

    return finish


def _flood(
    kind: str, url: str, clients: int, rows: int, started: Any, stop: Any, results: Any
) -> None:
    """The clients of ``kind`` (``started`` set once they run) until ``stop`` is set; their
    counts go to ``results``."""
    if kind == "bodies":
        finish = flood_bodies(url, clients)
    elif kind == "history":
        finish = flood_history(url, clients, "pallet-a", rows)
    else:
        finish = flood_websockets(url, clients, kind == "ws-subscribe")
    started.set()
    stop.wait()
    results.put(finish())


def write_history(db: Path, entities: list[str], rows: int) -> None:
    """``rows`` stored poses of ``entities`` in turn (site ``warehouse``), 0.1 s apart,
    ending now."""
    from rfidloc.service.storage import Store

    now = time.time()
    pose = {
        "v": 1,
        "site": SITE,
        "kind": "object",
        "frame": "world",
        "x": 1.0,
        "y": 2.0,
        "theta": 0.5,
        "cov": [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]],
        "estimator": "map_match",
        "variant": "faithful",
        "status": "converged",
        "quality": {},
    }
    store = Store(db)
    try:
        for start in range(0, rows, 10_000):
            batch = []
            for i in range(start, min(rows, start + 10_000)):
                t = now - 0.1 * (rows - i)
                entity = entities[i % len(entities)]
                batch.append(pose | {"entity_id": entity, "t": t, "t_update": t, "source_seq": i})
            store.append_poses(batch)
    finally:
        store.close()


def run(kind: str, args: argparse.Namespace) -> dict[str, Any]:
    """One measured run of ``kind`` (see the module docstring)."""
    with tempfile.TemporaryDirectory(prefix="rfidloc-stress-") as tmp_dir:
        tmp = Path(tmp_dir)
        site = tmp / "warehouse.yaml"
        site.write_text(dump_site(load_scenario("warehouse-demo").site), encoding="utf-8")
        env: dict[str, str] = {"RFIDLOC_ZENOH_ENABLED": "false"}
        if args.service_path:
            src = Path(args.service_path).resolve()
            env["PYTHONPATH"] = os.pathsep.join([str(src / "service"), str(src / "clients")])
        for item in args.env:
            key, _, value = item.partition("=")
            env[key] = value
        if kind == "startup":
            doc = load_scenario("warehouse-demo").site
            write_history(tmp / "db.sqlite3", [e for _, e in doc.estimator_entities()], args.rows)
        svc = Service(db=tmp / "db.sqlite3", log=tmp / "service.log", sites=[site], env=env)
        if kind == "startup":
            return _startup(svc, args.rows, args.service_path)
        try:
            svc.start(timeout=120)
            assert svc.proc is not None
            if kind == "history":  # once running: an older tree's start-up would read it all
                write_history(tmp / "db.sqlite3", ["pallet-a"], args.rows)
            idle = probe_health(svc.url, args.idle)
            rss_before = rss_kib(svc.proc.pid)
            ctx = multiprocessing.get_context("spawn")
            started, stop, results = ctx.Event(), ctx.Event(), ctx.Queue()
            clients_proc = ctx.Process(
                target=_flood,
                args=(kind, svc.url, args.clients, args.rows, started, stop, results),
            )
            clients_proc.start()  # its own process: the probe shares no GIL with the clients
            try:
                if not started.wait(120):
                    raise RuntimeError("the clients' process did not start")
                time.sleep(args.settle)
                loaded = probe_health(svc.url, args.duration)
                rss_during = rss_kib(svc.proc.pid)
            finally:
                stop.set()
                clients = results.get(timeout=120)
                clients_proc.join(timeout=60)
            metrics = httpx.get(f"{svc.url}/metrics", timeout=HEALTH_TIMEOUT_S * 4).text
        finally:
            svc.stop()
    refused = [ln for ln in metrics.splitlines() if ln.startswith("rfidloc_requests_refused_total")]
    return {
        "kind": kind,
        "clients": args.clients,
        "service_path": args.service_path or "this tree",
        "health_idle": _summary(idle),
        "health_loaded": _summary(loaded),
        "median_ratio": round(statistics.median(loaded) / statistics.median(idle), 2),
        "rss_mib_before": round(rss_before / 1024, 1),
        "rss_mib_during": round(rss_during / 1024, 1),
        "client_counts": clients,
        "refused": refused,
    }


CORRELATED_LATEST = (
    "SELECT doc FROM poses p WHERE site = ? AND rowid = (SELECT MAX(rowid) FROM poses "
    "q WHERE q.site = p.site AND q.entity_id = p.entity_id)"
)
"""How the newest pose of every entity was read before ``latest_poses`` (for the figures)."""


def latest_timings(rows_list: list[int], old_up_to: int) -> list[dict[str, Any]]:
    """Seconds of ``Store.latest_poses`` and of :data:`CORRELATED_LATEST` per history size."""
    import sqlite3

    from rfidloc.service.storage import Store

    entities = [e for _, e in load_scenario("warehouse-demo").site.estimator_entities()]
    out = []
    for rows in rows_list:
        with tempfile.TemporaryDirectory(prefix="rfidloc-latest-") as tmp_dir:
            db = Path(tmp_dir) / "db.sqlite3"
            write_history(db, entities, rows)
            store = Store(db)
            start = time.perf_counter()
            n = len(store.latest_poses(SITE))
            new_s = time.perf_counter() - start
            store.close()
            old_s = None
            if rows <= old_up_to:
                raw = sqlite3.connect(db)
                start = time.perf_counter()
                assert len(raw.execute(CORRELATED_LATEST, (SITE,)).fetchall()) == n
                old_s = round(time.perf_counter() - start, 3)
                raw.close()
        out.append({"rows": rows, "entities": n, "latest_poses_s": round(new_s, 5), "old_s": old_s})
        print(json.dumps(out[-1]), flush=True)
    return out


def _startup(svc: Service, rows: int, service_path: str | None) -> dict[str, Any]:
    """Seconds to ``/ready`` and of one unchanged site ``PUT`` with ``rows`` of history."""
    try:
        start = time.monotonic()
        svc.start(timeout=3600)
        ready_s = time.monotonic() - start
        with svc.client() as http:
            doc = http.get(f"/api/v1/sites/{SITE}").json()
            start = time.monotonic()
            put = http.put(f"/api/v1/sites/{SITE}", json=doc, headers=WRITE, timeout=3600)
            put_s = time.monotonic() - start
    finally:
        svc.stop()
    return {
        "kind": "startup",
        "rows": rows,
        "service_path": service_path or "this tree",
        "ready_s": round(ready_s, 2),
        "put_status": put.status_code,
        "put_s": round(put_s, 3),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    kinds = ["bodies", "ws-idle", "ws-subscribe", "history", "startup", "latest"]
    ap.add_argument("kind", choices=kinds)
    ap.add_argument("--clients", type=int, default=16)
    ap.add_argument("--duration", type=float, default=10.0, help="probe seconds under load")
    ap.add_argument("--idle", type=float, default=3.0, help="probe seconds before the load")
    ap.add_argument("--settle", type=float, default=2.0, help="seconds between load and probe")
    ap.add_argument("--rows", default="100000", help="history rows (latest: a list)")
    ap.add_argument("--service-path", default=None, help="run the service from this tree")
    ap.add_argument("--env", action="append", default=[], help="KEY=VALUE for the service")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--old-up-to", type=int, default=40_000, help="latest: old query up to")
    args = ap.parse_args(argv)
    if args.kind != "latest":
        args.rows = int(args.rows)
    if args.kind == "latest":
        sizes = [int(v) for v in str(args.rows).split(",")]
        report: Any = latest_timings(sizes, args.old_up_to)
    else:
        report = run(args.kind, args)
    text = json.dumps(report, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
