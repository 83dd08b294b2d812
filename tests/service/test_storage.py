"""SQLite store: WAL, sites, pose history with range, limit and retention, snapshots."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from rfidloc.service.storage import Store


def _pose(entity: str, t_update: float) -> dict[str, object]:
    return {"site": "lab", "entity_id": entity, "t_update": t_update, "t": t_update - 0.1, "x": 1}


def test_wal_sites_and_reopen(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "db.sqlite3"
    store = Store(path)
    assert store.journal_mode() == "wal"
    store.put_site("lab", {"name": "lab", "n": 1})
    store.put_site("lab", {"name": "lab", "n": 2})
    store.close()
    again = Store(path)
    assert again.sites() == {"lab": {"name": "lab", "n": 2}}
    again.close()


def test_history_range_limit_and_latest(tmp_path: Path) -> None:
    store = Store(tmp_path / "db.sqlite3")
    store.append_poses([_pose("a", float(t)) for t in range(10)] + [_pose("b", 3.0)])
    rows = store.history("lab", "a", t_from=2.0, t_to=6.0)
    assert [r["t_update"] for r in rows] == [2.0, 3.0, 4.0, 5.0, 6.0]
    newest = store.history("lab", "a", limit=3)
    assert [r["t_update"] for r in newest] == [7.0, 8.0, 9.0]
    latest = {p["entity_id"]: p["t_update"] for p in store.latest_poses("lab")}
    assert latest == {"a": 9.0, "b": 3.0}
    assert store.prune_history(older_than=5.0) == 6
    assert [r["t_update"] for r in store.history("lab", "a")] == [5.0, 6.0, 7.0, 8.0, 9.0]
    store.close()


def test_snapshots_replace_and_go_with_the_site(tmp_path: Path) -> None:
    store = Store(tmp_path / "db.sqlite3")
    store.put_site("lab", {})
    store.put_snapshots("lab", [("hf_mcl:r1", "h1", {"k": 1}), ("map_match:box", "h2", {"k": 2})])
    store.put_snapshots("lab", [("hf_mcl:r1", "h3", {"k": 3})])
    assert store.snapshots("lab") == {
        "hf_mcl:r1": ("h3", {"k": 3}),
        "map_match:box": ("h2", {"k": 2}),
    }
    store.append_poses([_pose("a", 1.0)])
    assert store.delete_site("lab") is True
    assert store.snapshots("lab") == {} and store.history("lab", "a") == []
    assert store.delete_site("lab") is False
    store.close()


def test_latest_poses_follow_appends_prunes_and_site_deletes(tmp_path: Path) -> None:
    store = Store(tmp_path / "db.sqlite3")
    store.append_poses([_pose("a", 1.0), _pose("a", 2.0), _pose("b", 1.5)])
    store.append_poses([_pose("a", 3.0)])
    latest = {p["entity_id"]: p["t_update"] for p in store.latest_poses("lab")}
    assert latest == {"a": 3.0, "b": 1.5}
    store.prune_history(older_than=2.0)  # b's only pose goes, and with it its latest
    assert [p["entity_id"] for p in store.latest_poses("lab")] == ["a"]
    store.delete_site("lab")
    assert store.latest_poses("lab") == []
    store.close()


def test_a_database_of_the_previous_version_gets_its_latest_poses_once(tmp_path: Path) -> None:
    """The latest-pose table is filled from the history when an older database opens."""
    path = tmp_path / "db.sqlite3"
    old = sqlite3.connect(path)
    old.executescript(
        "CREATE TABLE poses (site TEXT NOT NULL, entity_id TEXT NOT NULL, "
        "t_update REAL NOT NULL, t REAL, doc TEXT NOT NULL);"
    )
    rows = [
        ("lab", e, float(t), None, json.dumps(_pose(e, float(t)))) for t in range(5) for e in "ab"
    ]
    old.executemany("INSERT INTO poses VALUES (?, ?, ?, ?, ?)", rows)
    old.commit()
    old.close()
    store = Store(path)
    assert {p["entity_id"]: p["t_update"] for p in store.latest_poses("lab")} == {
        "a": 4.0,
        "b": 4.0,
    }
    store.close()
    with sqlite3.connect(path) as db:  # filled once: the version says so
        assert db.execute("PRAGMA user_version").fetchone()[0] >= 1


def test_history_streams_in_chunks_the_same_rows_as_one_query(tmp_path: Path) -> None:
    store = Store(tmp_path / "db.sqlite3")
    ties = [_pose("a", float(t // 2)) for t in range(20)]  # two rows per t_update
    store.append_poses([*ties, _pose("b", 1.0)])
    for limit, t_from in [(1000, None), (7, None), (1, None), (5, 3.0), (50, 8.5)]:
        whole = [json.dumps(p) for p in store.history("lab", "a", t_from=t_from, limit=limit)]
        stream = store.history_json("lab", "a", t_from=t_from, limit=limit, chunk=3)
        first = next(stream, [])
        store.append_poses([_pose("a", 99.0)])  # appended while streaming: not in the answer
        rows = [json.dumps(json.loads(d)) for d in first + [d for c in stream for d in c]]
        assert rows == whole[: len(rows)] and len(rows) == min(limit, len(whole)), (limit, t_from)
    store.close()


def _event(i: int, t: float, type_: str = "entered", zone: str | None = "bay") -> dict[str, object]:
    return {"id": f"e{i}", "site": "lab", "t": t, "type": type_, "entity": f"box{i % 2}",
            "zone": zone}  # fmt: skip


def test_events_range_filters_limit_retention_and_site_deletion(tmp_path: Path) -> None:
    store = Store(tmp_path / "db.sqlite3")
    events = [_event(i, float(i), "entered" if i % 3 else "lost", None if i % 3 == 0 else "bay")
              for i in range(10)]  # fmt: skip
    assert store.append_events(events) == 10
    store.append_events(events[:2])  # an id already stored is kept once
    assert [e["id"] for e in store.events("lab")] == [f"e{i}" for i in range(10)]
    assert [e["t"] for e in store.events("lab", t_from=2.0, t_to=5.0)] == [2.0, 3.0, 4.0, 5.0]
    assert [e["id"] for e in store.events("lab", types=["lost"])] == ["e0", "e3", "e6", "e9"]
    assert [e["id"] for e in store.events("lab", entity="box1", zone="bay")] == [
        "e1", "e5", "e7"
    ]  # fmt: skip
    assert [e["id"] for e in store.events("lab", limit=2)] == ["e8", "e9"]  # the newest
    assert store.events("other") == []
    assert store.prune_events(older_than=7.0) == 7
    assert [e["id"] for e in store.events("lab")] == ["e7", "e8", "e9"]
    store.put_site("lab", {"name": "lab"})
    assert store.delete_site("lab")
    assert store.events("lab") == []
    store.close()
    again = Store(tmp_path / "db.sqlite3")  # the table exists in a reopened database
    assert again.events("lab") == []
    again.close()
