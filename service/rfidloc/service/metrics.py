"""Prometheus metrics of one service instance, on its own registry (no global state)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any, TypeVar, cast

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

CONTENT_TYPE = CONTENT_TYPE_LATEST

M = TypeVar("M", Counter, Gauge, Histogram)


class Metrics:
    """Every metric the service exports; one instance per app."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.payloads_in = Counter(
            "rfidloc_payloads_received",
            "Payloads received, by channel and transport",
            ["channel", "transport"],
            registry=r,
        )
        self.rounds_in = Counter(
            "rfidloc_rounds_received", "Read rounds accepted, by site", ["site"], registry=r
        )
        self.reads_in = Counter(
            "rfidloc_reads_received",
            "Tag reads inside accepted rounds, by site",
            ["site"],
            registry=r,
        )
        self.dropped = Counter(
            "rfidloc_dropped",
            "Payloads or rounds dropped, by channel and reason",
            ["channel", "reason"],
            registry=r,
        )
        self.revoked_key_used = Counter(
            "rfidloc_revoked_key_used",
            "Reads or odometry messages signed with a revoked key (dropped revoked_key), by "
            "source and the generation of the key",
            ["source", "generation"],
            registry=r,
        )
        self.generations_reloads = Counter(
            "rfidloc_source_key_generations_reloads",
            "Changes of RFIDLOC_SOURCE_KEY_GENERATIONS_FILE read while running, by result "
            "(applied, or rejected: the generations in force kept)",
            ["result"],
            registry=r,
        )
        self.updates = Counter(
            "rfidloc_estimator_updates",
            "Estimator updates, by estimator and kind of update",
            ["estimator", "update"],
            registry=r,
        )
        self.update_seconds = Histogram(
            "rfidloc_estimator_update_seconds",
            "Wall time of one estimator update",
            ["estimator"],
            buckets=(1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0),
            registry=r,
        )
        self.estimate_seconds = Histogram(
            "rfidloc_estimate_seconds",
            "Wall time of computing the changed estimates after a batch of updates",
            ["estimator"],
            buckets=(1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1.0),
            registry=r,
        )
        self.poses_out = Counter(
            "rfidloc_poses_published", "Pose messages computed, by site", ["site"], registry=r
        )
        self.poses_mirrored = Counter(
            "rfidloc_poses_mirrored",
            "Poses other instances published, kept and served here (mirror_poses), by site",
            ["site"],
            registry=r,
        )
        self.queries = Counter(
            "rfidloc_pose_queries", "Zenoh queries on poses/** answered", registry=r
        )
        self.queue_depth = Gauge(
            "rfidloc_queue_depth", "Items waiting, by queue", ["queue"], registry=r
        )
        self.ws_clients = Gauge("rfidloc_ws_clients", "Open WebSocket clients", registry=r)
        self.ws_dropped = Counter(
            "rfidloc_ws_poses_dropped", "Poses not sent to a slow WebSocket client", registry=r
        )
        self.ws_timed_out = Counter(
            "rfidloc_ws_clients_timed_out",
            "WebSocket clients dropped because one send stayed blocked ws_send_timeout_s",
            registry=r,
        )
        self.snapshots = Counter(
            "rfidloc_snapshots_written", "Estimator snapshots written to SQLite", registry=r
        )
        self.restored = Counter(
            "rfidloc_snapshots_restored", "Estimators resumed from a snapshot", registry=r
        )
        self.odometry_in = Counter(
            "rfidloc_odometry_received", "Odometry messages accepted, by site", ["site"], registry=r
        )
        self.source_restarts = Counter(
            "rfidloc_source_restarts",
            "Readers or robots whose seq started over, by how the restart was detected",
            ["site", "detected_by"],
            registry=r,
        )
        self.storage_ok = Gauge(
            "rfidloc_storage_ok", "1 while the last SQLite write succeeded, else 0", registry=r
        )
        self.storage_ok.set(1)
        self.storage_errors = Counter(
            "rfidloc_storage_errors",
            "Failed SQLite writes (database full, locked, ...), by operation",
            ["op"],
            registry=r,
        )
        self.history_dropped = Counter(
            "rfidloc_history_poses_dropped",
            "Poses never written to history (the in-memory buffer overflowed while SQLite failed)",
            registry=r,
        )
        self.refused = Counter(
            "rfidloc_requests_refused",
            "HTTP requests and WebSocket handshakes refused before the route ran, by reason "
            "(host, origin, unauthorised, ws_max_clients, ws_control_rate)",
            ["reason"],
            registry=r,
        )
        self.ws_client_errors = Counter(
            "rfidloc_ws_client_errors",
            "WebSocket clients closed (1011) because serving them failed; logged once a minute",
            registry=r,
        )
        self.events = Counter(
            "rfidloc_events",
            "Zone and entity events published, by site and type (entered, exited, dwell, "
            "moved, appeared, lost)",
            ["site", "type"],
            registry=r,
        )
        self._children: dict[tuple[int, tuple[str, ...]], Any] = {}

    def child(self, metric: M, *labels: str) -> M:
        """``metric.labels(*labels)``, looked up once (it takes a lock and hashes each call)."""
        key = (id(metric), labels)
        found = self._children.get(key)
        if found is None:
            found = self._children.setdefault(key, metric.labels(*labels))
        return cast(M, found)

    def observe_many(
        self, metric: Histogram, labels: tuple[str, ...], amounts: Sequence[float]
    ) -> None:
        """``metric.labels(*labels).observe(a)`` for each of ``amounts``: the label set looked
        up once for the batch (the histogram's own ``observe``, its public API)."""
        if not amounts:
            return
        observe = self.child(metric, *labels).observe
        for a in amounts:
            observe(a)

    def inc_many(self, metric: Counter, labels: Iterable[tuple[str, ...]]) -> None:
        """``metric.labels(*l).inc()`` for each of ``labels``, one increment per distinct
        label set."""
        counts: dict[tuple[str, ...], int] = {}
        for key in labels:
            counts[key] = counts.get(key, 0) + 1
        for key, n in counts.items():
            self.child(metric, *key).inc(n)

    def track_queue(self, name: str, depth: Callable[[], float]) -> None:
        """Export ``depth()`` as the depth of queue ``name`` at scrape time."""
        self.queue_depth.labels(queue=name).set_function(depth)

    def render(self) -> bytes:
        """The Prometheus text exposition."""
        return generate_latest(self.registry)


class RateLimitedLog:
    """Log at most ``burst`` messages per ``period_s`` per key; count the rest silently."""

    def __init__(self, logger: logging.Logger, *, burst: int = 5, period_s: float = 10.0) -> None:
        self._log = logger
        self._burst = burst
        self._period = period_s
        self._windows: dict[str, tuple[float, int]] = {}

    def warning(self, key: str, msg: str, *args: object) -> None:
        """Log a warning unless ``key`` already logged ``burst`` times this period."""
        now = time.monotonic()
        start, n = self._windows.get(key, (now, 0))
        if now - start > self._period:
            start, n = now, 0
        if n < self._burst:
            self._log.warning(msg, *args)
        self._windows[key] = (start, n + 1)
