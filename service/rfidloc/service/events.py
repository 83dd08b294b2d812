"""Zone events out: a subscriber of the published poses (the thin service side of
:mod:`rfidloc.zones`).

:meth:`Events.on_poses` is a :class:`~rfidloc.service.publication.Publication` listener:
each site's poses go through the site's :class:`~rfidloc.zones.EventTracker` (rebuilt when
the site's zones change), and each event becomes one wire ``EventMessage``: published on
``rfid/v1/{site}/events/{zone}/{entity}``, written to SQLite (table ``events``; a failed
write is kept and retried, at most :data:`PENDING_MAX` events), counted by type, and handed
to the listeners (the WebSocket hub; an outbound sink subscribes with :meth:`add_listener`).
An instance that mirrors other instances' poses (``mirror_poses``) computes no events from
them: each instance publishes and stores the events of the entities it estimates.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

from rfidloc import wire
from rfidloc.service.metrics import Metrics
from rfidloc.service.storage import Store
from rfidloc.sites import Site
from rfidloc.zones import Event, EventTracker, MovedRule, Zone, zone_geometry

log = logging.getLogger(__name__)

EventDoc = dict[str, Any]
"""An event as its JSON document (``wire.EventMessage.model_dump(mode="json")``)."""

EventListener = Callable[[str, list[EventDoc]], None]
"""``listener(site, events)``, called on a worker thread; must not block."""

PENDING_MAX = 100_000
"""Events kept in memory while SQLite writes fail (the oldest go first)."""


def tracker_of(site: Site) -> EventTracker:
    """A fresh tracker of the site's zones and moved rule."""
    zones = [
        Zone(
            z.id,
            z.kind,
            zone_geometry(z.geometry.model_dump()),
            p_in=z.p_in,
            p_out=z.p_out,
            dwell_s=z.dwell_s,
            exit_delay_s=z.exit_delay_s,
        )
        for z in site.zones
    ]
    m = site.moved
    return EventTracker(zones, MovedRule(chi2=m.chi2, min_m=m.min_m, confirm=m.confirm))


def event_doc(site: str, event: Event) -> EventDoc:
    """The wire document of one event (a new id)."""
    msg = wire.EventMessage(
        id=uuid.uuid4().hex,
        site=site,
        type=event.type,
        t=event.t,
        entity=event.entity,
        kind=event.kind,  # type: ignore[arg-type]
        zone=event.zone,
        zone_kind=event.zone_kind,
        probability=event.probability,
        duration_s=event.duration_s,
        distance_m=event.distance_m,
        pose=wire.PoseMessage.model_validate(event.pose),
    )
    return msg.model_dump(mode="json")


class Events:
    """Per-site trackers, where events go, and their history; thread-safe."""

    def __init__(
        self,
        site_of: Callable[[str], Site | None],
        store: Store,
        metrics: Metrics,
        *,
        retention_s: float,
        prune_interval_s: float = 60.0,
        foreign: Callable[[str, str, str], bool] | None = None,
    ) -> None:
        self._site_of = site_of
        self._foreign = foreign
        self.store = store
        self.metrics = metrics
        self._retention_s = retention_s
        self._prune_interval_s = prune_interval_s
        self._last_prune = time.monotonic()
        self._trackers: dict[str, tuple[Site, EventTracker]] = {}
        self._lock = threading.Lock()
        self._pending: list[EventDoc] = []
        self._write_lock = threading.Lock()
        self._listeners: list[EventListener] = []
        self._publish: Callable[[str, bytes], bool] | None = None

    def set_publisher(self, publish: Callable[[str, bytes], bool]) -> None:
        """Where event messages go (the bus)."""
        self._publish = publish

    def add_listener(self, listener: EventListener) -> None:
        """Call ``listener(site, events)`` with every batch of new events."""
        self._listeners.append(listener)

    def _tracker(self, name: str) -> EventTracker | None:
        """The site's tracker (under ``_lock``): kept while its zones and moved rule are
        the same, new when they change; None for a site that is gone or has nothing to
        track."""
        site = self._site_of(name)
        if site is None:
            self._trackers.pop(name, None)
            return None
        held = self._trackers.get(name)
        if held is None or (
            held[0] is not site and (held[0].zones != site.zones or held[0].moved != site.moved)
        ):
            tracker = tracker_of(site)
        else:
            tracker = held[1]
        self._trackers[name] = (site, tracker)
        return tracker

    def on_poses(self, site: str, poses: list[dict[str, Any]]) -> None:
        """Publication listener: the events of a batch of newly published poses (not of
        those another instance estimates and published: that instance's events)."""
        if self._foreign is not None:
            foreign = self._foreign
            poses = [p for p in poses if not foreign(site, p["entity_id"], p["estimator"])]
        with self._lock:  # held while they go out: one site's events leave in order
            tracker = self._tracker(site)
            if tracker is None:
                return
            found = [e for pose in poses for e in tracker.update(pose)]
            if found:
                self._emit(site, [event_doc(site, e) for e in found])
        self._maybe_prune()

    def _emit(self, site: str, docs: list[EventDoc]) -> None:
        for doc in docs:
            self.metrics.child(self.metrics.events, site, doc["type"]).inc()
            if self._publish is not None:
                key = wire.event_key(site, doc["zone"], doc["entity"])
                self._publish(key, wire.encode_json(doc))
        self._store(docs)
        for listener in list(self._listeners):
            try:
                listener(site, docs)
            except Exception:
                log.exception("event listener failed")

    def _store(self, docs: list[EventDoc]) -> None:
        with self._write_lock:
            batch = self._pending + docs
            try:
                self.store.append_events(batch)
            except Exception as exc:
                self._pending = batch[-PENDING_MAX:]
                self.metrics.storage_errors.labels(op="events").inc()
                log.warning("SQLite events write failed (%s): %d kept", exc, len(self._pending))
                return
            self._pending = []

    def _maybe_prune(self) -> None:
        now = time.monotonic()
        if now - self._last_prune < self._prune_interval_s:
            return
        self._last_prune = now
        try:
            self.store.prune_events(time.time() - self._retention_s)
        except Exception as exc:
            self.metrics.storage_errors.labels(op="prune").inc()
            log.warning("SQLite events prune failed: %s", exc)

    # ------------------------------------------------------------ reads

    def history(self, site: str, **window: Any) -> list[EventDoc]:
        """Stored events of a site (the arguments of ``Store.events``) and those whose write
        failed, oldest first."""
        stored = self.store.events(site, **window)
        with self._write_lock:
            pending = [d for d in self._pending if d["site"] == site]
        if not pending:
            return stored
        seen = {d["id"] for d in stored}
        t_from, t_to = window.get("t_from"), window.get("t_to")
        types, entity, zone = window.get("types") or (), window.get("entity"), window.get("zone")
        extra = [
            d
            for d in pending
            if d["id"] not in seen
            and (t_from is None or d["t"] >= t_from)
            and (t_to is None or d["t"] <= t_to)
            and (not types or d["type"] in types)
            and (entity is None or d["entity"] == entity)
            and (zone is None or d["zone"] == zone)
        ]
        out = sorted(stored + extra, key=lambda d: d["t"])
        return out[-int(window.get("limit", 1000)) :]

    def occupants(self, site: str) -> dict[str, list[str]]:
        """Zone id -> entities inside it now."""
        with self._lock:
            tracker = self._tracker(site)
            return tracker.occupants() if tracker is not None else {}

    def feature_collection(self, site: Site) -> dict[str, Any]:
        """The site's zones as a GeoJSON FeatureCollection (coordinates in site metres,
        ``crs: local``), each with its settings and current occupants."""
        occupants = self.occupants(site.name)
        return {
            "type": "FeatureCollection",
            "crs": "local",
            "site": site.name,
            "features": [
                {
                    "type": "Feature",
                    "id": z.id,
                    "geometry": z.geometry.model_dump(mode="json"),
                    "properties": {
                        "name": z.name or z.id,
                        "kind": z.kind,
                        "dwell_s": z.dwell_s,
                        "exit_delay_s": z.exit_delay_s,
                        "p_in": z.p_in,
                        "p_out": z.p_out,
                        "occupants": occupants.get(z.id, []),
                    },
                }
                for z in site.zones
            ],
        }
