"""The engine: schedules the estimation layer's feeders (queues, workers, shedding, hot swap).

Threads (none of them the asyncio loop):

- Zenoh callbacks call :meth:`Engine.submit` which only puts the raw payload on a bounded
  ingress queue (full: dropped and counted as ``queue_full``).
- One dispatcher thread decodes and checks payloads (drop reasons of :mod:`rfidloc.wire`),
  and routes each round or odometry message to the feeders the site's plug-ins name
  (:mod:`rfidloc.estimation`).
- Each slot (one feeder) has its own bounded FIFO; ``workers`` threads take ready slots from
  a shared queue, so one slot is processed by one thread at a time (order per entity) while
  different entities run in parallel. The estimates a batch changed go to
  :mod:`rfidloc.service.publication`.
- A housekeeping thread flushes pose history to SQLite, closes idle sampling periods,
  writes estimator snapshots every ``snapshot_interval_s`` and prunes history.

Sharding (:mod:`rfidloc.service.sharding`): several instances split a site's estimators by
the readers that feed them; each ingests only its readers' and robots' keys
(:meth:`Engine.accepts`). An instance with ``mirror_poses`` also keeps, serves and stores
the poses the others publish (channel ``poses``), so one API instance answers for the site.
"""

from __future__ import annotations

import logging
import queue
import sqlite3
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field

from rfidloc import ros2, wire
from rfidloc.busauth import input_source
from rfidloc.estimation import (
    ESTIMATORS,
    ActionNotSupported,
    Feeder,
    Output,
    Resources,
    build_feeders,
    feeders_by_antenna,
    feeders_by_robot,
    resolve_site,
)
from rfidloc.service import sharding
from rfidloc.service.fairq import FairQueue
from rfidloc.service.metrics import Metrics, RateLimitedLog
from rfidloc.service.publication import PoseDoc, PoseListener, Publication
from rfidloc.service.storage import Store
from rfidloc.site_budget import check_budget
from rfidloc.sites import Site

log = logging.getLogger(__name__)

R = TypeVar("R")

Channel = Literal["reads", "odom", "tick"]
"""What a queued job applies: read rounds, odometry, or the housekeeping tick that closes
an idle sampling period or sweep (its failures are counted under its own channel)."""

DISPATCH_BATCH = 64
"""Payloads the dispatcher takes off the ingress queue at a time (one lock for them)."""

Job = Callable[[Feeder[Any]], set[str]]
"""One queued update of a feeder; returns the entity ids whose estimate changed."""


class EngineSettings(BaseModel):
    """The engine's settings; :class:`rfidloc.service.settings.ServiceSettings` is one
    (it adds the HTTP, Zenoh and API settings), so every field has one definition."""

    model_config = ConfigDict(extra="forbid")

    ingress_max: int = Field(
        10_000,
        ge=1,
        description="payloads waiting to be decoded, a tenth of them at most from one key "
        "(keys are served in turn; a robot's odometry and its readers' reads are one lane, "
        "in arrival order)",
    )
    slot_queue_max: int = Field(1_000, ge=1, description="jobs waiting per estimator")
    slot_queue_age_s: float = Field(
        2.0,
        ge=0,
        description="queued work older than this is shed, counted (0: off); not on clock: "
        "replay sites, which a replay paces on the service's progress",
    )
    """Queued work older than this is dropped (``queue_full``, by channel): a payload that
    waited longer in the ingress queue, and an entity's queued jobs when new work arrives or a
    worker takes them, so an overloaded service's backlog (and read-to-pose latency) is
    bounded in time, not only by ``ingress_max`` payloads and ``slot_queue_max`` jobs.
    Odometry is shed too (else an overloaded robot's backlog grows by its odometry rate for
    ever): the MCL then relocalises from the tags it detects (eq. 4), as after a kidnapping."""
    workers: int = Field(2, ge=1, le=64, description="estimator worker threads")
    site_max_bytes: int = Field(
        2 * 1024**3,
        ge=0,
        description="estimated memory one site may take (its floor and object tags, its "
        "estimators' particles; rfidloc.site_budget); a larger site document is refused "
        "naming its largest field (0: off)",
    )
    ingest_key_rate_per_s: float = Field(
        500.0,
        ge=0,
        description="Zenoh payloads a second per reads/odom key, bursts of twice that; the "
        "excess is dropped before decoding, counted rate_limited (0: off)",
    )
    ingest_key_bytes_per_s: int = Field(
        2 * 1024 * 1024,
        ge=0,
        description="Zenoh payload bytes a second per reads/odom key, bursts of twice that (at "
        "least max_payload_bytes); the excess is dropped before decoding, counted "
        "rate_limited (0: off)",
    )
    ingest_key_messages_per_s: float = Field(
        5000.0,
        ge=0,
        description="rounds or odometry messages a second per reads/odom key (a batch counts "
        "each), bursts of twice that; the excess is dropped after decoding, each counted "
        "rate_limited (0: off). Sites with clock: replay are not limited",
    )
    max_payload_bytes: int = Field(wire.DEFAULT_MAX_PAYLOAD_BYTES, ge=1)
    max_age_s: float = Field(60.0, ge=0, description="older rounds are stale (0: off)")
    max_future_s: float = Field(5.0, ge=0, description="rounds further ahead are future")
    order_max_seq_jump: int = Field(
        wire.DEFAULT_MAX_SEQ_JUMP,
        ge=1,
        description="a seq further ahead of a source's last is a jump (seq_jump), accepted only "
        "once order_restart_confirm messages in a row continue it",
    )
    order_restart_confirm: int = Field(
        wire.DEFAULT_RESTART_CONFIRM,
        ge=1,
        description="consecutive messages that must continue a new seq (a jump, or a seq that "
        "went back) before the source counts as restarted",
    )
    order_time_slack_s: float = Field(
        wire.DEFAULT_TIME_SLACK_S,
        ge=0,
        description="a next seq whose t is this much older than the last accepted is out of "
        "order (time wins over seq)",
    )
    snapshot_interval_s: float = Field(30.0, ge=0, description="0: only at shutdown")
    history_retention_s: float = Field(7 * 24 * 3600.0, gt=0)
    history_flush_s: float = Field(0.5, gt=0, description="pose history written this often")
    history_prune_interval_s: float = Field(
        60.0, gt=0, description="history older than the retention deleted this often"
    )
    history_buffer_max: int = Field(
        200_000, ge=1, description="poses kept in memory while SQLite writes fail"
    )
    max_batch: int = Field(64, ge=1, description="queued updates coalesced into one estimate")
    seed: int = 0
    shard_readers: list[str] = Field(
        default_factory=lambda: list(sharding.ALL),
        description="readers (fnmatch globs) whose estimators this instance runs; an "
        "estimator is its when the first (sorted) reader feeding it matches; [] for none",
    )
    mirror_poses: bool = Field(
        False, description="also keep, serve and store the poses other instances publish"
    )

    @property
    def sharded(self) -> bool:
        """True unless this instance runs every estimator (``shard_readers == ["*"]``)."""
        return tuple(self.shard_readers) != sharding.ALL


@dataclass
class Slot:
    """One feeder with its ordered, bounded work queue."""

    site: str
    feeder: Feeder[Any]
    pending: deque[tuple[float, Channel, Job]] = field(default_factory=deque)
    """(monotonic enqueue time, channel, job), oldest first."""
    scheduled: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)
    run_lock: threading.Lock = field(default_factory=threading.Lock)
    active: bool = True
    last_input: float = field(default_factory=time.monotonic)
    """Monotonic time of the last round or odometry job run (the idle tick's reference)."""
    last_update: dict[str, float] = field(default_factory=dict)
    """Feeder entity id -> wall time of its last counted update."""
    replay: bool = False
    """Its site has ``clock: replay``: a replay paces itself on the service's progress, so
    its queued work is not shed for its age, every update is published (none folded) and
    open periods close when the replay ends (:meth:`Engine.close_site`), not on the wall
    clock's idle timer; as :class:`rfidloc.estimation.offline.OfflineRun` runs a log."""


@dataclass
class SiteRuntime:
    """A loaded site: its document, its slots and how rounds and odometry reach them."""

    site: Site
    slots: dict[tuple[str, str], Slot]
    share: sharding.Share
    antenna_slots: dict[tuple[str, int], list[Slot]] = field(default_factory=dict)
    ingest_keys: frozenset[str] = frozenset()
    """The reads keys of its readers and odom keys of its robots (others: not decoded)."""
    lanes: dict[str, str] = field(default_factory=dict)
    """Ingest key -> its lane in the ingress queue: a robot's odometry and the reads of the
    readers it carries share the robot's lane (kept in arrival order); any other key is a
    lane of its own."""
    limited_keys: frozenset[str] = frozenset()
    """Those of :attr:`ingest_keys` under the per-key ingest limits (all, but for a site
    loaded to replay a log as fast as it can be published: none)."""
    robot_slots: dict[str, list[Slot]] = field(default_factory=dict)
    robot_ids: frozenset[str] = frozenset()
    """The site's robots (a set: odometry is checked against it per message)."""
    needs_power: set[tuple[str, int]] = field(default_factory=set)
    reader_keys: dict[str, tuple[str, str]] = field(default_factory=dict)
    """Reader -> its reads key and its order guard source."""
    robot_keys: dict[str, tuple[str, str]] = field(default_factory=dict)
    """Robot -> its odom key and its order guard source."""

    def __post_init__(self) -> None:
        slot_of = {id(s.feeder): s for s in self.slots.values()}
        feeders = [s.feeder for s in self.slots.values()]
        self.antenna_slots = {
            key: [slot_of[id(f)] for f in fs]
            for key, fs in feeders_by_antenna(self.site, feeders).items()
        }
        self.robot_slots = {
            robot: [slot_of[id(f)] for f in fs]
            for robot, fs in feeders_by_robot(self.site, feeders).items()
        }
        self.needs_power = {
            key
            for key in self.antenna_slots
            if any(p.needs_tx_power(self.site, *key) for p in ESTIMATORS.values())
        }
        self.robot_ids = frozenset(r.id for r in self.site.robots)
        name = self.site.name
        self.reader_keys = {
            r.id: (wire.reads_key(name, r.id), f"{name}/reader/{r.id}") for r in self.site.readers
        }
        self.robot_keys = {
            r.id: (wire.odom_key(name, r.id), f"{name}/odom/{r.id}") for r in self.site.robots
        }
        self.ingest_keys = frozenset(
            [wire.reads_key(name, r.id) for r in self.site.readers]
            + [wire.odom_key(name, r.id) for r in self.site.robots]
        )
        if self.site.clock == "wall":
            self.limited_keys = self.ingest_keys
        self.lanes = {wire.odom_key(name, r.id): f"{name}/robot/{r.id}" for r in self.site.robots}
        self.lanes |= {
            wire.reads_key(name, r.id): f"{name}/robot/{r.robot}"
            for r in self.site.readers
            if r.robot is not None
        }

    def slots_of(self, entity_id: str, kind: str | None = None) -> list[Slot]:
        """This instance's slots of ``entity_id`` (a robot, object or ``robot/tags/EPC``)
        running ``kind`` (else any), a robot's own pose before its tags."""
        found = [
            s
            for (k, ent), s in self.slots.items()
            if (ent == entity_id or s.feeder.owns(entity_id)) and kind in (None, k)
        ]
        found.sort(key=lambda s: (s.feeder.entity_kind == "tag", s.feeder.kind))
        return found

    def is_foreign(self, entity_id: str, kind: str | None = None) -> bool:
        """Whether another instance runs an estimator (``kind``, else any) of ``entity_id``."""
        return self.share.is_foreign(entity_id, kind)

    @property
    def foreign_keys(self) -> frozenset[str]:
        """Ingest keys feeding none of this instance's estimators."""
        return self.share.foreign_keys


class _Tally:
    """What one take of the dispatcher (or one :meth:`Engine.ingest`) counts and queues,
    applied once at its end (:meth:`Engine._settle`): drops by (channel, reason), the
    received counters by site, and each slot's new jobs in their order."""

    __slots__ = ("drops", "jobs", "received")

    def __init__(self) -> None:
        self.drops: dict[tuple[str, wire.DropReason], list[Any]] = {}
        """(channel, reason) -> [count, first detail]"""
        self.received: dict[tuple[str, str], int] = {}
        """(counter: rounds, reads or odometry, site) -> count"""
        self.jobs: dict[int, tuple[Slot, list[tuple[Channel, Job]]]] = {}

    def drop(self, channel: str, reason: wire.DropReason, detail: str) -> None:
        held = self.drops.get((channel, reason))
        if held is None:
            self.drops[(channel, reason)] = [1, detail]
        else:
            held[0] += 1

    def count(self, counter: str, site: str, n: int) -> None:
        self.received[(counter, site)] = self.received.get((counter, site), 0) + n

    def queue(self, slot: Slot, channel: Channel, job: Job) -> None:
        held = self.jobs.get(id(slot))
        if held is None:
            self.jobs[id(slot)] = (slot, [(channel, job)])
        else:
            held[1].append((channel, job))


class Engine:
    """Owns the sites' feeders; thread-safe; see the module docstring for the threads."""

    def __init__(
        self,
        settings: EngineSettings,
        store: Store,
        metrics: Metrics,
        publish: Callable[[str, bytes], bool] | None = None,
        instance: str = "service",
    ) -> None:
        self.settings = settings
        self.store = store
        self.metrics = metrics
        self.instance = instance
        self.publication = Publication(
            store,
            metrics,
            self._drop,
            history_buffer_max=settings.history_buffer_max,
            max_payload_bytes=settings.max_payload_bytes,
        )
        if publish is not None:
            self.publication.set_publisher(publish)
        self._sites: dict[str, SiteRuntime] = {}
        self._sites_lock = threading.RLock()
        self._ingress: FairQueue[tuple[str, str, bytes, float]] = FairQueue(
            settings.ingress_max, max(1, settings.ingress_max // 10)
        )
        self._ready: queue.Queue[Slot | None] = queue.Queue()
        self._guard = wire.OrderGuard(
            max_age_s=settings.max_age_s,
            max_future_s=settings.max_future_s,
            max_seq_jump=settings.order_max_seq_jump,
            restart_confirm=settings.order_restart_confirm,
            time_slack_s=settings.order_time_slack_s,
        )
        self._guard_lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._rate_log = RateLimitedLog(log)
        self._pending_total = 0
        self._resources = Resources()
        self._count_lock = threading.Lock()
        self._foreign_keys: frozenset[str] = frozenset()
        self._ingest_keys: frozenset[str] = frozenset()
        self._lanes: dict[str, str] = {}
        self._parsed: dict[str, wire.ParsedKey] = {}
        """Parsed ingest keys of the loaded sites (:meth:`ingest`)."""
        self._replay_keys: frozenset[str] = frozenset()
        self._limits = _KeyLimits(settings)
        self._received = {
            "rounds": metrics.rounds_in,
            "reads": metrics.reads_in,
            "odometry": metrics.odometry_in,
        }
        self._ros2_inputs: dict[str, tuple[str, ros2.Input]] = {}  # key -> site, input
        self._ros2_odom: dict[tuple[str, str], ros2.OdomTrack] = {}
        self.on_site_change: Callable[[str, bool], None] | None = None
        self.storage_error: str | None = None
        metrics.track_queue("ingress", lambda: float(self._ingress.qsize()))
        metrics.track_queue("entities", lambda: float(self._pending_total))

    # ------------------------------------------------------------ life cycle

    def set_publisher(
        self, publish: Callable[[str, bytes], bool], *, own_thread: bool = False
    ) -> None:
        """Where pose messages go (the bus); ``own_thread``: put by a publishing thread,
        not by the estimator worker that computed them (:meth:`Publication.set_publisher`)."""
        self.publication.set_publisher(publish, own_thread=own_thread)

    def add_listener(self, listener: PoseListener) -> None:
        """Call ``listener(site, poses)`` with every batch of new poses."""
        self.publication.add_listener(listener)

    def start(self, extra_sites: Iterable[Site] = ()) -> None:
        """Resume the stored sites, load ``extra_sites`` (start-up files), start the threads.

        A start-up file replaces the stored site of the same name; estimators whose config
        did not change still resume from their snapshots.
        """
        for name, doc in self.store.sites().items():
            try:
                self.put_site(Site.model_validate(doc), persist=False)
            except Exception:
                log.exception("stored site %s no longer validates; skipped", name)
        if self.store.open_error is not None:
            self._storage_failed("open", RuntimeError(self.store.open_error))
        for site in extra_sites:
            self.put_site(site, persist=False)
            try:  # a full disk: the file's site runs in memory (said on /ready)
                self.store.put_site(site.name, site.model_dump(mode="json"))
            except sqlite3.Error as exc:
                self._storage_failed("sites", exc)
        self._threads = [threading.Thread(target=self._dispatch, name="rfidloc-dispatch")]
        self._threads += [
            threading.Thread(target=self._work, name=f"rfidloc-worker-{i}")
            for i in range(self.settings.workers)
        ]
        self._threads.append(threading.Thread(target=self._housekeep, name="rfidloc-housekeep"))
        for th in self._threads:
            th.daemon = True
            th.start()

    @property
    def running(self) -> bool:
        """True while the threads run."""
        return bool(self._threads) and not self._stop.is_set()

    def stop(self) -> None:
        """Drain, stop the threads, flush history and write final snapshots."""
        if self._stop.is_set():
            return
        if self._threads:
            self.drain(timeout=5.0)
        self._stop.set()
        self._ingress.put_stop()
        for _ in range(self.settings.workers):
            self._ready.put(None)
        for th in self._threads:
            th.join(timeout=5.0)
        self.publication.close()  # what waits is put before the bus closes
        self.flush_history()
        try:
            self.snapshot_all()
        except sqlite3.Error as exc:  # a full or read-only disk: the last state is lost
            self._storage_failed("snapshots", exc)

    def drain(self, timeout: float = 5.0) -> bool:
        """Wait until every queued item has been processed (True) or ``timeout`` passed."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if (
                self._ingress.unfinished_tasks == 0
                and self._pending_total == 0
                and self.publication.publishing_idle
            ):
                return True
            time.sleep(0.005)
        return False

    # ------------------------------------------------------------ sites

    def put_site(self, site: Site, *, persist: bool = True) -> bool:
        """Load or replace a site; estimators resume from snapshots whose config matches.

        Replacing a live site loses no update: the new slots are held (they queue but do
        not run) while the old slots finish their queues, then every estimator whose config
        did not change takes over the old one's live state and the held queues start.
        Returns True if the site is new. Raises ValueError (naming the field) when an
        estimator's config does not validate.
        """
        resolved = resolve_site(site)
        check_budget(site, resolved, self.settings.site_max_bytes)
        share = sharding.share(site, resolved, self.settings.shard_readers)
        feeders = build_feeders(share.specs, seed=self.settings.seed, resources=self._resources)
        slots = {
            (f.kind, f.entity_id): Slot(  # held until resumed
                site.name, f, scheduled=True, replay=site.clock == "replay"
            )
            for f in feeders
        }
        runtime = SiteRuntime(site, slots, share)
        if persist:
            self.store.put_site(site.name, site.model_dump(mode="json"))
        with self._sites_lock:
            old = self._sites.get(site.name)
            self._sites[site.name] = runtime  # new rounds now queue on the held slots
            self._refresh_foreign_keys()
        snaps = self.store.snapshots(site.name)
        if old is not None:
            for slot in old.slots.values():
                slot.active = False
                self._wait_idle(slot)
                with slot.run_lock:  # live state beats the last stored snapshot
                    snaps[slot.feeder.key] = (slot.feeder.fingerprint, slot.feeder.snapshot())
        resumed: list[Feeder[Any]] = []
        for feeder in feeders:
            stored = snaps.get(feeder.key)
            if stored is not None and stored[0] == feeder.fingerprint:
                try:
                    feeder.restore(stored[1])
                    resumed.append(feeder)
                    self.metrics.restored.inc()
                except Exception:
                    log.exception(
                        "snapshot of %s/%s unusable; starting fresh", site.name, feeder.key
                    )
        self.flush_history()
        poses = {p["entity_id"]: p for p in self.store.latest_poses(site.name)}
        poses |= self.publication.latest(site.name)  # the live ones are newer
        self.publication.replace_site(
            site.name,
            [  # the latest poses of the estimators that resumed
                p
                for eid, p in poses.items()
                if any(f.owns(eid) for f in resumed)
                or (self.settings.mirror_poses and share.is_foreign(eid, p["estimator"]))
            ],
        )
        for slot in slots.values():
            with slot.lock:
                slot.scheduled = bool(slot.pending)
            if slot.scheduled:
                self._ready.put(slot)
        self._put_ros2(runtime)
        if self.on_site_change is not None:
            self.on_site_change(site.name, True)
        return old is None

    def _put_ros2(self, runtime: SiteRuntime) -> None:
        """Publish the site's ``ros2:`` entities and take its ROS inputs (replacing those of
        the site it replaces). Sharded, each instance is a node of its own (named after its
        instance id) owning the entities it estimates: their publishers and inputs."""
        site, node, owned = runtime.site, "", None
        if self.settings.sharded and site.ros2 is not None:
            node = ros2.shard_node(site.ros2.node, self.instance)
            owned = frozenset(e.id for e in site.ros2.entities if runtime.slots_of(e.id))
        side = self.publication.put_site_ros2(site, node, owned)
        inputs = {} if side is None else side.inputs()
        with self._sites_lock:
            self._ros2_inputs = {
                k: v for k, v in self._ros2_inputs.items() if v[0] != site.name
            } | {k: (site.name, inp) for k, inp in inputs.items()}
            for key in [k for k in self._ros2_odom if k[0] == site.name]:
                del self._ros2_odom[key]
            self._refresh_foreign_keys()

    def _wait_idle(self, slot: Slot, timeout: float = 10.0) -> None:
        """Wait until a slot's queue is empty and no worker runs it (if workers run)."""
        deadline = time.monotonic() + timeout
        while self.running and time.monotonic() < deadline:
            with slot.lock:
                if not slot.pending and not slot.scheduled:
                    return
            time.sleep(0.002)

    def delete_site(self, name: str) -> bool:
        """Forget a site, its history and snapshots; False if unknown."""
        with self._sites_lock:
            runtime = self._sites.pop(name, None)
            self._refresh_foreign_keys()
        if runtime is None:
            return False
        for slot in runtime.slots.values():
            slot.active = False
        with self._guard_lock:
            self._guard.forget(f"{name}/")
        self.publication.forget_site(name)
        self.publication.drop_site_history(name)
        with self._sites_lock:
            self._ros2_inputs = {k: v for k, v in self._ros2_inputs.items() if v[0] != name}
            for key in [k for k in self._ros2_odom if k[0] == name]:
                del self._ros2_odom[key]
            self._refresh_foreign_keys()
        self.store.delete_site(name)
        if self.on_site_change is not None:
            self.on_site_change(name, False)
        return True

    def _refresh_foreign_keys(self) -> None:
        self._foreign_keys = frozenset().union(*(r.foreign_keys for r in self._sites.values()))
        self._ingest_keys = frozenset().union(*(r.ingest_keys for r in self._sites.values()))
        self._parsed = {}  # parsed again on their next payload
        self._lanes = {k: v for r in self._sites.values() for k, v in r.lanes.items()}
        self._replay_keys = frozenset().union(
            *(r.ingest_keys for r in self._sites.values() if r.site.clock == "replay")
        )
        # a robot's ROS inputs share its lane (its odometry keeps its place among its reads)
        self._lanes |= {k: f"{s}/robot/{inp.robot_id}" for k, (s, inp) in self._ros2_inputs.items()}
        self._limits.keep(
            frozenset().union(*(r.limited_keys for r in self._sites.values()))
            | frozenset(self._ros2_inputs)
        )

    def signers(self, key: str) -> list[str]:
        """The sources whose key may sign a message on the reads or odometry ``key``: the
        reader or robot it names, and the robot carrying that reader (one process on a robot
        usually bridges both; :mod:`rfidloc.busauth`). Called on the ingest thread."""
        return [s for s in dict.fromkeys((input_source(key), self._lanes.get(key))) if s]

    def accepts(self, key: str) -> bool:
        """Whether a payload on ``key`` is this instance's to ingest: False only for the
        reads of a reader and the odometry of a robot that feed none of its estimators
        (another instance's, ``shard_readers``); called on Zenoh threads, so cheap."""
        return key not in self._foreign_keys

    def site(self, name: str) -> SiteRuntime | None:
        """The runtime of a loaded site."""
        with self._sites_lock:
            return self._sites.get(name)

    def site_names(self) -> list[str]:
        """Loaded sites, sorted."""
        with self._sites_lock:
            return sorted(self._sites)

    # ------------------------------------------------------------ ingress

    def submit(self, channel: str, key: str, payload: bytes) -> None:
        """Hand a raw payload on (called on Zenoh threads; never blocks). A reads or odom
        payload on a key of no loaded site's reader or robot is dropped without decoding,
        and so is one over its key's payload or byte rate (:class:`_KeyLimits`)."""
        self.metrics.child(self.metrics.payloads_in, channel, "zenoh").inc()
        if self._admits(channel, key, payload):
            try:
                lane = self._lanes.get(key, key)
                self._ingress.put_nowait(lane, (channel, key, payload, time.monotonic()))
            except queue.Full:
                self._drop(channel, wire.DropReason.QUEUE_FULL, "ingress queue full")

    def submit_many(self, items: list[tuple[str, str, bytes]]) -> None:
        """:meth:`submit` of each ``(channel, key, payload)``, in order, the queueing under one
        lock (the bus's ingest thread hands on what one drain of its channel took)."""
        counts: dict[str, int] = {}
        lanes = self._lanes
        now = time.monotonic()
        admitted = []
        tally = _Tally()
        known = self._ingest_keys
        limited = []
        for channel, key, payload in items:
            counts[channel] = counts.get(channel, 0) + 1
            if channel in wire.INGEST_CHANNELS and key not in known:
                tally.drop(channel, _unknown_key_reason(key, self._sites), key)
            elif channel in wire.INGEST_CHANNELS or channel == "ros2":
                limited.append((channel, key, payload))
            else:
                admitted.append((lanes.get(key, key), (channel, key, payload, now)))
        passed = self._limits.take_payloads([(k, len(p)) for _, k, p in limited])
        for (channel, key, payload), ok in zip(limited, passed, strict=True):
            if ok:
                admitted.append((lanes.get(key, key), (channel, key, payload, now)))
            else:
                tally.drop(channel, wire.DropReason.RATE_LIMITED, f"{key} over its rate")
        for channel, n in counts.items():
            self.metrics.child(self.metrics.payloads_in, channel, "zenoh").inc(n)
        self._settle(tally)
        refused: dict[str, int] = {}
        for channel, _, _, _ in self._ingress.put_many(admitted):
            refused[channel] = refused.get(channel, 0) + 1
        for channel, n in refused.items():  # one count and one log line per channel
            self._drop(channel, wire.DropReason.QUEUE_FULL, "ingress queue full", n)

    def _admits(self, channel: str, key: str, payload: bytes) -> bool:
        """Whether a raw payload may wait for decoding (else it is counted as dropped)."""
        if channel in wire.INGEST_CHANNELS:
            if key not in self._ingest_keys:
                self._drop(channel, _unknown_key_reason(key, self._sites), key)
                return False
            if not self._limits.take(key, payloads=1, n_bytes=len(payload)):
                self._drop(channel, wire.DropReason.RATE_LIMITED, f"{key} over its rate")
                return False
        elif channel == "ros2" and not self._limits.take(key, payloads=1, n_bytes=len(payload)):
            self._drop(channel, wire.DropReason.RATE_LIMITED, f"{key} over its rate")
            return False
        return True

    def _drop(self, channel: str, reason: wire.DropReason, detail: str, n: int = 1) -> None:
        """Count ``n`` dropped items of ``channel`` (one counter update, one rate-limited log)."""
        self.metrics.child(self.metrics.dropped, channel, reason.value).inc(n)
        self._rate_log.warning(
            f"{channel}:{reason}", "dropped %s (%s): %s", channel, reason, detail
        )

    def _dispatch(self) -> None:
        while True:
            items = self._ingress.get_many(DISPATCH_BATCH)  # one lock for a batch
            if items is None:
                self._ingress.task_done()  # the stop
                return
            try:
                self.dispatch_batch(items)
            finally:
                self._ingress.task_done(len(items))

    def dispatch_batch(self, items: list[tuple[str, str, bytes, float]]) -> None:
        """The dispatcher's work on one take of ``(channel, key, payload, queued_at)``: each
        payload decoded, checked and routed as :meth:`ingest` does, the counters, drops and
        each estimator's new jobs applied once for the take (:class:`_Tally`)."""
        max_age = self.settings.slot_queue_age_s
        now = time.monotonic()
        tally = _Tally()
        try:
            for channel, key, payload, queued_at in items:
                try:
                    stale = max_age > 0 and now - queued_at > max_age
                    if stale and key not in self._replay_keys:
                        reason, detail = wire.DropReason.QUEUE_FULL, f"queued > {max_age}s"
                        tally.drop(channel, reason, f"ingress {detail}")
                        continue
                    self._ingest(channel, key, payload, tally)
                except wire.WireError as exc:
                    tally.drop(channel, exc.reason, exc.detail)
                except Exception as exc:  # never let one payload stop ingestion
                    log.exception("unexpected error on %s", key)
                    tally.drop(channel, wire.DropReason.INVALID_FIELD, repr(exc))
        finally:
            self._settle(tally)

    def _settle(self, tally: _Tally) -> None:
        """Apply what a take counted and queued (:class:`_Tally`)."""
        m = self.metrics
        for (counter, site), n in tally.received.items():
            m.child(self._received[counter], site).inc(n)
        for slot, jobs in tally.jobs.values():
            self._enqueue_many(slot, jobs, tally)
        for (channel, reason), (n, detail) in tally.drops.items():
            self._drop(channel, reason, detail, n)

    def ingest(self, channel: str, key: str, payload: bytes) -> list[tuple[int, wire.WireError]]:
        """Decode, check and route one payload; whole-payload problems raise ``WireError``.

        Returns the per-message drops (already counted), e.g. one out-of-order round in a
        batch whose other rounds were accepted.
        """
        tally = _Tally()
        try:
            return self._ingest(channel, key, payload, tally)
        finally:
            self._settle(tally)

    def _ingest(
        self, channel: str, key: str, payload: bytes, tally: _Tally
    ) -> list[tuple[int, wire.WireError]]:
        """:meth:`ingest`, counting and queueing into ``tally``."""
        if channel == "ros2":
            return self.ingest_ros2(key, payload)
        parsed = self._parsed.get(key)
        if parsed is None:
            parsed = wire.parse_key(key)
            if key in self._ingest_keys:  # a loaded site's key: parsed once
                self._parsed[key] = parsed
        runtime = self._sites.get(parsed.site)  # one read of the table: no lock needed
        if channel == "reads":
            rounds = wire.decode_queued_reads(
                payload, reader_id=parsed.entity, max_bytes=self.settings.max_payload_bytes
            )
            if runtime is None:
                raise wire.WireError(wire.DropReason.UNKNOWN_SITE, parsed.site)
            return self.accept_rounds(runtime, rounds, batch=wire.is_batch(payload), tally=tally)
        if channel == "odom":
            msgs = wire.decode_queued_odometry(
                payload, robot_id=parsed.entity, max_bytes=self.settings.max_payload_bytes
            )
            if runtime is None:
                raise wire.WireError(wire.DropReason.UNKNOWN_SITE, parsed.site)
            return self.accept_odometry(runtime, msgs, tally=tally)
        if channel == "alive":
            self.reader_alive(parsed)
            return []
        if channel == "poses" and self.settings.mirror_poses:
            if runtime is None:
                raise wire.WireError(wire.DropReason.UNKNOWN_SITE, parsed.site)
            self.publication.mirror(runtime.site.name, key, payload, runtime.is_foreign)
            return []
        raise wire.WireError(wire.DropReason.BAD_KEY, f"channel {channel!r} is not ingested")

    def ingest_ros2(self, key: str, payload: bytes) -> list[tuple[int, wire.WireError]]:
        """A ROS 2 message on a site's input key: a robot's ``nav_msgs/msg/Odometry`` as its
        odometry (checked as the project's), or a ``PoseWithCovarianceStamped`` on its
        ``initialpose`` as the initial-pose action of each of its estimators that takes one."""
        found = self._ros2_inputs.get(key)
        runtime = self.site(found[0]) if found is not None else None
        if found is None or runtime is None or runtime.site.ros2 is None:
            raise wire.WireError(wire.DropReason.BAD_KEY, f"{key}: no site takes it")
        if len(payload) > self.settings.max_payload_bytes:
            raise wire.WireError(wire.DropReason.OVERSIZED, f"{key}: {len(payload)} bytes")
        site, inp = found
        try:
            pose = ros2.decode_pose(runtime.site.ros2.ros_distro, payload, inp.msgtype)
        except ValueError as exc:
            raise wire.WireError(wire.DropReason.INVALID_FIELD, f"{key}: {exc}") from None
        if inp.what == "odom":
            with self._sites_lock:
                track = self._ros2_odom.setdefault(
                    (site, inp.robot_id), ros2.OdomTrack(inp.robot_id)
                )
            msg = track.step(pose)
            return [] if msg is None else self.accept_odometry(runtime, [msg])
        if pose.frame and pose.frame != runtime.site.ros2.map_frame:
            raise wire.WireError(
                wire.DropReason.INVALID_FIELD,
                f"{key}: frame {pose.frame!r} is not the site's {runtime.site.ros2.map_frame!r}",
            )
        std = [max(pose.cov[i][i], 0.0) ** 0.5 for i in range(3)]
        given = std if all(s > 0 for s in std) else None
        for slot in runtime.robot_slots.get(inp.robot_id, ()):
            try:
                self.run_action(
                    site,
                    slot.feeder.kind,
                    slot.feeder.entity_id,
                    lambda f: f.initial_pose(pose.x, pose.y, pose.theta, given),
                )
            except ActionNotSupported:
                continue  # e.g. the robot's tag filter: the pose is its MCL's
            except ValueError as exc:  # e.g. off the floor map
                self._drop("ros2", wire.DropReason.INVALID_FIELD, f"{key}: {exc}")
        return []

    def reader_alive(self, parsed: wire.ParsedKey) -> None:
        """A reader's liveliness token appeared: the emulator or bridge (re)started, so its
        seq (and that of the robot carrying it) may start over; forget their last seq."""
        if parsed.entity != "reader" or not parsed.rest:
            return
        runtime = self.site(parsed.site)
        reader = runtime.site.reader(parsed.rest) if runtime is not None else None
        sources = [f"{parsed.site}/reader/{parsed.rest}"]
        if reader is not None and reader.robot is not None:
            sources.append(f"{parsed.site}/odom/{reader.robot}")
        with self._guard_lock:
            known = [src for src in sources if self._guard.last_seq(src) is not None]
            for src in sources:
                self._guard.forget_source(src)
        if known:
            self.metrics.source_restarts.labels(site=parsed.site, detected_by="liveliness").inc()

    def accept_rounds(
        self,
        runtime: SiteRuntime,
        rounds: Sequence[wire.ReadRound | wire.QueuedRound],
        *,
        batch: bool,
        tally: _Tally | None = None,
    ) -> list[tuple[int, wire.WireError]]:
        """Check order and freshness per round, then route the accepted rounds (decoded
        models, or their queued form as :func:`wire.decode_queued_reads` gives it); counted
        and queued into ``tally`` (default: one of its own, applied before returning).
        This runs once per payload: the lookups are hoisted and the locals kept few."""
        own = tally is None
        if tally is None:
            tally = _Tally()
        site = runtime.site
        antenna_slots, reader_keys = runtime.antenna_slots, runtime.reader_keys
        foreign, needs_power = runtime.foreign_keys, runtime.needs_power
        drops: list[tuple[int, wire.WireError]] = []
        granted: dict[str, int] = {}  # reads key -> rounds its message bucket still lets in
        checked: list[tuple[int, wire.QueuedRound, list[Slot], str]] = []
        for i, given in enumerate(rounds):
            rnd = given if isinstance(given, wire.QueuedRound) else wire.QueuedRound.of(given)
            reader = rnd.reader_id
            targets = antenna_slots.get((reader, rnd.antenna))
            try:
                if targets is None:
                    if site.reader(reader) is None:
                        raise wire.WireError(wire.DropReason.UNKNOWN_READER, reader)
                    raise wire.WireError(
                        wire.DropReason.UNKNOWN_ANTENNA, f"{reader} port {rnd.antenna}"
                    )
                key, source = reader_keys[reader]  # a known reader: it has an antenna
                if foreign and key in foreign:
                    raise wire.WireError(
                        wire.DropReason.OTHER_INSTANCE,
                        f"reader {reader} feeds another instance's estimators",
                    )
                if rnd.tx_power_dbm is None and (reader, rnd.antenna) in needs_power:
                    raise wire.WireError(
                        wire.DropReason.INVALID_FIELD,
                        f"tx_power_dbm: required for the UHF sweeps of reader {reader}",
                    )
                left = granted.get(key)
                if left is None:  # the key's rounds of this payload from its bucket at once
                    wanted = (
                        1
                        if len(rounds) == 1
                        else sum(1 for r in rounds[i:] if r.reader_id == reader)
                    )
                    left = self._limits.grant(key, wanted)
                if left <= 0:
                    raise wire.WireError(
                        wire.DropReason.RATE_LIMITED, f"reader {reader} over its rate"
                    )
                granted[key] = left - 1
            except wire.WireError as exc:
                tally.drop("reads", exc.reason, exc.detail)
                drops.append((i, exc))
                continue
            checked.append((i, rnd, targets, source))
        if not checked:
            if own:
                self._settle(tally)
            return drops
        n_rounds = n_reads = 0
        by_slot: dict[int, tuple[Slot, list[wire.QueuedRound]]] = {}
        now = time.time()
        replay = site.clock == "replay"
        guard = self._guard
        check = guard.check
        refused = 0
        with self._guard_lock:  # order and freshness: the payload's rounds under one lock
            restarts = guard.restarts
            for i, rnd, targets, source in checked:
                offset = rnd.clock_offset_s  # _clock, inline: this runs per round
                at = now + offset if replay and offset is not None else now
                try:
                    check(source, rnd.seq, rnd.t, at)
                except wire.WireError as exc:
                    drops.append((i, exc))
                    refused += 1
                    continue
                n_rounds += 1
                n_reads += len(rnd.epcs)
                for slot in targets:
                    held = by_slot.get(id(slot))
                    if held is None:
                        by_slot[id(slot)] = (slot, [rnd])
                    else:
                        held[1].append(rnd)
            restarts = guard.restarts - restarts
        if restarts:
            self.metrics.source_restarts.labels(site=site.name, detected_by="confirmed_seq").inc(
                restarts
            )
        if refused:  # some refused by the order guard: counted, then all drops in order
            for _, err in drops[-refused:]:
                tally.drop("reads", err.reason, err.detail)
            drops.sort(key=lambda d: d[0])
        if n_rounds:
            received = tally.received
            name = site.name
            received[("rounds", name)] = received.get(("rounds", name), 0) + n_rounds
            received[("reads", name)] = received.get(("reads", name), 0) + n_reads
            for slot, rs in by_slot.values():
                tally.queue(slot, "reads", _rounds_job(rs, batch))
        if own:
            self._settle(tally)
        return drops

    def accept_odometry(
        self,
        runtime: SiteRuntime,
        msgs: Sequence[wire.Motion],
        *,
        tally: _Tally | None = None,
    ) -> list[tuple[int, wire.WireError]]:
        """Check order and freshness, then hand odometry to every estimator of the robot;
        counted and queued into ``tally`` (as :meth:`accept_rounds`)."""
        own = tally is None
        tally = _Tally() if tally is None else tally
        site = runtime.site
        drops: list[tuple[int, wire.WireError]] = []
        now = time.time()
        accepted = 0
        for i, msg in enumerate(msgs):
            try:
                known = runtime.robot_keys.get(msg.robot_id)
                if known is None:
                    raise wire.WireError(wire.DropReason.UNKNOWN_ROBOT, msg.robot_id)
                key, source = known
                if key in runtime.foreign_keys:
                    raise wire.WireError(
                        wire.DropReason.OTHER_INSTANCE,
                        f"robot {msg.robot_id}: another instance runs its estimators",
                    )
                if self._limits.grant(key, 1) < 1:
                    raise wire.WireError(
                        wire.DropReason.RATE_LIMITED, f"robot {msg.robot_id} over its rate"
                    )
                at = _clock(site, msg, now)
                self._check_order(site.name, source, msg.seq, msg.t, at)
            except wire.WireError as exc:
                tally.drop("odom", exc.reason, exc.detail)
                drops.append((i, exc))
                continue
            accepted += 1
            for slot in runtime.robot_slots.get(msg.robot_id, ()):
                tally.queue(slot, "odom", _odometry_job(msg))
        if accepted:
            tally.count("odometry", site.name, accepted)
        if own:
            self._settle(tally)
        return drops

    def _check_order(self, site: str, source: str, seq: int, t: float, now: float) -> None:
        with self._guard_lock:
            before = self._guard.restarts
            self._guard.check(source, seq, t, now)
            restarted = self._guard.restarts > before
        if restarted:
            self.metrics.source_restarts.labels(site=site, detected_by="confirmed_seq").inc()

    # ------------------------------------------------------------ per-slot work

    def _enqueue(self, slot: Slot, job: Job, channel: Channel) -> None:
        tally = _Tally()
        self._enqueue_many(slot, [(channel, job)], tally)
        for (ch, reason), (n, detail) in tally.drops.items():
            self._drop(ch, reason, detail, n)

    def _enqueue_many(self, slot: Slot, jobs: list[tuple[Channel, Job]], tally: _Tally) -> None:
        """Queue ``jobs`` on ``slot`` in order (one lock); shed and refused jobs are counted
        into ``tally``."""
        now = time.monotonic()
        max_age = 0.0 if slot.replay else self.settings.slot_queue_age_s
        limit = self.settings.slot_queue_max
        expired: list[Channel] = []
        refused: list[Channel] = []
        with slot.lock:
            pending = slot.pending
            for channel, job in jobs:
                while max_age > 0 and pending and now - pending[0][0] > max_age:
                    expired.append(pending.popleft()[1])  # oldest first
                if len(pending) >= limit:
                    refused.append(channel)
                else:
                    pending.append((now, channel, job))
            with self._count_lock:
                self._pending_total += len(jobs) - len(refused) - len(expired)
            schedule = len(refused) < len(jobs) and not slot.scheduled
            if schedule:
                slot.scheduled = True
        for ch in expired:
            tally.drop(ch, wire.DropReason.QUEUE_FULL, f"{slot.feeder.key} queued > {max_age}s")
        for ch in refused:
            tally.drop(ch, wire.DropReason.QUEUE_FULL, f"{slot.feeder.key} queue full")
        if schedule:
            self._ready.put(slot)

    def _work(self) -> None:
        while True:
            slot = self._ready.get()
            if slot is None:
                return
            max_age = self.settings.slot_queue_age_s
            while True:
                expired: list[Channel] = []
                with slot.lock:
                    pending = slot.pending
                    if max_age > 0 and not slot.replay:  # taken late: shed, as on enqueue
                        now = time.monotonic()
                        while pending and now - pending[0][0] > max_age:
                            expired.append(pending.popleft()[1])
                    done = not pending
                    if done:
                        slot.scheduled = False
                    else:
                        n = 1 if slot.replay else min(len(pending), self.settings.max_batch)
                        jobs = [pending.popleft() for _ in range(n)]
                if expired:
                    with self._count_lock:
                        self._pending_total -= len(expired)
                    for ch in sorted(set(expired)):  # one count per channel
                        self._drop(
                            ch,
                            wire.DropReason.QUEUE_FULL,
                            f"{slot.feeder.key} queued > {max_age}s",
                            expired.count(ch),
                        )
                if done:
                    break
                try:
                    self._run_batch(slot, [(ch, job) for _, ch, job in jobs])
                except Exception as exc:  # a worker never dies, whatever one batch does
                    log.exception("batch of %s failed", slot.feeder.key)
                    for _, ch, _ in jobs:
                        self._drop(ch, wire.DropReason.ESTIMATOR_ERROR, repr(exc))
                finally:
                    with self._count_lock:
                        self._pending_total -= len(jobs)

    def _run_batch(self, slot: Slot, jobs: list[tuple[Channel, Job]]) -> None:
        """Run queued updates in order, then compute the changed estimates once."""
        feeder = slot.feeder
        dirty: set[str] = set()
        outputs: list[Output] = []
        last: Channel = jobs[-1][0]
        update_s: list[float] = []  # observed once for the batch (Metrics.observe_many)
        estimate_s: list[float] = []
        with slot.run_lock:
            for channel, job in jobs:
                start = time.perf_counter()
                try:
                    dirty |= job(feeder)
                except wire.WireError as exc:
                    self._drop(channel, exc.reason, exc.detail)
                    continue
                except Exception as exc:
                    log.exception("estimator %s failed", feeder.key)
                    self._drop(channel, wire.DropReason.ESTIMATOR_ERROR, repr(exc))
                    continue
                finally:
                    if channel != "tick":
                        slot.last_input = time.monotonic()
                update_s.append(time.perf_counter() - start)
                last = channel
            if dirty:
                start = time.perf_counter()
                try:
                    outputs = feeder.outputs(dirty)
                except Exception as exc:
                    log.exception("estimate of %s failed", feeder.key)
                    self._drop(last, wire.DropReason.ESTIMATOR_ERROR, repr(exc))
                estimate_s.append(time.perf_counter() - start)
            clouds = self._clouds(slot, outputs)
        now = time.time()
        counted = feeder.take_update_counts()
        for entity, _ in counted:
            slot.last_update[entity] = now
        m, labels = self.metrics, (feeder.kind,)
        m.observe_many(m.update_seconds, labels, update_s)
        m.observe_many(m.estimate_seconds, labels, estimate_s)
        m.inc_many(m.updates, ((feeder.kind, update) for _, update in counted))
        if slot.active and outputs:
            self.publication.emit(slot.site, outputs, now, channel=last, clouds=clouds)

    def _clouds(self, slot: Slot, outputs: list[Output]) -> dict[str, tuple[Any, Any]]:
        """The particles of the outputs' entities whose ROS 2 side asked for them (under
        the slot's run lock)."""
        side = self.publication.ros2(slot.site)
        sizes = side.cloud_sizes() if side is not None and outputs else {}
        clouds: dict[str, tuple[Any, Any]] = {}
        for out in outputs:
            n = sizes.get(out.entity_id)
            if n:
                try:
                    xy, theta, _ = slot.feeder.particles(out.entity_id, n)
                except (ActionNotSupported, KeyError):
                    continue
                clouds[out.entity_id] = (xy, theta)
        return clouds

    def close_site(self, name: str) -> int:
        """Close every open sampling period and sweep of a site once the work queued before
        has run (as :meth:`rfidloc.estimation.offline.OfflineRun.finish` ends a log); how
        many estimators were asked. Raises KeyError for an unknown site."""
        runtime = self.site(name)
        if runtime is None:
            raise KeyError(name)
        for slot in runtime.slots.values():
            self._enqueue(slot, lambda f: f.tick(), "tick")
        return len(runtime.slots)

    def run_action(
        self,
        site: str,
        kind: str,
        entity: str,
        action: Callable[[Feeder[Any]], R],
        scope: str | None = None,
    ) -> R:
        """Run ``action(feeder)`` exclusively with the slot's updates, then publish its poses
        (only those of the feeder ``scope`` names, for a slot of several objects)."""
        runtime = self.site(site)
        slot = runtime.slots.get((kind, entity)) if runtime else None
        if slot is None:
            raise KeyError(entity)
        with slot.run_lock:
            result = action(slot.feeder)
            target = slot.feeder if scope is None else slot.feeder.for_entity(scope)
            outputs = target.outputs()
        if outputs:
            self.publication.emit(site, outputs, time.time(), channel="reads")
        return result

    def read_slot(self, site: str, kind: str, entity: str, read: Callable[[Feeder[Any]], R]) -> R:
        """Run a read-only ``read(feeder)`` while no update runs on it."""
        runtime = self.site(site)
        slot = runtime.slots.get((kind, entity)) if runtime else None
        if slot is None:
            raise KeyError(entity)
        with slot.run_lock:
            return read(slot.feeder)

    def latest_matching(self, selector: str) -> list[tuple[str, bytes]]:
        """(key, payload) of the latest poses whose key intersects ``selector``."""
        return self.publication.latest_matching(selector)

    def latest(self, site: str) -> dict[str, PoseDoc]:
        """Entity -> latest pose of a loaded site."""
        return self.publication.latest(site)

    # ------------------------------------------------------------ housekeeping

    def flush_history(self) -> None:
        """Write the buffered poses to SQLite now (a failure is counted and retried)."""
        try:
            self.publication.flush_history()
        except Exception as exc:
            self._storage_failed("history", exc)
            return
        self._storage_recovered()

    def _storage_failed(self, op: str, exc: Exception) -> None:
        self.metrics.storage_errors.labels(op=op).inc()
        self.metrics.storage_ok.set(0)
        self.storage_error = f"{op}: {exc}"
        self._rate_log.warning(f"storage:{op}", "SQLite %s failed: %s", op, exc)

    def _storage_recovered(self) -> None:
        if self.storage_error is not None:
            log.warning("SQLite writes succeed again")
        self.storage_error = None
        self.metrics.storage_ok.set(1)

    def snapshot_all(self) -> int:
        """Write every estimator's snapshot; returns how many were written."""
        n = 0
        for name in self.site_names():
            runtime = self.site(name)
            if runtime is None:
                continue
            snaps = []
            for slot in runtime.slots.values():
                with slot.run_lock:
                    snaps.append((slot.feeder.key, slot.feeder.fingerprint, slot.feeder.snapshot()))
            n += self.store.put_snapshots(name, snaps)
        self.metrics.snapshots.inc(n)
        return n

    def _housekeep(self) -> None:
        s = self.settings
        last_snapshot = last_prune = time.monotonic()
        while not self._stop.wait(s.history_flush_s):
            self.flush_history()
            for name in self.site_names():
                runtime = self.site(name)
                for slot in runtime.slots.values() if runtime else ():
                    if not slot.replay and slot.feeder.wants_tick(
                        time.monotonic() - slot.last_input
                    ):
                        self._enqueue(slot, lambda f: f.tick(), "tick")
            now = time.monotonic()
            if s.snapshot_interval_s > 0 and now - last_snapshot >= s.snapshot_interval_s:
                last_snapshot = now
                try:
                    self.snapshot_all()
                except Exception as exc:
                    self._storage_failed("snapshots", exc)
            if now - last_prune >= s.history_prune_interval_s:
                last_prune = now
                try:
                    self.store.prune_history(time.time() - s.history_retention_s)
                except Exception as exc:
                    self._storage_failed("prune", exc)


class _KeyLimits:
    """Token buckets per ingest key: payloads, bytes and messages a second
    (``ingest_key_*_per_s``), each with a burst of two seconds' worth (the byte burst at
    least one largest payload). Only the keys :meth:`keep` names are limited. The defaults
    are about 10x the busiest key of the bundled scenarios at real time (warehouse-demo's
    swept UHF reader: 10 payloads, 86 KB and 545 rounds a second; its HF readers 20 payloads
    a second)."""

    def __init__(self, settings: EngineSettings) -> None:
        self._rates = (
            settings.ingest_key_rate_per_s,
            float(settings.ingest_key_bytes_per_s),
            settings.ingest_key_messages_per_s,
        )
        self._bursts = (
            2 * self._rates[0],
            max(2 * self._rates[1], float(settings.max_payload_bytes)),
            2 * self._rates[2],
        )
        self._keys: frozenset[str] = frozenset()
        self._buckets: dict[str, list[float]] = {}
        """key -> [tokens per dimension (3), monotonic time of the last refill], updated in
        place (this runs per payload and per message)"""
        self._lock = threading.Lock()

    def keep(self, keys: frozenset[str]) -> None:
        """Limit these keys from now on (a removed site's buckets go)."""
        with self._lock:
            self._keys = keys
            self._buckets = {k: b for k, b in self._buckets.items() if k in keys}

    def _bucket(self, key: str, now: float) -> list[float]:
        """``key``'s bucket, refilled up to ``now`` (under the lock; scalar arithmetic)."""
        b = self._buckets.get(key)
        if b is None:
            b = self._buckets[key] = [*self._bursts, now]
            return b
        (r0, r1, r2), (b0, b1, b2) = self._rates, self._bursts
        dt = now - b[3]
        b[0], b[1], b[2], b[3] = (
            min(b0, b[0] + dt * r0),
            min(b1, b[1] + dt * r1),
            min(b2, b[2] + dt * r2),
            now,
        )
        return b

    def take(self, key: str, *, payloads: int = 0, n_bytes: int = 0, messages: int = 0) -> bool:
        """Whether ``key`` may have this much now (then it is taken from its buckets)."""
        if key not in self._keys:
            return True
        r0, r1, r2 = self._rates
        now = time.monotonic()
        with self._lock:
            b = self._bucket(key, now)
            ok = (
                (r0 <= 0 or b[0] >= payloads)
                and (r1 <= 0 or b[1] >= n_bytes)
                and (r2 <= 0 or b[2] >= messages)
            )
            if ok:
                b[0] -= payloads
                b[1] -= n_bytes
                b[2] -= messages
            return ok

    def take_payloads(self, entries: list[tuple[str, int]]) -> list[bool]:
        """:meth:`take` of one payload of each ``(key, n_bytes)``, in order, under one lock
        and one clock reading (the bus's ingest thread hands payloads on in batches)."""
        keys = self._keys
        r0, r1, _ = self._rates
        bucket = self._bucket
        out = []
        now = time.monotonic()
        with self._lock:
            for key, n_bytes in entries:
                if key not in keys:
                    out.append(True)
                    continue
                b = bucket(key, now)
                ok = (r0 <= 0 or b[0] >= 1) and (r1 <= 0 or b[1] >= n_bytes)
                if ok:
                    b[0] -= 1
                    b[1] -= n_bytes
                out.append(ok)
        return out

    def grant(self, key: str, messages: int) -> int:
        """How many of ``messages`` messages on ``key`` may pass now (the first ones; their
        tokens are taken): one bucket update for a whole payload's rounds."""
        if key not in self._keys or self._rates[2] <= 0:
            return messages
        now = time.monotonic()
        with self._lock:
            b = self._bucket(key, now)
            n = max(0, min(messages, int(b[2])))
            b[2] -= n
            return n


def _unknown_key_reason(key: str, sites: dict[str, SiteRuntime]) -> wire.DropReason:
    """Why a reads/odom key names no loaded reader or robot."""
    parts = key.split("/")
    if len(parts) != 5:
        return wire.DropReason.BAD_KEY
    if parts[2] not in sites:
        return wire.DropReason.UNKNOWN_SITE
    return wire.DropReason.UNKNOWN_READER if parts[3] == "reads" else wire.DropReason.UNKNOWN_ROBOT


def _clock(site: Site, msg: wire.ReadRound | wire.QueuedRound | wire.Motion, wall: float) -> float:
    """The time a message's freshness is judged against: wall time, or, on a site loaded to
    replay a log (``clock: replay``), the replay's clock the message declares (wall time plus
    its ``clock_offset_s``), so a replay at any speed is neither stale nor from the future. A
    message on any other site cannot move the clock (docs/replay.md)."""
    offset = msg.clock_offset_s
    return wall if offset is None or site.clock != "replay" else wall + offset


def _rounds_job(rounds: list[wire.QueuedRound], batch: bool) -> Job:
    return lambda feeder: feeder.on_rounds(rounds, batch=batch)


def _odometry_job(msg: wire.Motion) -> Job:
    return lambda feeder: feeder.on_odometry(msg)
