"""Poses out: the latest pose of every entity, the history buffer, listeners and the bus.

The engine hands each batch of :class:`~rfidloc.estimation.Output` s here; each becomes one
wire pose, encoded once: kept as the entity's latest pose, published on
``rfid/v1/{site}/poses/{entity}``, buffered for SQLite and handed to the listeners (the
WebSocket hub); the entities a site's ``ros2:`` block names are also put as ROS 2 messages
(:mod:`rfidloc.ros2`, one CDR encode per pose). An API instance (``mirror_poses``) keeps
the poses other instances publish the same way. History reads see the stored poses and the
buffered ones not written yet.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import zenoh

from rfidloc import wire
from rfidloc.estimation import Output
from rfidloc.ros2 import Sample, SiteRos2
from rfidloc.service.metrics import Metrics
from rfidloc.service.storage import Store
from rfidloc.sites import Site

log = logging.getLogger(__name__)

PoseDoc = dict[str, Any]
"""A pose as its JSON document (``wire.PoseMessage.model_dump(mode="json")``)."""


class EncodedPose(dict[str, Any]):
    """A :data:`PoseDoc` that carries its published JSON (``json``): the one encoding of a
    pose, shared by Zenoh, the history and the WebSocket hub."""

    __slots__ = ("json",)

    def __init__(self, doc: PoseDoc, json: bytes) -> None:
        super().__init__(doc)
        self.json = json


def pose_json(doc: PoseDoc) -> bytes:
    """The JSON of a pose document: the published one when it carries it."""
    if isinstance(doc, EncodedPose):
        return doc.json
    return wire.encode_json(doc)


PoseListener = Callable[[str, list[PoseDoc]], None]
"""``listener(site, poses)``, called on a worker thread; must not block."""

Drop = Callable[[str, wire.DropReason, str], None]
"""``drop(channel, reason, detail)``: count (and log) a dropped message."""


def pose_key(site: str, entity_id: str) -> str:
    """The Zenoh key a pose of ``entity_id`` is published on."""
    return f"{wire.PREFIX}/{site}/poses/{entity_id}"


def poses_filtered(
    poses: Iterable[PoseDoc], entities: set[str] | None, kinds: set[str] | None
) -> list[PoseDoc]:
    """Poses whose entity and kind pass the (optional) filters."""
    return [
        p
        for p in poses
        if (not entities or p["entity_id"] in entities) and (not kinds or p["kind"] in kinds)
    ]


OUTBOX_MAX = 20_000
"""Poses waiting for the bus's publishing thread; beyond, the oldest are dropped (counted
``queue_full`` on channel ``poses``): a client wants the newest pose, and the latest-pose
table, the history and the WebSocket hub have every pose already."""


class _Outbox:
    """The poses an estimator worker computed, put on the bus by a thread of their own
    (``rfidloc-publish``), so the worker hands a batch on and goes back to its estimators
    instead of waiting for the GIL after each Zenoh put."""

    def __init__(self, publish: Callable[[str, bytes], bool], metrics: Metrics) -> None:
        self._publish = publish
        self._metrics = metrics
        self._items: list[tuple[str, bytes]] = []
        self._cond = threading.Condition()
        self._busy = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="rfidloc-publish", daemon=True)
        self._thread.start()

    def put_many(self, items: list[tuple[str, bytes]]) -> None:
        with self._cond:
            self._items.extend(items)
            excess = len(self._items) - OUTBOX_MAX
            if excess > 0:
                del self._items[:excess]
            self._cond.notify()
        if excess > 0:
            self._metrics.child(self._metrics.dropped, "poses", "queue_full").inc(excess)

    @property
    def idle(self) -> bool:
        """Nothing waits and nothing is being put."""
        with self._cond:
            return not self._items and not self._busy

    def _run(self) -> None:
        while True:
            with self._cond:
                self._busy = False
                while not self._items and not self._closed:
                    self._cond.wait()
                if not self._items:
                    return  # closed and empty
                items, self._items = self._items, []
                self._busy = True
            for key, payload in items:
                try:
                    self._publish(key, payload)
                except Exception:  # the thread outlives any one pose
                    log.exception("publishing %s failed", key)

    def close(self, timeout: float = 5.0) -> None:
        """Put what waits, then stop the thread."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout)


class Publication:
    """The latest-pose tables, the history buffer and where poses go; thread-safe."""

    def __init__(
        self,
        store: Store,
        metrics: Metrics,
        drop: Drop,
        *,
        history_buffer_max: int,
        max_payload_bytes: int,
    ) -> None:
        self.store = store
        self.metrics = metrics
        self._drop = drop
        self._buffer_max = history_buffer_max
        self._max_payload_bytes = max_payload_bytes
        self._latest: dict[str, dict[str, PoseDoc]] = {}
        self._history: list[tuple[PoseDoc, bytes]] = []  # (pose, its published JSON)
        self._history_lock = threading.Lock()
        self._flush_lock = threading.Lock()  # one flush at a time; reads wait for it
        self._listeners: list[PoseListener] = []
        self._publish: Callable[[str, bytes], bool] | None = None
        self._outbox: _Outbox | None = None
        self._publish_ros2: Callable[[Sample], bool] | None = None
        self._ros2_session = ""
        self._ros2: dict[str, SiteRos2] = {}
        self._ros2_nodes: dict[str, int] = {}  # site -> its node's number in the session
        metrics.track_queue("history", lambda: float(len(self._history)))

    def set_publisher(
        self, publish: Callable[[str, bytes], bool], *, own_thread: bool = False
    ) -> None:
        """Where pose messages go (the bus); ``own_thread``: put by a thread of their own
        (:class:`_Outbox`), not by the worker that computed them."""
        self.close()
        self._publish = publish
        self._outbox = _Outbox(publish, self.metrics) if own_thread else None

    @property
    def publishing_idle(self) -> bool:
        """No pose waits to be put on the bus."""
        outbox = self._outbox
        return outbox is None or outbox.idle

    def close(self) -> None:
        """Put the poses that wait and stop the publishing thread (if any)."""
        outbox, self._outbox = self._outbox, None
        if outbox is not None:
            outbox.close()

    def set_ros2_publisher(self, publish: Callable[[Sample], bool], session_id: str) -> None:
        """Where ROS 2 samples go (the bus), and the Zenoh session id its tokens name."""
        self._publish_ros2, self._ros2_session = publish, session_id

    def put_site_ros2(
        self, site: Site, node: str = "", owned: frozenset[str] | None = None
    ) -> SiteRos2 | None:
        """A (re)loaded site's ROS 2 side (None: no ``ros2:`` block, or no bus); ``node``
        and ``owned`` as :class:`SiteRos2` takes them."""
        node_id = self._ros2_nodes.setdefault(site.name, len(self._ros2_nodes))
        ros2 = (
            SiteRos2.of(site, self._ros2_session, node_id, node, owned)
            if self._publish_ros2
            else None
        )
        if ros2 is None:
            self._ros2.pop(site.name, None)
        else:
            self._ros2[site.name] = ros2
        return ros2

    def ros2(self, site: str) -> SiteRos2 | None:
        """The site's ROS 2 side, or None."""
        return self._ros2.get(site)

    def add_listener(self, listener: PoseListener) -> None:
        """Call ``listener(site, poses)`` with every batch of new poses."""
        self._listeners.append(listener)

    # ------------------------------------------------------------ latest poses

    def latest(self, site: str) -> dict[str, PoseDoc]:
        """Entity -> latest pose of a site (a copy)."""
        return dict(self._latest.get(site, {}))

    def latest_pose(self, site: str, entity_id: str) -> PoseDoc | None:
        """The latest pose of one entity, or None."""
        return self._latest.get(site, {}).get(entity_id)

    def replace_site(self, site: str, poses: Iterable[PoseDoc]) -> None:
        """A (re)loaded site's latest poses: those of the estimators that resumed."""
        self._latest[site] = {p["entity_id"]: p for p in poses}

    def forget_site(self, site: str) -> None:
        """A deleted site has no poses."""
        self._latest.pop(site, None)
        self._ros2.pop(site, None)

    # ------------------------------------------------------------ out

    def emit(
        self,
        site: str,
        outputs: list[Output],
        now: float,
        *,
        channel: str,
        clouds: dict[str, tuple[Any, Any]] | None = None,
    ) -> None:
        """Publish estimates computed here (``t_update = now``) after updates of
        ``channel`` (a non-finite estimate is counted as dropped under it); ``clouds``:
        the particles the site's ROS 2 side asked for (entity -> (xy, theta or None))."""
        latest = self._latest.get(site)
        if latest is None:  # deleted meanwhile
            return
        docs: list[PoseDoc] = []
        stored: list[tuple[PoseDoc, bytes]] = []
        outbox = self._outbox
        publish = self._publish if outbox is None else None
        sends: list[tuple[str, bytes]] = []
        for out in outputs:
            try:  # built and encoded once, no model; refuses NaN and infinities
                raw, payload = out.pose_payload(site, now)
            except ValueError:
                self._drop(channel, wire.DropReason.ESTIMATOR_ERROR, f"{out.entity_id}: non-finite")
                continue
            doc = EncodedPose(raw, payload)  # encoded once: published, kept, listened, stored
            latest[out.entity_id] = doc
            if publish is not None:
                publish(pose_key(site, out.entity_id), payload)
            elif outbox is not None:
                sends.append((pose_key(site, out.entity_id), payload))
            docs.append(doc)
            stored.append((doc, payload))
        if sends and outbox is not None:
            outbox.put_many(sends)
        ros2, publish_ros2 = self._ros2.get(site), self._publish_ros2
        if ros2 is not None and publish_ros2 is not None:
            poses = [wire.PoseMessage.model_construct(**d) for d in docs]  # checked above
            for sample in ros2.samples(poses, clouds):
                publish_ros2(sample)
        self.metrics.child(self.metrics.poses_out, site).inc(len(docs))
        with self._history_lock:
            self._history.extend(stored)
        self._tell(site, docs)

    def mirror(
        self, site: str, key: str, payload: bytes, is_foreign: Callable[[str, str], bool]
    ) -> None:
        """Keep, store and hand to the listeners a pose another instance published
        (``is_foreign(entity, estimator)``: whether another instance runs it)."""
        pose = wire.decode_pose(payload, max_bytes=self._max_payload_bytes)
        if pose.site != site or key != pose_key(site, pose.entity_id):
            raise wire.WireError(wire.DropReason.KEY_MISMATCH, f"{key}: pose of {pose.entity_id}")
        if not is_foreign(pose.entity_id, pose.estimator):
            raise wire.WireError(
                wire.DropReason.OTHER_INSTANCE,
                f"{pose.entity_id} is estimated here too: shard_readers overlap",
            )
        latest = self._latest.get(site)
        if latest is None:
            raise wire.WireError(wire.DropReason.UNKNOWN_SITE, site)
        held = latest.get(pose.entity_id)
        if held is not None and pose.t_update <= held["t_update"]:  # a replayed, older pose
            raise wire.WireError(
                wire.DropReason.OUT_OF_ORDER,
                f"{key}: t_update {pose.t_update:.3f} not after the held {held['t_update']:.3f}",
            )
        doc = EncodedPose(pose.model_dump(mode="json"), payload)
        latest[pose.entity_id] = doc
        self.metrics.child(self.metrics.poses_mirrored, site).inc()
        with self._history_lock:
            self._history.append((doc, payload))
        self._tell(site, [doc])

    def _tell(self, site: str, docs: list[PoseDoc]) -> None:
        for listener in list(self._listeners):
            try:
                listener(site, docs)
            except Exception:
                log.exception("pose listener failed")

    def latest_matching(self, selector: str) -> list[tuple[str, bytes]]:
        """(key, payload) of the latest poses whose key intersects ``selector`` (the answer
        of the Zenoh queryable on ``poses/**``)."""
        try:
            sel = zenoh.KeyExpr(selector)
        except Exception:
            return []
        out = []
        for site in sorted(self._latest):
            for doc in list(self._latest.get(site, {}).values()):
                key = pose_key(site, doc["entity_id"])
                if sel.intersects(zenoh.KeyExpr(key)):
                    out.append((key, pose_json(doc)))
        self.metrics.queries.inc()
        return out

    # ------------------------------------------------------------ history

    def flush_history(self) -> None:
        """Write the buffered poses to SQLite; raises what SQLite raises (the poses stay
        buffered, at most ``history_buffer_max``, and are retried at the next flush)."""
        with self._flush_lock:
            with self._history_lock:
                docs = list(self._history)
            if not docs:
                return
            try:
                self.store.append_poses([d for d, _ in docs], encoded=[j for _, j in docs])
            except Exception:
                with self._history_lock:
                    excess = len(self._history) - self._buffer_max
                    if excess > 0:
                        del self._history[:excess]
                        self.metrics.history_dropped.inc(excess)
                raise
            with self._history_lock:
                del self._history[: len(docs)]

    def history(
        self,
        site: str,
        entity_id: str | None,
        *,
        t_from: float | None = None,
        t_to: float | None = None,
        limit: int = 1000,
    ) -> Iterator[list[str]]:
        """Poses of one entity (every entity of the site: None) with
        ``t_from <= t_update <= t_to``, oldest first, the newest
        ``limit``: the stored ones and those still buffered (a read writes nothing), as their
        JSON texts, a chunk at a time (``Store.history_json``: the stored window is fixed at
        the call, so a flush meanwhile neither adds nor repeats a pose)."""
        with self._flush_lock:
            with self._history_lock:
                buffered = [
                    j.decode()
                    for d, j in self._history
                    if d["site"] == site
                    and (entity_id is None or d["entity_id"] == entity_id)
                    and (t_from is None or d["t_update"] >= t_from)
                    and (t_to is None or d["t_update"] <= t_to)
                ][-limit:]
            stored = (
                self.store.history_json(
                    site, entity_id, t_from=t_from, t_to=t_to, limit=limit - len(buffered)
                )
                if len(buffered) < limit
                else iter(())
            )
        return itertools.chain(stored, [buffered] if buffered else [])

    def drop_site_history(self, site: str) -> None:
        """Forget the buffered poses of a deleted site."""
        with self._history_lock:
            self._history = [(d, j) for d, j in self._history if d["site"] != site]
