"""The engine: decode, check, route, update estimators in order per entity, publish poses.

Threads (none of them the asyncio loop):

- Zenoh callbacks call :meth:`Engine.submit` which only puts the raw payload on a bounded
  ingress queue (full: dropped and counted as ``queue_full``).
- One dispatcher thread decodes and checks payloads (drop reasons of :mod:`rfidloc.wire`),
  and routes each round or odometry message to the estimator slots the site derives.
- Each slot (one estimator adapter) has its own bounded FIFO; ``workers`` threads take
  ready slots from a shared queue, so one slot is processed by one thread at a time (order
  per entity) while different entities run in parallel.
- A housekeeping thread flushes pose history to SQLite, closes idle sampling periods,
  writes estimator snapshots every ``snapshot_interval_s`` and prunes history.

Sharding (``shard_readers``): several instances split a site's estimators by the readers
that feed them; each ingests only its readers' and robots' keys (:meth:`Engine.accepts`).
An instance with ``mirror_poses`` also keeps, serves and stores the poses the others publish
(channel ``poses``), so one API instance answers for the whole site.
"""

from __future__ import annotations

import logging
import queue
import sqlite3
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from typing import Any

import zenoh

from rfidloc import wire
from rfidloc.service.adapters import (
    Adapter,
    Output,
    ResolvedSpec,
    Resources,
    build_adapters,
    resolve_site,
)
from rfidloc.service.metrics import Metrics, RateLimitedLog
from rfidloc.service.storage import Store
from rfidloc.sites import Route, Site

log = logging.getLogger(__name__)

Job = Callable[[Adapter], set[str]]
"""One queued update of an adapter; returns the entity ids whose estimate changed."""

PoseListener = Callable[[str, list[dict[str, Any]]], None]
"""``listener(site, poses)``, called on a worker thread; must not block."""


@dataclass
class EngineSettings:
    """The engine's knobs (the app fills them from :class:`ServiceSettings`)."""

    ingress_max: int = 10_000
    slot_queue_max: int = 1_000
    slot_queue_age_s: float = 2.0
    """Queued work older than this is dropped (``queue_full``, by channel): a payload that
    waited longer in the ingress queue, and an entity's queued jobs when new work arrives, so
    an overloaded service's backlog (and read-to-pose latency) is bounded in time, not only
    by ``ingress_max`` payloads and ``slot_queue_max`` jobs. Odometry is shed too (else an
    overloaded robot's backlog grows by its odometry rate for ever): the MCL then relocalises
    from the tags it detects (eq. 4), as after a kidnapping. 0: off."""
    workers: int = 2
    max_payload_bytes: int = wire.DEFAULT_MAX_PAYLOAD_BYTES
    max_age_s: float = 60.0
    max_future_s: float = 5.0
    snapshot_interval_s: float = 30.0
    history_retention_s: float = 7 * 24 * 3600.0
    history_flush_s: float = 0.5
    history_buffer_max: int = 200_000
    max_batch: int = 64
    seed: int = 0
    shard_readers: tuple[str, ...] = ("*",)
    """Readers (fnmatch globs) whose estimators this instance runs: an estimator is this
    instance's when the first (sorted) of the readers feeding it matches. ``()``: none (an
    API instance). Other readers' and robots' payloads are left to the other instances."""
    mirror_poses: bool = False
    """Also keep, serve (REST, WebSocket) and store the poses other instances publish."""

    @property
    def sharded(self) -> bool:
        """True unless this instance runs every estimator (``shard_readers == ("*",)``)."""
        return tuple(self.shard_readers) != ("*",)


@dataclass
class Slot:
    """One estimator adapter with its ordered, bounded work queue."""

    site: str
    adapter: Adapter
    pending: deque[tuple[float, str, Job]] = field(default_factory=deque)
    """(monotonic enqueue time, channel, job), oldest first."""
    scheduled: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)
    run_lock: threading.Lock = field(default_factory=threading.Lock)
    active: bool = True


@dataclass
class SiteRuntime:
    """A loaded site: its document, its slots, its routing table and its latest poses."""

    site: Site
    slots: dict[tuple[str, str], Slot]
    latest: dict[str, dict[str, Any]] = field(default_factory=dict)
    routing: dict[tuple[str, int], list[Route]] = field(default_factory=dict)
    robots: set[str] = field(default_factory=set)
    needs_power: set[tuple[str, int]] = field(default_factory=set)
    robot_slots: dict[str, list[Slot]] = field(default_factory=dict)
    antenna_slots: dict[tuple[str, int], list[Slot]] = field(default_factory=dict)
    foreign: dict[str, set[str]] = field(default_factory=dict)
    """Entity -> the kinds of its estimators another instance runs (``shard_readers``)."""
    foreign_keys: frozenset[str] = frozenset()
    """Ingest keys (reads of a reader, odometry of a robot) feeding none of this
    instance's estimators: left to the other instances."""

    def __post_init__(self) -> None:
        self.routing = {
            (r.id, a.port): self.site.routes(r.id, a.port)
            for r in self.site.readers
            for a in r.antennas
        }
        self.robots = {r.id for r in self.site.robots}
        owner = {
            (kind, e): slot
            for (kind, _), slot in self.slots.items()
            for e in slot.adapter.routed_entities()
        }
        for key, routes in self.routing.items():  # distinct slots, in route order
            found = (owner.get((r.kind, r.entity_id)) for r in routes)
            self.antenna_slots[key] = list({id(s): s for s in found if s is not None}.values())
        for (_, entity), slot in self.slots.items():
            if entity in self.robots:
                self.robot_slots.setdefault(entity, []).append(slot)
        self.needs_power = {
            key
            for key, routes in self.routing.items()
            if any(r.kind == "uhf_tag_pf" for r in routes)
            and len(self.site.reader(key[0]).power_levels_dbm) != 1  # type: ignore[union-attr]
        }

    def slots_of(self, entity_id: str, kind: str | None = None) -> list[Slot]:
        """This instance's slots of ``entity_id`` (a robot, object or ``robot/tags/EPC``)
        running ``kind`` (else any), MCL before tags."""
        found = [
            s
            for (k, ent), s in self.slots.items()
            if (ent == entity_id or s.adapter.owns(entity_id)) and kind in (None, k)
        ]
        found.sort(key=lambda s: (s.adapter.kind == "uhf_tag_pf", s.adapter.kind))
        return found

    def is_foreign(self, entity_id: str, kind: str | None = None) -> bool:
        """Whether another instance runs an estimator (``kind``, else any) of ``entity_id``
        (a robot's ``{robot}/tags/{EPC}`` go with its tag tracker)."""
        root, tags, _ = entity_id.partition("/tags/")
        kinds = self.foreign.get(root, set())
        if tags and kind is None:
            kind = "uhf_tag_pf"
        return bool(kinds) if kind is None else kind in kinds


class Engine:
    """Owns the sites' estimators; thread-safe; see the module docstring for the threads."""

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
        self._publish = publish
        self._sites: dict[str, SiteRuntime] = {}
        self._sites_lock = threading.RLock()
        self._ingress: queue.Queue[tuple[str, str, bytes, float] | None] = queue.Queue(
            settings.ingress_max
        )
        self._ready: queue.Queue[Slot | None] = queue.Queue()
        self._guard = wire.OrderGuard(
            max_age_s=settings.max_age_s, max_future_s=settings.max_future_s
        )
        self._guard_lock = threading.Lock()
        self._history: list[tuple[dict[str, Any], bytes]] = []  # (pose, its published JSON)
        self._history_lock = threading.Lock()
        self._listeners: list[PoseListener] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._rate_log = RateLimitedLog(log)
        self._pending_total = 0
        self._resources = Resources.create()
        self._count_lock = threading.Lock()
        self._children: dict[tuple[int, tuple[str, ...]], Any] = {}
        self._foreign_keys: frozenset[str] = frozenset()
        self.on_site_change: Callable[[str, bool], None] | None = None
        self.storage_error: str | None = None
        metrics.track_queue("ingress", lambda: float(self._ingress.qsize()))
        metrics.track_queue("entities", lambda: float(self._pending_total))
        metrics.track_queue("history", lambda: float(len(self._history)))

    # ------------------------------------------------------------ life cycle

    def set_publisher(self, publish: Callable[[str, bytes], bool]) -> None:
        """Where pose messages go (the bus)."""
        self._publish = publish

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
            for i in range(max(1, self.settings.workers))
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
        self._ingress.put(None)
        for _ in range(max(1, self.settings.workers)):
            self._ready.put(None)
        for th in self._threads:
            th.join(timeout=5.0)
        self.flush_history()
        try:
            self.snapshot_all()
        except sqlite3.Error as exc:  # a full or read-only disk: the last state is lost
            self._storage_failed("snapshots", exc)

    def drain(self, timeout: float = 5.0) -> bool:
        """Wait until every queued item has been processed (True) or ``timeout`` passed."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._ingress.unfinished_tasks == 0 and self._pending_total == 0:
                return True
            time.sleep(0.005)
        return False

    def add_listener(self, listener: PoseListener) -> None:
        """Call ``listener(site, poses)`` with every batch of new poses."""
        self._listeners.append(listener)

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
        foreign: dict[str, set[str]] = {}
        foreign_keys: frozenset[str] = frozenset()
        if self.settings.sharded:  # only this instance's estimators are built
            resolved, foreign, foreign_keys = self._shard(site, resolved)
        adapters = build_adapters(resolved, seed=self.settings.seed, resources=self._resources)
        slots = {
            (a.kind, a.entity_id): Slot(site.name, a, scheduled=True)  # held until resumed
            for a in adapters
        }
        runtime = SiteRuntime(site, slots, foreign=foreign, foreign_keys=foreign_keys)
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
                    snaps[slot.adapter.key] = (slot.adapter.fingerprint, slot.adapter.snapshot())
        resumed: list[Adapter] = []
        for adapter in adapters:
            stored = snaps.get(adapter.key)
            if stored is not None and stored[0] == adapter.fingerprint:
                try:
                    adapter.restore(stored[1])
                    resumed.append(adapter)
                    self.metrics.restored.inc()
                except Exception:
                    log.exception(
                        "snapshot of %s/%s unusable; starting fresh", site.name, adapter.key
                    )
        self.flush_history()
        previous = self.store.latest_poses(site.name)
        if old is not None:
            previous += list(old.latest.values())  # newer than anything stored
        for pose in previous:  # the latest poses of the estimators that resumed
            eid = pose["entity_id"]
            if any(a.owns(eid) for a in resumed) or (
                self.settings.mirror_poses and runtime.is_foreign(eid, pose["estimator"])
            ):
                runtime.latest[eid] = pose
        for slot in slots.values():
            with slot.lock:
                slot.scheduled = bool(slot.pending)
            if slot.scheduled:
                self._ready.put(slot)
        if self.on_site_change is not None:
            self.on_site_change(site.name, True)
        return old is None

    def _shard(
        self, site: Site, specs: list[ResolvedSpec]
    ) -> tuple[list[ResolvedSpec], dict[str, set[str]], frozenset[str]]:
        """This instance's share of ``specs`` (``shard_readers``), the entities of the
        others, and the ingest keys feeding none of this instance's estimators."""
        readers_of: dict[tuple[str, str], set[str]] = {}
        for reader in site.readers:
            for antenna in reader.antennas:
                for route in site.routes(reader.id, antenna.port):
                    readers_of.setdefault((route.kind, route.entity_id), set()).add(reader.id)
        globs = self.settings.shard_readers

        def mine(kind: str, entity: str) -> bool:
            first = min(readers_of.get((kind, entity), {entity}))
            return any(fnmatchcase(first, g) for g in globs)

        owned = [sp for sp in specs if mine(sp.kind, sp.entity_id)]
        foreign: dict[str, set[str]] = {}
        for sp in specs:
            if not mine(sp.kind, sp.entity_id):
                foreign.setdefault(sp.entity_id, set()).add(sp.kind)
        feeds_here: dict[str, bool] = {}  # a reader feeding no estimator at all stays ours
        for (kind, entity), readers in readers_of.items():
            for reader in readers:
                feeds_here[reader] = feeds_here.get(reader, False) or mine(kind, entity)
        robots_here: dict[str, bool] = {}
        for sp in specs:
            if site.robot(sp.entity_id) is not None:
                here = mine(sp.kind, sp.entity_id)
                robots_here[sp.entity_id] = robots_here.get(sp.entity_id, False) or here
        foreign_keys = frozenset(
            [wire.reads_key(site.name, r) for r, here in feeds_here.items() if not here]
            + [wire.odom_key(site.name, r) for r, here in robots_here.items() if not here]
        )
        return owned, foreign, foreign_keys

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
        self.store.delete_site(name)
        if self.on_site_change is not None:
            self.on_site_change(name, False)
        return True

    def _refresh_foreign_keys(self) -> None:
        self._foreign_keys = frozenset().union(*(r.foreign_keys for r in self._sites.values()))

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
        """Hand a raw payload on (called on Zenoh threads; never blocks)."""
        self._child(self.metrics.payloads_in, channel, "zenoh").inc()
        try:
            self._ingress.put_nowait((channel, key, payload, time.monotonic()))
        except queue.Full:
            self._drop(channel, wire.DropReason.QUEUE_FULL, "ingress queue full")

    def _child(self, metric: Any, *labels: str) -> Any:
        """``metric.labels(*labels)``, looked up once (it takes a lock and hashes each call)."""
        key = (id(metric), labels)
        child = self._children.get(key)
        if child is None:
            child = self._children.setdefault(key, metric.labels(*labels))
        return child

    def _drop(self, channel: str, reason: wire.DropReason, detail: str) -> None:
        self._child(self.metrics.dropped, channel, reason.value).inc()
        self._rate_log.warning(
            f"{channel}:{reason}", "dropped %s (%s): %s", channel, reason, detail
        )

    def _dispatch(self) -> None:
        while True:
            item = self._ingress.get()
            try:
                if item is None:
                    return
                channel, key, payload, queued_at = item
                max_age = self.settings.slot_queue_age_s
                if max_age > 0 and time.monotonic() - queued_at > max_age:
                    self._drop(channel, wire.DropReason.QUEUE_FULL, f"ingress queued > {max_age}s")
                    continue
                try:
                    self.ingest(channel, key, payload)
                except wire.WireError as exc:
                    self._drop(channel, exc.reason, exc.detail)
                except Exception as exc:  # never let one payload stop ingestion
                    log.exception("unexpected error on %s", key)
                    self._drop(channel, wire.DropReason.INVALID_FIELD, repr(exc))
            finally:
                self._ingress.task_done()

    def ingest(self, channel: str, key: str, payload: bytes) -> list[tuple[int, wire.WireError]]:
        """Decode, check and route one payload; whole-payload problems raise ``WireError``.

        Returns the per-message drops (already counted), e.g. one out-of-order round in a
        batch whose other rounds were accepted.
        """
        parsed = wire.parse_key(key)
        runtime = self.site(parsed.site)
        if channel == "reads":
            rounds = wire.decode_reads(
                payload, reader_id=parsed.entity, max_bytes=self.settings.max_payload_bytes
            )
            if runtime is None:
                raise wire.WireError(wire.DropReason.UNKNOWN_SITE, parsed.site)
            return self.accept_rounds(runtime, rounds, batch=wire.is_batch(payload))
        if channel == "odom":
            msgs = wire.decode_odometry(
                payload, robot_id=parsed.entity, max_bytes=self.settings.max_payload_bytes
            )
            if runtime is None:
                raise wire.WireError(wire.DropReason.UNKNOWN_SITE, parsed.site)
            return self.accept_odometry(runtime, msgs)
        if channel == "alive":
            self.reader_alive(parsed)
            return []
        if channel == "poses" and self.settings.mirror_poses:
            if runtime is None:
                raise wire.WireError(wire.DropReason.UNKNOWN_SITE, parsed.site)
            self.mirror_pose(runtime, key, payload)
            return []
        raise wire.WireError(wire.DropReason.BAD_KEY, f"channel {channel!r} is not ingested")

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
        self, runtime: SiteRuntime, rounds: list[wire.ReadRound], *, batch: bool
    ) -> list[tuple[int, wire.WireError]]:
        """Check order and freshness per round, then route the accepted rounds."""
        site = runtime.site
        drops: list[tuple[int, wire.WireError]] = []
        by_slot: dict[int, tuple[Slot, list[wire.QueuedRound]]] = {}
        n_rounds = n_reads = 0
        now = time.time()
        for i, rnd in enumerate(rounds):
            try:
                routes = runtime.routing.get((rnd.reader_id, rnd.antenna))
                if routes is None:
                    if site.reader(rnd.reader_id) is None:
                        raise wire.WireError(wire.DropReason.UNKNOWN_READER, rnd.reader_id)
                    raise wire.WireError(
                        wire.DropReason.UNKNOWN_ANTENNA, f"{rnd.reader_id} port {rnd.antenna}"
                    )
                if runtime.foreign_keys and wire.reads_key(site.name, rnd.reader_id) in (
                    runtime.foreign_keys
                ):
                    raise wire.WireError(
                        wire.DropReason.OTHER_INSTANCE,
                        f"reader {rnd.reader_id} feeds another instance's estimators",
                    )
                if rnd.tx_power_dbm is None and (rnd.reader_id, rnd.antenna) in runtime.needs_power:
                    raise wire.WireError(
                        wire.DropReason.INVALID_FIELD,
                        f"tx_power_dbm: required for the UHF sweeps of reader {rnd.reader_id}",
                    )
                self._check_order(
                    site.name, f"{site.name}/reader/{rnd.reader_id}", rnd.seq, rnd.t, now
                )
            except wire.WireError as exc:
                self._drop("reads", exc.reason, exc.detail)
                drops.append((i, exc))
                continue
            n_rounds += 1
            n_reads += len(rnd.reads)
            queued = wire.QueuedRound.of(rnd)
            for slot in runtime.antenna_slots[(rnd.reader_id, rnd.antenna)]:
                by_slot.setdefault(id(slot), (slot, []))[1].append(queued)
        if n_rounds:  # one counter update per payload, not per round
            self._child(self.metrics.rounds_in, site.name).inc(n_rounds)
            self._child(self.metrics.reads_in, site.name).inc(n_reads)
        for slot, rs in by_slot.values():
            self._enqueue(slot, lambda a, rs=rs: a.on_rounds(rs, batch=batch), "reads")
        return drops

    def accept_odometry(
        self, runtime: SiteRuntime, msgs: list[wire.Odometry]
    ) -> list[tuple[int, wire.WireError]]:
        """Check order and freshness, then hand odometry to every estimator of the robot."""
        site = runtime.site
        drops: list[tuple[int, wire.WireError]] = []
        now = time.time()
        for i, msg in enumerate(msgs):
            try:
                if msg.robot_id not in runtime.robots:
                    raise wire.WireError(wire.DropReason.UNKNOWN_ROBOT, msg.robot_id)
                if wire.odom_key(site.name, msg.robot_id) in runtime.foreign_keys:
                    raise wire.WireError(
                        wire.DropReason.OTHER_INSTANCE,
                        f"robot {msg.robot_id}: another instance runs its estimators",
                    )
                self._check_order(
                    site.name, f"{site.name}/odom/{msg.robot_id}", msg.seq, msg.t, now
                )
            except wire.WireError as exc:
                self._drop("odom", exc.reason, exc.detail)
                drops.append((i, exc))
                continue
            self._child(self.metrics.odometry_in, site.name).inc()
            for slot in runtime.robot_slots.get(msg.robot_id, ()):
                self._enqueue(slot, lambda a, m=msg: a.on_odometry(m), "odom")
        return drops

    def _check_order(self, site: str, source: str, seq: int, t: float, now: float) -> None:
        with self._guard_lock:
            before = self._guard.restarts
            self._guard.check(source, seq, t, now)
            restarted = self._guard.restarts > before
        if restarted:
            self.metrics.source_restarts.labels(site=site, detected_by="time_gap").inc()

    # ------------------------------------------------------------ per-slot work

    def _enqueue(self, slot: Slot, job: Job, channel: str) -> None:
        now = time.monotonic()
        max_age = self.settings.slot_queue_age_s
        expired: list[str] = []
        with slot.lock:
            pending = slot.pending
            while max_age > 0 and pending and now - pending[0][0] > max_age:
                expired.append(pending.popleft()[1])  # oldest first
            full = len(pending) >= self.settings.slot_queue_max
            if not full:
                pending.append((now, channel, job))
            with self._count_lock:
                self._pending_total += (0 if full else 1) - len(expired)
            schedule = not full and not slot.scheduled
            if schedule:
                slot.scheduled = True
        for ch in expired:
            self._drop(ch, wire.DropReason.QUEUE_FULL, f"{slot.adapter.key} queued > {max_age}s")
        if full:
            self._drop(channel, wire.DropReason.QUEUE_FULL, f"{slot.adapter.key} queue full")
        if schedule:
            self._ready.put(slot)

    def _work(self) -> None:
        while True:
            slot = self._ready.get()
            if slot is None:
                return
            while True:
                with slot.lock:
                    if not slot.pending:
                        slot.scheduled = False
                        break
                    n = min(len(slot.pending), self.settings.max_batch)
                    jobs = [slot.pending.popleft()[2] for _ in range(n)]
                try:
                    self._run_batch(slot, jobs)
                except Exception as exc:  # a worker never dies, whatever one batch does
                    log.exception("batch of %s failed", slot.adapter.key)
                    self._drop("reads", wire.DropReason.ESTIMATOR_ERROR, repr(exc))
                finally:
                    with self._count_lock:
                        self._pending_total -= len(jobs)

    def _run_batch(self, slot: Slot, jobs: list[Job]) -> None:
        """Run queued updates in order, then compute the changed estimates once."""
        adapter = slot.adapter
        dirty: set[str] = set()
        outputs: list[Output] = []
        with slot.run_lock:
            for job in jobs:
                start = time.perf_counter()
                try:
                    dirty |= job(adapter)
                except wire.WireError as exc:
                    self._drop("reads", exc.reason, exc.detail)
                    continue
                except Exception as exc:
                    log.exception("estimator %s failed", adapter.key)
                    self._drop("reads", wire.DropReason.ESTIMATOR_ERROR, repr(exc))
                    continue
                self._child(self.metrics.update_seconds, adapter.kind).observe(
                    time.perf_counter() - start
                )
            if dirty:
                start = time.perf_counter()
                try:
                    outputs = adapter.outputs(dirty)
                except Exception as exc:
                    log.exception("estimate of %s failed", adapter.key)
                    self._drop("reads", wire.DropReason.ESTIMATOR_ERROR, repr(exc))
                self._child(self.metrics.estimate_seconds, adapter.kind).observe(
                    time.perf_counter() - start
                )
        for update in adapter.take_update_counts():
            self._child(self.metrics.updates, adapter.kind, update).inc()
        if slot.active and outputs:
            self._emit(slot.site, adapter, outputs)

    def run_action(
        self,
        site: str,
        kind: str,
        entity: str,
        action: Callable[[Adapter], Any],
        scope: str | None = None,
    ) -> Any:
        """Run ``action(adapter)`` exclusively with the slot's updates, then publish its poses
        (only those of the adapter ``scope`` names, for a slot of several objects)."""
        runtime = self.site(site)
        slot = runtime.slots.get((kind, entity)) if runtime else None
        if slot is None:
            raise KeyError(entity)
        with slot.run_lock:
            result = action(slot.adapter)
            target = slot.adapter if scope is None else slot.adapter.for_entity(scope)
            outputs = target.outputs()
        if outputs:
            self._emit(site, slot.adapter, outputs)
        return result

    def read_slot(self, site: str, kind: str, entity: str, read: Callable[[Adapter], Any]) -> Any:
        """Run a read-only ``read(adapter)`` while no update runs on it."""
        runtime = self.site(site)
        slot = runtime.slots.get((kind, entity)) if runtime else None
        if slot is None:
            raise KeyError(entity)
        with slot.run_lock:
            return read(slot.adapter)

    # ------------------------------------------------------------ output

    def _emit(self, site: str, adapter: Adapter, outputs: list[Output]) -> None:
        runtime = self.site(site)
        if runtime is None:
            return
        now = time.time()
        docs, payloads = [], []
        for out in outputs:
            pose = out.pose_message(site, now)
            try:
                payload = wire.encode_pose(pose)  # refuses NaN and infinities
            except ValueError:
                self._drop(
                    "reads", wire.DropReason.ESTIMATOR_ERROR, f"{pose.entity_id}: non-finite"
                )
                continue
            doc = pose.model_dump(mode="json")  # dumped once: kept, listened to and stored
            runtime.latest[pose.entity_id] = doc
            if self._publish is not None:
                self._publish(_pose_key(site, pose), payload)
            docs.append(doc)
            payloads.append(payload)
        self._child(self.metrics.poses_out, site).inc(len(docs))
        with self._history_lock:
            self._history.extend(zip(docs, payloads, strict=True))
        for listener in list(self._listeners):
            try:
                listener(site, docs)
            except Exception:
                log.exception("pose listener failed")

    def mirror_pose(self, runtime: SiteRuntime, key: str, payload: bytes) -> None:
        """Keep, store and hand to the listeners a pose another instance published."""
        pose = wire.decode_pose(payload, max_bytes=self.settings.max_payload_bytes)
        if pose.site != runtime.site.name or key != _pose_key(runtime.site.name, pose):
            raise wire.WireError(wire.DropReason.KEY_MISMATCH, f"{key}: pose of {pose.entity_id}")
        if not runtime.is_foreign(pose.entity_id, pose.estimator):
            raise wire.WireError(
                wire.DropReason.OTHER_INSTANCE,
                f"{pose.entity_id} is estimated here too: shard_readers overlap",
            )
        doc = pose.model_dump(mode="json")
        runtime.latest[pose.entity_id] = doc
        self._child(self.metrics.poses_mirrored, runtime.site.name).inc()
        with self._history_lock:
            self._history.append((doc, payload))
        for listener in list(self._listeners):
            try:
                listener(runtime.site.name, [doc])
            except Exception:
                log.exception("pose listener failed")

    def latest_matching(self, selector: str) -> list[tuple[str, bytes]]:
        """(key, payload) of the latest poses whose key intersects ``selector``."""
        try:
            sel = zenoh.KeyExpr(selector)
        except Exception:
            return []
        out = []
        for name in self.site_names():
            runtime = self.site(name)
            if runtime is None:
                continue
            for doc in list(runtime.latest.values()):
                pose = wire.PoseMessage.model_validate(doc)
                key = _pose_key(name, pose)
                if sel.intersects(zenoh.KeyExpr(key)):
                    out.append((key, wire.encode(pose)))
        self.metrics.queries.inc()
        return out

    # ------------------------------------------------------------ housekeeping

    def flush_history(self) -> None:
        """Write the buffered poses to SQLite now."""
        with self._history_lock:
            docs, self._history = self._history, []
        if docs:
            try:
                self.store.append_poses([d for d, _ in docs], encoded=[j for _, j in docs])
            except Exception as exc:
                self._storage_failed("history", exc)
                with self._history_lock:  # keep them (bounded) and retry at the next flush
                    self._history = docs + self._history
                    excess = len(self._history) - self.settings.history_buffer_max
                    if excess > 0:
                        del self._history[:excess]
                        self.metrics.history_dropped.inc(excess)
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
                    snaps.append(
                        (slot.adapter.key, slot.adapter.fingerprint, slot.adapter.snapshot())
                    )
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
                    if slot.adapter.wants_tick(time.monotonic()):
                        self._enqueue(slot, lambda a: a.tick(), "reads")
            now = time.monotonic()
            if s.snapshot_interval_s > 0 and now - last_snapshot >= s.snapshot_interval_s:
                last_snapshot = now
                try:
                    self.snapshot_all()
                except Exception as exc:
                    self._storage_failed("snapshots", exc)
            if now - last_prune >= 60.0:
                last_prune = now
                try:
                    self.store.prune_history(time.time() - s.history_retention_s)
                except Exception as exc:
                    self._storage_failed("prune", exc)


def _pose_key(site: str, pose: wire.PoseMessage) -> str:
    return f"{wire.PREFIX}/{site}/poses/{pose.entity_id}"


def poses_filtered(
    poses: Iterable[dict[str, Any]], entities: set[str] | None, kinds: set[str] | None
) -> list[dict[str, Any]]:
    """Poses whose entity and kind pass the (optional) filters."""
    return [
        p
        for p in poses
        if (not entities or p["entity_id"] in entities) and (not kinds or p["kind"] in kinds)
    ]
