"""The engine without the network: bounded queues, drop counting, order per entity, snapshots."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rfidloc import wire
from rfidloc.service.engine import Engine, EngineSettings
from rfidloc.service.metrics import Metrics
from rfidloc.service.storage import Store
from rfidloc.sites import Site, load_site

LAB = Path(__file__).parent / "data" / "lab.yaml"


def _engine(tmp_path: Path, **settings: object) -> tuple[Engine, Store, Metrics, list[str]]:
    store = Store(tmp_path / "db.sqlite3")
    metrics = Metrics()
    published: list[str] = []

    def publish(key: str, payload: bytes) -> bool:
        wire.decode_pose(payload)  # what goes out is a valid v1 pose
        published.append(key)
        return True

    engine = Engine(EngineSettings(**settings), store, metrics, publish)  # type: ignore[arg-type]
    return engine, store, metrics, published


@pytest.fixture
def tmp_engine(tmp_path: Path) -> Iterator[tuple[Engine, Store, Metrics, list[str]]]:
    parts = _engine(tmp_path, workers=2, history_flush_s=0.05)
    engine, store = parts[0], parts[1]
    try:
        engine.start([load_site(LAB)])
        yield parts
    finally:
        engine.stop()
        store.close()


def _dropped(metrics: Metrics, reason: str) -> float:
    value = metrics.registry.get_sample_value(
        "rfidloc_dropped_total", {"channel": "reads", "reason": reason}
    )
    return value or 0.0


def _hf(seq: int, t: float) -> bytes:
    reads = [wire.TagRead(epc="F1000012")]
    return wire.encode(wire.ReadRound(reader_id="hf0", seq=seq, t=t, antenna=1, reads=reads))


def test_full_ingress_queue_drops_and_counts(tmp_path: Path) -> None:
    """A key holds at most a tenth of the ingress queue; payloads past it are counted."""
    engine, store, metrics, _ = _engine(tmp_path, ingress_max=20)
    try:  # not started: nothing drains the queue
        engine.put_site(load_site(LAB), persist=False)
        for seq in range(5):
            engine.submit("reads", wire.reads_key("lab", "hf0"), _hf(seq, time.time()))
        assert _dropped(metrics, "queue_full") == 3
        engine.submit("reads", wire.reads_key("lab", "fix0"), _hf(0, time.time()))
        assert _dropped(metrics, "queue_full") == 3, "another key still has its share"
    finally:
        store.close()


def test_payloads_older_than_the_age_bound_in_the_ingress_queue_are_shed(tmp_path: Path) -> None:
    engine, store, metrics, _ = _engine(tmp_path, slot_queue_age_s=0.3)
    try:
        engine.put_site(load_site(LAB), persist=False)
        key = wire.reads_key("lab", "hf0")
        engine.submit("reads", key, _hf(1, time.time()))  # not started: it waits
        time.sleep(0.5)
        engine.submit("reads", key, _hf(2, time.time()))
        engine.start()
        assert engine.drain(timeout=10)
        assert _dropped(metrics, "queue_full") == 1
        rounds = metrics.registry.get_sample_value("rfidloc_rounds_received_total", {"site": "lab"})
        assert rounds == 1
    finally:
        engine.stop()
        store.close()


def test_full_entity_queue_drops_and_counts(tmp_path: Path) -> None:
    engine, store, metrics, _ = _engine(tmp_path, slot_queue_max=1)
    try:
        engine.put_site(load_site(LAB))
        runtime = engine.site("lab")
        assert runtime is not None
        now = time.time()
        for seq in range(3):  # no worker runs: the slot's queue holds one item
            rnd = wire.decode_reads(_hf(seq, now + seq * 0.1))
            assert engine.accept_rounds(runtime, rnd, batch=False) == []
        assert _dropped(metrics, "queue_full") == 2
    finally:
        store.close()


def test_updates_run_in_order_per_entity_and_poses_go_out(
    tmp_engine: tuple[Engine, Store, Metrics, list[str]],
) -> None:
    engine, store, _, published = tmp_engine
    t0 = time.time()
    for k in range(20):  # every round opens a new 50 ms period, closing the previous one
        engine.submit("reads", wire.reads_key("lab", "hf0"), _hf(k, t0 + 0.06 * k))
    assert engine.drain(10)
    engine.flush_history()
    seqs = [p["source_seq"] for p in store.history("lab", "r1")]
    # in order, possibly coalesced (one estimate per batch of queued updates), none lost
    assert seqs == sorted(set(seqs)) and 1 <= len(seqs) <= 19 and seqs[-1] == 18
    updates = tmp_engine[2].registry.get_sample_value(
        "rfidloc_estimator_updates_total", {"estimator": "hf_mcl", "update": "observation"}
    )
    assert updates == 19
    assert set(published) == {"rfid/v1/lab/poses/r1"}
    assert engine.snapshot_all() == 3
    # the objects of one fixed reader share a slot (one batched search per payload)
    assert set(store.snapshots("lab")) == {
        "hf_mcl:r1",
        "uhf_tag_pf:r1",
        "map_match:reader/fix0",
    }


def test_queryable_source_matches_key_expressions(
    tmp_engine: tuple[Engine, Store, Metrics, list[str]],
) -> None:
    engine = tmp_engine[0]
    t0 = time.time()
    engine.submit("reads", wire.reads_key("lab", "hf0"), _hf(1, t0))
    engine.submit("reads", wire.reads_key("lab", "hf0"), _hf(2, t0 + 0.1))
    assert engine.drain(10)
    assert [k for k, _ in engine.latest_matching("rfid/v1/lab/poses/**")] == [
        "rfid/v1/lab/poses/r1"
    ]
    assert engine.latest_matching("rfid/v1/lab/poses/box") == []
    assert engine.latest_matching("rfid/v1/*/poses/r1")[0][0] == "rfid/v1/lab/poses/r1"


def test_uhf_round_without_power_is_dropped_naming_the_field(tmp_path: Path) -> None:
    engine, store, metrics, _ = _engine(tmp_path)
    try:
        engine.put_site(load_site(LAB))
        runtime = engine.site("lab")
        assert runtime is not None
        rnd = wire.ReadRound(reader_id="uhf0", seq=1, t=time.time(), antenna=1)
        ((index, err),) = engine.accept_rounds(runtime, [rnd], batch=False)
        assert index == 0 and err.reason == wire.DropReason.INVALID_FIELD
        assert "tx_power_dbm" in err.detail
        assert _dropped(metrics, "invalid_field") == 1
        fixed = wire.ReadRound(reader_id="fix0", seq=1, t=time.time(), antenna=1)
        assert engine.accept_rounds(runtime, [fixed], batch=False) == []  # RSSI only: fine
    finally:
        store.close()


def test_periodic_snapshots_let_a_crashed_engine_resume(tmp_path: Path) -> None:
    engine, store, _, _ = _engine(tmp_path, snapshot_interval_s=0.2, history_flush_s=0.05)
    try:
        engine.start([load_site(LAB)])
        t0 = time.time()
        for k in range(5):
            engine.submit("reads", wire.reads_key("lab", "hf0"), _hf(k, t0 + 0.06 * k))
        assert engine.drain(10)

        def snapshotted() -> bool:
            snap = store.snapshots("lab").get("hf_mcl:r1")
            # four periods closed by the next round, the fifth by the idle tick
            return snap is not None and snap[1]["updates"] == 5

        deadline = time.monotonic() + 10
        while not snapshotted() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert snapshotted()
        # a second engine on the same database, as after a crash (no final snapshot)
        other_store = Store(tmp_path / "db.sqlite3")
        metrics = Metrics()
        other = Engine(EngineSettings(), other_store, metrics)
        other.put_site(load_site(LAB), persist=False)
        assert metrics.registry.get_sample_value("rfidloc_snapshots_restored_total") == 3
        runtime = other.site("lab")
        assert runtime is not None
        assert runtime.slots[("hf_mcl", "r1")].feeder.updates == 5
        other_store.close()
    finally:
        engine.stop()
        store.close()


def test_replacing_a_site_under_load_loses_no_update(
    tmp_engine: tuple[Engine, Store, Metrics, list[str]],
) -> None:
    engine, _, metrics, _ = tmp_engine
    t0 = time.time() - 15.0  # 200 rounds 60 ms apart end near now (neither stale nor future)
    feeder_done = threading.Event()

    def feed() -> None:
        for k in range(200):
            engine.submit("reads", wire.reads_key("lab", "hf0"), _hf(k, t0 + 0.06 * k))
            time.sleep(0.001)
        feeder_done.set()

    thread = threading.Thread(target=feed)
    thread.start()
    try:
        for _ in range(3):  # replace the (unchanged) site while rounds stream in
            time.sleep(0.03)
            engine.put_site(load_site(LAB))
    finally:
        thread.join()
    assert feeder_done.is_set() and engine.drain(20)
    runtime = engine.site("lab")
    assert runtime is not None
    hf = runtime.slots[("hf_mcl", "r1")].feeder
    assert hf.updates == 199  # every period closed by the next round, across replacements
    assert _dropped(metrics, "queue_full") == 0
    assert hf.last_seq == 198


def test_objects_of_one_reader_share_a_slot_and_actions_stay_per_object(tmp_path: Path) -> None:
    """Two objects seen by one fixed reader: one slot (one batched search per payload), each
    object's poses as with its own matcher, and a reset of one leaves the other alone."""
    site = load_site(LAB)
    doc = site.model_dump(mode="json")
    crate = dict(doc["objects"][0], id="crate")
    crate["tags"] = [dict(t, epc=f"C0C000{i + 1}") for i, t in enumerate(crate["tags"])]
    doc["objects"].append(crate)
    two = type(site).model_validate(doc)
    engine, store, _, _ = _engine(tmp_path, workers=2)
    try:
        engine.start([two])
        runtime = engine.site("lab")
        assert runtime is not None
        groups = [s for (k, _), s in runtime.slots.items() if k == "map_match"]
        assert len(groups) == 1 and groups[0].feeder.routed_entities() == ["box", "crate"]
        rssi = {"B0B0001": -50.0, "B0B0002": -53.0, "B0B0003": -54.0}
        rssi |= {"C0C0001": -58.0, "C0C0002": -57.0, "C0C0003": -60.0}
        for seq in range(5):
            reads = [wire.TagRead(epc=e, rssi_dbm=v) for e, v in rssi.items()]
            rnd = wire.ReadRound(reader_id="fix0", seq=seq, t=time.time(), antenna=1, reads=reads)
            engine.ingest("reads", wire.reads_key("lab", "fix0"), wire.encode(rnd))
        assert engine.drain(10.0)
        latest = engine.latest("lab")
        assert {"box", "crate"} <= set(latest)
        assert latest["box"]["x"] != latest["crate"]["x"]
        group = groups[0].feeder
        before = group.for_entity("crate").matcher.estimate()
        engine.run_action(
            "lab", "map_match", group.entity_id, lambda a: a.for_entity("box").reset(), "box"
        )
        statuses = {i.entity_id: i.status for i in group.entities()}
        assert statuses == {"box": "initialising", "crate": "converged"}
        after = group.for_entity("crate").matcher.estimate()
        assert (after.x, after.y) == (before.x, before.y)
    finally:
        engine.stop()
        store.close()


def test_entity_queue_sheds_work_older_than_its_age_bound(tmp_path: Path) -> None:
    """An overloaded entity's backlog is bounded in time (``slot_queue_age_s``): queued
    rounds and odometry that old are dropped, counted by channel, when new work arrives."""
    engine, store, metrics, _ = _engine(tmp_path, slot_queue_max=1000, slot_queue_age_s=0.2)
    try:
        engine.put_site(load_site(LAB))  # no worker threads: work waits in the queue
        runtime = engine.site("lab")
        assert runtime is not None
        now = time.time()
        for seq in range(5):
            assert (
                engine.accept_rounds(runtime, wire.decode_reads(_hf(seq, now)), batch=False) == []
            )
        odo = wire.Odometry(robot_id="r1", seq=0, t=now, dx=0.1, dy=0.0, dtheta=0.0)
        engine.accept_odometry(runtime, [odo])  # queued for both of r1's estimators
        time.sleep(0.3)
        later = wire.decode_reads(_hf(5, now + 0.3))
        assert engine.accept_rounds(runtime, later, batch=False) == []
        assert _dropped(metrics, "queue_full") == 5  # the five rounds older than 0.2 s
        odom_dropped = metrics.registry.get_sample_value(
            "rfidloc_dropped_total", {"channel": "odom", "reason": "queue_full"}
        )
        assert odom_dropped == 1.0  # hf_mcl's copy; the UHF tracker's waits for its next work
        depth = metrics.registry.get_sample_value("rfidloc_queue_depth", {"queue": "entities"})
        assert depth == 2.0  # the new round, and the UHF tracker's odometry
    finally:
        store.close()


def test_shard_readers_partition_the_estimators_by_their_first_reader(tmp_path: Path) -> None:
    doc = load_site(LAB).model_dump(mode="json")
    doc["readers"].append(  # a fixed reader observing no object: every instance takes its reads
        {"id": "spare", "band": "uhf", "antennas": [{"port": 1, "pose": {"x": 1.0}}]}
    )
    site = Site.model_validate(doc)
    key = {r: wire.reads_key("lab", r) for r in ("hf0", "uhf0", "fix0", "spare")}
    odom = wire.odom_key("lab", "r1")
    whole, whole_store, *_ = _engine(tmp_path / "whole", shard_readers=("*",))
    whole.put_site(site, persist=False)
    every = set(whole.site("lab").slots)  # type: ignore[union-attr]
    assert all(whole.accepts(k) for k in [*key.values(), odom])
    whole_store.close()

    expect = {  # globs -> (slot kinds, keys this instance ingests)
        ("hf*",): ({"hf_mcl"}, {key["hf0"], key["spare"], odom}),
        ("uhf*",): ({"uhf_tag_pf"}, {key["uhf0"], key["spare"], odom}),
        ("fix*",): ({"map_match"}, {key["fix0"], key["spare"]}),
        (): (set(), {key["spare"]}),
    }
    seen: list[tuple[str, str]] = []
    for i, (globs, (kinds, keys)) in enumerate(expect.items()):
        engine, store, *_ = _engine(tmp_path / str(i), shard_readers=globs)
        try:
            engine.put_site(site, persist=False)
            runtime = engine.site("lab")
            assert runtime is not None
            assert {kind for kind, _ in runtime.slots} == kinds, globs
            assert {k for k in [*key.values(), odom] if engine.accepts(k)} == keys, globs
            seen += list(runtime.slots)
            assert runtime.is_foreign("box") == ("map_match" not in kinds)
            assert runtime.is_foreign("r1", "hf_mcl") == ("hf_mcl" not in kinds)
            assert runtime.is_foreign("r1/tags/E2001234") == ("uhf_tag_pf" not in kinds)
            assert not runtime.is_foreign("nothing")
        finally:
            store.close()
    assert sorted(seen) == sorted(every), "the shards together run each estimator once"


def test_failures_are_counted_under_the_channel_of_the_job(tmp_path: Path) -> None:
    """An odometry update that raises is an ``odom`` drop, an idle tick that raises a
    ``tick`` one; neither is filed under ``reads``."""
    parts = _engine(tmp_path, workers=1, history_flush_s=0.05)
    engine, store, metrics = parts[0], parts[1], parts[2]

    def broken(*_: object) -> set[str]:
        raise RuntimeError("estimator failed")

    def count(channel: str) -> float:
        labels = {"channel": channel, "reason": "estimator_error"}
        return metrics.registry.get_sample_value("rfidloc_dropped_total", labels) or 0.0

    try:
        engine.start([load_site(LAB)])
        runtime = engine.site("lab")
        assert runtime is not None
        hf = runtime.slots[("hf_mcl", "r1")].feeder
        hf.on_odometry = broken  # type: ignore[method-assign]
        hf.tick = broken  # type: ignore[method-assign]
        t = time.time()
        odom = wire.Odometry(robot_id="r1", seq=1, t=t, dx=0.01, dy=0.0, dtheta=0.0)
        engine.submit("odom", wire.odom_key("lab", "r1"), wire.encode(odom))
        assert engine.drain(10)
        assert (count("odom"), count("reads"), count("tick")) == (1.0, 0.0, 0.0)
        engine.submit("reads", wire.reads_key("lab", "hf0"), _hf(1, t))  # opens a period
        deadline = time.monotonic() + 10
        while count("tick") == 0 and time.monotonic() < deadline:
            time.sleep(0.02)  # the housekeeping tick closes it after two idle periods
        assert count("tick") >= 1.0 and count("reads") == 0.0
    finally:
        engine.stop()
        store.close()


def test_a_batch_takes_its_rounds_from_the_key_bucket_at_once(tmp_path: Path) -> None:
    """ingest_key_messages_per_s 5 (burst 10): of a 14-round batch the first 10 pass, the
    last 4 are dropped rate_limited, and the next batch at once gets none (but the tokens
    the bucket refilled meanwhile, at 5 a second, should the host stall between them)."""
    engine, store, metrics, _ = _engine(tmp_path, ingest_key_messages_per_s=5.0)
    try:
        engine.put_site(load_site(LAB), persist=False)
        runtime = engine.site("lab")
        assert runtime is not None
        now = time.time()
        reads = [wire.TagRead(epc="F1000012")]
        batch = [
            wire.ReadRound(reader_id="hf0", seq=s, t=now + s * 1e-3, antenna=1, reads=reads)
            for s in range(14)
        ]
        drops = engine.accept_rounds(runtime, batch, batch=True)
        first = time.monotonic()
        assert [i for i, _ in drops] == [10, 11, 12, 13]
        assert all(err.reason == wire.DropReason.RATE_LIMITED for _, err in drops)
        later = [
            wire.ReadRound(reader_id="hf0", seq=s, t=now + s * 1e-3, antenna=1, reads=reads)
            for s in range(14, 16)
        ]
        later_drops = len(engine.accept_rounds(runtime, later, batch=True))
        refilled = min(2, int((time.monotonic() - first) * 5.0))
        assert later_drops == 2 - refilled
        assert _dropped(metrics, "rate_limited") == 6 - refilled
        rounds = metrics.registry.get_sample_value("rfidloc_rounds_received_total", {"site": "lab"})
        assert rounds == 10 + refilled
    finally:
        store.close()


def test_ingress_refusals_of_one_drain_are_counted_each(tmp_path: Path) -> None:
    """submit_many counts every payload the full ingress refused (one counter update)."""
    engine, store, metrics, _ = _engine(tmp_path, ingress_max=20)
    try:  # not started: nothing drains the queue; hf0's share is 2
        engine.put_site(load_site(LAB), persist=False)
        key = wire.reads_key("lab", "hf0")
        engine.submit_many([("reads", key, _hf(seq, time.time())) for seq in range(7)])
        assert _dropped(metrics, "queue_full") == 5
    finally:
        store.close()


def test_odometry_of_a_robot_not_on_the_site_is_dropped(tmp_path: Path) -> None:
    engine, store, _, _ = _engine(tmp_path)
    try:
        engine.put_site(load_site(LAB), persist=False)
        runtime = engine.site("lab")
        assert runtime is not None
        robot = runtime.site.robots[0].id
        msgs = [
            wire.Odometry(robot_id=r, seq=1, t=time.time(), dx=0.0, dy=0.0, dtheta=0.0)
            for r in (robot, "no-such-robot")
        ]
        ((index, err),) = engine.accept_odometry(runtime, msgs)
        assert index == 1 and err.reason == wire.DropReason.UNKNOWN_ROBOT
    finally:
        store.close()
