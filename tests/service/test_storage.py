"""SQLite store: WAL, sites, pose history with range, limit and retention, snapshots."""

from __future__ import annotations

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
