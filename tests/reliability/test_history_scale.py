"""A long pose history against a real ``rfidloc serve``: start-up, site replacement and
history requests stay cheap however many rows are stored.

The newest pose of every entity comes from the ``latest_poses`` table (O(entities)); it
came from a correlated subquery over the history, whose cost grew with the square of the
history (71,093 rows: 245 s before the service answered HTTP).
"""

from __future__ import annotations

import json
import sqlite3
import statistics
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import site_copy

from rfidloc.reliability.procs import WRITE, Service
from rfidloc.service.storage import Store

ENTITIES = ("r1", "box", "r1/tags/E2001234")
BIG = 1_000_000
SMALL = 1_000
FULL_ROWS = 50_000


def _pose(entity: str, t: float, seq: int) -> dict[str, object]:
    return {
        "v": 1,
        "site": "lab",
        "entity_id": entity,
        "kind": "object" if entity == "box" else "tag" if "/tags/" in entity else "robot",
        "frame": "robot/r1" if "/tags/" in entity else "world",
        "t": t,
        "t_update": t,
        "x": 0.5,
        "y": 0.5,
        "theta": 0.0,
        "cov": [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]],
        "estimator": "map_match"
        if entity == "box"
        else "uhf_tag_pf"
        if "/" in entity
        else "hf_mcl",
        "variant": "faithful",
        "status": "converged",
        "quality": {},
        "source_seq": seq,
    }


def write_history(db: Path, rows: int) -> None:
    """``rows`` poses of the lab entities in turn, ending now: all but the last
    ``FULL_ROWS`` as short documents inserted in bulk (the size of the file is not the point),
    the last ones through ``Store.append_poses``, as the service writes them."""
    Store(db).close()  # the schema, at this version
    now, bulk = time.time(), max(0, rows - FULL_ROWS)
    with sqlite3.connect(db) as raw:
        raw.execute("PRAGMA synchronous=OFF")
        raw.executemany(
            "INSERT INTO poses (site, entity_id, t_update, t, doc) VALUES ('lab', ?, ?, ?, '{}')",
            (
                (ENTITIES[i % 3], now - 0.01 * (rows - i), now - 0.01 * (rows - i))
                for i in range(bulk)
            ),
        )
    store = Store(db)
    try:
        store.append_poses(
            [_pose(ENTITIES[i % 3], now - 0.01 * (rows - i), i) for i in range(bulk, rows)]
        )
    finally:
        store.close()


def _timed_start(db: Path, tmp: Path, tag: str) -> tuple[Service, float]:
    svc = Service(db=db, log=tmp / f"{tag}.log", sites=[site_copy(tmp, "lab")])
    start = time.monotonic()
    svc.start(timeout=600)
    return svc, time.monotonic() - start


def _put_seconds(svc: Service, n: int = 3) -> float:
    """Median seconds of ``n`` PUTs of the unchanged site."""
    times = []
    with svc.client() as http:
        doc = http.get("/api/v1/sites/lab").json()
        for _ in range(n):
            start = time.monotonic()
            assert http.put("/api/v1/sites/lab", json=doc, headers=WRITE, timeout=600).is_success
            times.append(time.monotonic() - start)
    return statistics.median(times)


@pytest.fixture(scope="module")
def measured(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[dict[int, tuple[float, float]], Service]]:
    """Start-up and site-PUT seconds with a small and a big history, one after the other
    (the host's load is what it is), and the big one's service, still running."""
    tmp = tmp_path_factory.mktemp("history")
    figures: dict[int, tuple[float, float]] = {}
    running: list[Service] = []
    try:
        for rows in (SMALL, BIG):
            db = tmp / f"db-{rows}.sqlite3"
            write_history(db, rows)
            svc, ready_s = _timed_start(db, tmp, str(rows))
            running.append(svc)
            figures[rows] = (ready_s, _put_seconds(svc))
            if rows == SMALL:
                svc.stop()
        print({"ready_s, put_s": figures})
        yield figures, running[-1]
    finally:
        for svc in running:
            svc.stop()


@pytest.mark.slow
def test_start_up_and_site_put_do_not_grow_with_the_history(
    measured: tuple[dict[int, tuple[float, float]], Service],
) -> None:
    figures, _ = measured
    (ready_small, put_small), (ready_big, put_big) = figures[SMALL], figures[BIG]
    # a thousand times the history: start-up within 3x (it is mostly imports), a site PUT
    # within 5x (the quadratic query took minutes at 71,093 rows, hours at a million)
    assert ready_big < 3.0 * ready_small, figures
    assert put_big < 5.0 * put_small, figures


@pytest.mark.slow
def test_history_is_bounded_and_streamed(
    measured: tuple[dict[int, tuple[float, float]], Service],
) -> None:
    _, svc = measured
    path = "/api/v1/sites/lab/entities/box/history"
    with svc.client() as http:
        over = http.get(path, params={"limit": 10_001})
        assert over.status_code == 422 and "limit" in over.json()["detail"]
        assert "RFIDLOC_HISTORY_LIMIT_MAX" in over.json()["detail"]
        with http.stream("GET", path, params={"limit": 10_000}) as r:
            assert r.status_code == 200 and "content-length" not in r.headers
            assert r.headers["transfer-encoding"] == "chunked"
            rows = json.loads(r.read())
        seqs = [p["source_seq"] for p in rows]
        newest = max(i for i in range(BIG) if ENTITIES[i % 3] == "box")
        assert len(rows) == 10_000 and seqs[-1] == newest and seqs == sorted(seqs)
        csv_text = http.get(path, params={"limit": 2_500, "format": "csv"}).text
        lines = csv_text.splitlines()
        assert lines[0].startswith("t_update,") and len(lines) == 2_501
