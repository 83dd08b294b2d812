"""The service side of zone events (rfidloc.service.events) with a real SQLite store: where
an event goes (publisher, store, listeners, counter), a reloaded site, mirrored poses."""

from __future__ import annotations

import json
from pathlib import Path

from rfidloc import wire
from rfidloc.service.events import Events
from rfidloc.service.metrics import Metrics
from rfidloc.service.storage import Store
from rfidloc.sites import Site, load_site

SITE = load_site(Path(__file__).parent / "data" / "zone-yard.yaml")


def _pose(t: float, x: float, entity: str = "crate-a") -> dict:  # type: ignore[type-arg]
    return wire.PoseMessage(
        site=SITE.name, entity_id=entity, kind="object", frame="world", t=t, t_update=t,
        x=x, y=0.0, theta=0.0, cov=[[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.1]],
        estimator="map_match", variant="tight", status="converged",
    ).model_dump(mode="json")  # fmt: skip


def test_an_event_is_published_stored_told_and_counted(tmp_path: Path) -> None:
    site = {"current": SITE}
    store, metrics = Store(tmp_path / "db.sqlite3"), Metrics()
    events = Events(lambda name: site["current"], store, metrics, retention_s=3600.0)
    put: list[tuple[str, bytes]] = []
    told: list[tuple[str, list[dict]]] = []  # type: ignore[type-arg]
    events.set_publisher(lambda key, payload: put.append((key, payload)) is None)
    events.add_listener(lambda name, docs: told.append((name, docs)))
    events.on_poses(SITE.name, [_pose(1.0, 1.0), _pose(2.0, 3.0)])
    assert [(e["type"], e["zone"]) for e in store.events(SITE.name)] == [
        ("appeared", None),
        ("entered", "bay"),
    ]
    assert [k for k, _ in put] == [
        f"rfid/v1/{SITE.name}/events/_/crate-a",
        f"rfid/v1/{SITE.name}/events/bay/crate-a",
    ]
    msg = wire.EventMessage.model_validate(json.loads(put[1][1]))
    assert msg.pose.x == 3.0 and msg.probability == 1.0
    assert [d["id"] for _, docs in told for d in docs] == [e["id"] for e in store.events("zyard")]
    text = metrics.render().decode()
    assert f'rfidloc_events_total{{site="{SITE.name}",type="entered"}} 1.0' in text
    assert events.occupants(SITE.name) == {"bay": ["crate-a"], "dock": []}

    # the same site loaded again (another document, equal zones): the state stays
    site["current"] = Site.model_validate(SITE.model_dump(mode="json"))
    events.on_poses(SITE.name, [_pose(3.0, 3.1)])
    assert len(store.events(SITE.name)) == 2
    # zones that changed: a fresh tracker, the crate appears and enters anew
    doc = SITE.model_dump(mode="json")
    doc["zones"][0]["p_in"] = 0.8
    site["current"] = Site.model_validate(doc)
    events.on_poses(SITE.name, [_pose(4.0, 3.1)])
    assert [e["type"] for e in store.events(SITE.name)][2:] == ["appeared", "entered"]
    collection = events.feature_collection(site["current"])
    assert collection["features"][0]["properties"]["occupants"] == ["crate-a"]
    assert collection["features"][0]["properties"]["p_in"] == 0.8
    store.close()


def test_mirrored_poses_give_no_events_and_a_deleted_site_none(tmp_path: Path) -> None:
    store = Store(tmp_path / "db.sqlite3")
    events = Events(
        lambda name: SITE if name == SITE.name else None,
        store,
        Metrics(),
        retention_s=3600.0,
        foreign=lambda name, entity, estimator: entity == "crate-b",
    )
    events.on_poses(SITE.name, [_pose(1.0, 3.0, "crate-b"), _pose(1.0, 3.0, "crate-a")])
    assert {e["entity"] for e in store.events(SITE.name)} == {"crate-a"}
    events.on_poses("gone", [_pose(2.0, 3.0)])
    assert store.events("gone") == []
    store.close()


def test_events_older_than_the_retention_are_pruned_as_new_ones_come(tmp_path: Path) -> None:
    import time

    store, metrics = Store(tmp_path / "db.sqlite3"), Metrics()
    # no prune due yet (an interval of an hour): the old events are stored
    events = Events(lambda name: SITE, store, metrics, retention_s=60.0, prune_interval_s=3600.0)
    now = time.time()
    events.on_poses(SITE.name, [_pose(now - 120.0, 1.0), _pose(now - 119.0, 3.0)])
    assert [e["type"] for e in store.events(SITE.name)] == ["appeared", "entered"]
    # a prune due at every batch (interval 0), on the same database: crate-b appears now and
    # crate-a's two events, older than 60 s, go
    events = Events(lambda name: SITE, store, metrics, retention_s=60.0, prune_interval_s=0.0)
    events.on_poses(SITE.name, [_pose(now, 1.0, entity="crate-b")])
    kept = store.events(SITE.name)
    assert [(e["type"], e["entity"]) for e in kept] == [("appeared", "crate-b")]
    store.close()
