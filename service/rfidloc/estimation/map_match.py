"""``map_match``: an object's pose from one fixed antenna's RSSI (Saab & Msheik).

Routing: a fixed antenna feeds the map matcher of every object it observes. Every round of
the observing antenna is one observation, one RSSI per object tag in site order (the
strongest PeakRSSI of the round; None if unread). The map matchers of every object one fixed
reader observes share one feeder (:class:`MapMatchGroupFeeder`), so the rounds of a payload
update all of them with one batched k-d search per shared table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from rfidloc import wire
from rfidloc.core.estimators.map_match import MapMatchConfig, MapMatcher, PowerMapCache
from rfidloc.core.estimators.map_match_missing import (
    MissingTagsMatcher,
    make_matcher,
    restore_matcher,
)
from rfidloc.estimation.base import (
    FAITHFUL,
    EntityInfo,
    EstimatorPlugin,
    Feeder,
    Output,
    ResolvedSpec,
    Resources,
    derive_seed,
    fingerprint,
)
from rfidloc.sites import AntennaRef, Site

MAX_POWER_MAPS = 8
"""Power maps (lookup tables) kept in the cache the matchers of one engine share."""

VARIANTS: dict[str, dict[str, Any]] = {
    FAITHFUL: {},
    "refine": {"refine": True},
    "temporal": {"temporal": True},
    "refine+temporal": {"refine": True, "temporal": True},
    "posterior": {"point": "posterior"},
    "posterior+temporal": {"point": "posterior", "temporal": True},
    # the posterior on the search table's grid, weighted by the tags' phase differences (P3)
    "phase": {"point": "posterior", "posterior_q_levels": 100, "phase": "tags"},
    # the same with Remark 1's RSS average over the rounds the phase is averaged over
    "phase+average": {
        "point": "posterior",
        "posterior_q_levels": 100,
        "phase": "tags",
        "averaging_window": 10,
    },
    # match on the tags read, without the unread tags' terms (map_match_missing, M1)
    "missing_tags": {"missing_tags": "marginal"},
}
"""The named improvements: a continuous least-squares polish of the best cell, a temporal
average of a static object's poses, the likelihood-weighted mean of the valid cells, and
their combinations (the config fields ``refine``, ``temporal``, ``point``); "phase" adds the
tags' phase differences to the posterior (``phase``, P3 of the core module), "phase+average"
also averages the RSS over 10 rounds (Remark 1's ``averaging_window``); "missing_tags"
poses the object from the tags read when some are not (``missing_tags``)."""


class MapMatchPlugin(EstimatorPlugin[MapMatchConfig]):
    """The plug-in of :class:`rfidloc.core.estimators.map_match.MapMatcher`."""

    kind = "map_match"
    entity_kind = "object"
    config_class = MapMatchConfig
    variants = VARIANTS

    def routes(self, site: Site, reader_id: str, antenna: int) -> list[str]:
        return [
            o.id
            for o in site.objects
            if o.estimator.kind == self.kind
            and o.observed_by.reader == reader_id
            and o.observed_by.antenna == antenna
        ]

    def derive(self, site: Site, entity_id: str) -> dict[str, Any]:
        """The fields the site determines: tags, EPCs, antenna pose, path loss."""
        obj = site.object(entity_id)
        assert obj is not None
        reader = site.reader(obj.observed_by.reader)
        assert reader is not None
        antenna = reader.antenna(obj.observed_by.antenna)
        assert antenna is not None
        derived: dict[str, Any] = {
            "tags_xy": [(t.x, t.y) for t in obj.tags],
            "tag_epcs": [t.epc for t in obj.tags],
            "antenna_xy": (antenna.pose.x, antenna.pose.y),
            "antenna_boresight_rad": antenna.boresight_rad,
        }
        if any(t.epc in site.tag_patterns for t in obj.tags):  # axes in the object frame
            derived["tag_patterns"] = [
                site.tag_patterns[t.epc].model_dump() if t.epc in site.tag_patterns else None
                for t in obj.tags
            ]
        if obj.path_loss is not None:
            derived["path_loss"] = obj.path_loss.model_dump()
        elif reader.rssi_model is not None:  # the reader's calibrated model, this antenna's gain
            derived["path_loss"] = reader.rssi_model.path_loss(antenna.gain_offset_db).model_dump()
            derived["sigma_db"] = reader.rssi_model.sigma_db
        return derived

    def feeder(self, spec: ResolvedSpec, *, seed: int, resources: Resources) -> MapMatchFeeder:
        return MapMatchFeeder(spec, seed, _power_maps(resources))

    def feeders(
        self, specs: Sequence[ResolvedSpec], *, seed: int, resources: Resources
    ) -> list[Feeder[Any]]:
        """One feeder per observing fixed reader, for all the objects it observes."""
        by_reader: dict[str, list[ResolvedSpec]] = {}
        for spec in specs:
            obj = spec.site.object(spec.entity_id)
            assert obj is not None
            by_reader.setdefault(obj.observed_by.reader, []).append(spec)
        return [MapMatchGroupFeeder(g, seed, resources) for g in by_reader.values()]


def _power_maps(resources: Resources) -> PowerMapCache:
    return resources.get("map_match:power_maps", lambda: PowerMapCache(MAX_POWER_MAPS))


def _phases(rnd: wire.QueuedRound) -> dict[str, float]:
    """The phase of each EPC read with one in the round (its first read's)."""
    if rnd.phase_rad is None:
        return {}
    out: dict[str, float] = {}
    for epc, phi in zip(rnd.epcs, rnd.phase_rad, strict=True):
        if phi is not None:
            out.setdefault(epc, phi)
    return out


def _peak_rssi(rnd: wire.QueuedRound) -> dict[str, float]:
    """The strongest RSSI of each EPC read with one in the round (the map matcher's P_i)."""
    best: dict[str, float] = {}
    for epc, rssi in zip(rnd.epcs, rnd.rssi_dbm, strict=True):
        if rssi is not None:
            best[epc] = max(rssi, best.get(epc, -math.inf))
    return best


AnyMatcher = MapMatcher | MissingTagsMatcher


class MapMatchFeeder(Feeder[AnyMatcher]):
    """An object's power-map matcher: one observation per round of its observing antenna."""

    entity_kind = "object"

    def __init__(self, spec: ResolvedSpec, seed: int, cache: PowerMapCache) -> None:
        super().__init__(spec, seed)
        assert isinstance(spec.config, MapMatchConfig)
        self.config: MapMatchConfig = spec.config
        obj = spec.site.object(spec.entity_id)
        assert obj is not None
        self.epcs = [t.epc for t in obj.tags]
        self._cache = cache
        self.matcher = self._new_matcher()
        # Build the shared table's lazy search structures at site load, not during the
        # first rounds (once per cached table; on a 1M-cell map ~2 s of CPU for the table
        # and the cells' tree, ~0.6 s for the distinct vectors' tree, none of it a
        # second tree when every vector is distinct).
        pm = self.matcher.power_map
        _ = pm.tree, pm.distinct_tree, pm.cell_frames

    def _new_matcher(self) -> AnyMatcher:
        seed = derive_seed(self.seed, self.key, str(self.resets))
        return make_matcher(self.config, seed, self._cache)

    def take_phases(self, rnd: wire.QueuedRound) -> None:
        """Hand the round's tag phases to a matcher that uses them (P3)."""
        if self.config.phase != "off" and rnd.phase_rad is not None:
            ph = _phases(rnd)
            self.matcher.add_phases([ph.get(e) for e in self.epcs])

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        for rnd in rounds:
            self.take_phases(rnd)
            best = _peak_rssi(rnd)
            self.matcher.update_observation([best.get(e) for e in self.epcs], t=rnd.t)
            self.matched(rnd)
        return {self.entity_id} if rounds else set()

    def matched(self, rnd: wire.QueuedRound) -> None:
        """Book-keeping after the matcher took ``rnd``."""
        self.last_seq = rnd.seq
        self._counted("observation")

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        if entities is not None and self.entity_id not in entities:
            return []
        if not self.matcher.has_pose():
            return []
        return [self._output(self.entity_id, "world", self.matcher.estimate())]

    def entities(self) -> list[EntityInfo]:
        return [self._info(self.entity_id, self.matcher.status)]

    def snapshot(self) -> dict[str, Any]:
        return {
            "matcher": self.matcher.snapshot(),
            "resets": self.resets,
            "updates": self.updates,
            "last_seq": self.last_seq,
        }

    def restore(self, snap: dict[str, Any]) -> None:
        self.matcher = restore_matcher(snap["matcher"], self._cache)
        self.resets, self.updates = int(snap["resets"]), int(snap["updates"])
        self.last_seq = snap["last_seq"]

    def reset(self) -> None:
        """Forget the pose (and the RSSI averaging window)."""
        self.resets += 1
        self.matcher = self._new_matcher()


def group_id(reader: str) -> str:
    """Feeder id of the objects observed by one fixed reader (no object id contains '/')."""
    return f"reader/{reader}"


class MapMatchGroupFeeder(Feeder[AnyMatcher]):
    """The map matchers of every object one fixed reader observes, in one feeder.

    The rounds of a payload (one per antenna) update all of them with one batched k-d search
    per shared table (:meth:`MapMatcher.update_many`; the same cells as one search each, and
    each object's rounds still in order), and their poses leave in one batch. Each object
    keeps its own :class:`MapMatchFeeder` (seed, state, snapshot, actions), so the results
    equal those of one feeder per object.
    """

    entity_kind = "object"

    def __init__(self, specs: list[ResolvedSpec], seed: int, resources: Resources) -> None:
        site = specs[0].site
        seen = [_observed_by(site, s.entity_id) for s in specs]
        group = ResolvedSpec(
            specs[0].kind, group_id(seen[0].reader), specs[0].variant, specs[0].config, site
        )
        super().__init__(group, seed)
        cache = _power_maps(resources)
        self.members = {s.entity_id: MapMatchFeeder(s, seed, cache) for s in specs}
        self._by_antenna: dict[int, list[MapMatchFeeder]] = {}
        for spec, where in zip(specs, seen, strict=True):
            self._by_antenna.setdefault(where.antenna, []).append(self.members[spec.entity_id])

    @property
    def fingerprint(self) -> str:
        return fingerprint(
            self.spec.config, sorted((k, m.fingerprint) for k, m in self.members.items())
        )

    def owns(self, entity_id: str) -> bool:
        return entity_id in self.members

    def routed_entities(self) -> list[str]:
        return list(self.members)

    def for_entity(self, entity_id: str) -> Feeder[Any]:
        return self.members.get(entity_id, self)

    def take_update_counts(self) -> list[tuple[str, str]]:
        return [u for m in self.members.values() for u in m.take_update_counts()]

    def members_on(self, antenna: int) -> list[MapMatchFeeder]:
        """The members observed by one antenna of the reader."""
        return self._by_antenna.get(antenna, [])

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        todo: list[tuple[MapMatchFeeder, list[float | None], wire.QueuedRound]] = []
        dirty: set[str] = set()
        for rnd in rounds:
            members = self.members_on(rnd.antenna)
            if any(m.entity_id in dirty for m in members):
                self._match(todo)  # an object's second round waits for its first
                todo, dirty = [], set()
            best = _peak_rssi(rnd)
            for m in members:
                m.take_phases(rnd)
            todo += [(m, [best.get(e) for e in m.epcs], rnd) for m in members]
            dirty.update(m.entity_id for m in members)
        self._match(todo)
        return set(self.members) if rounds else set()

    @staticmethod
    def _match(todo: list[tuple[MapMatchFeeder, list[float | None], wire.QueuedRound]]) -> None:
        if not todo:
            return
        faithful = [
            (m.matcher, r, rnd.t) for m, r, rnd in todo if isinstance(m.matcher, MapMatcher)
        ]
        if faithful:
            MapMatcher.update_many(*(list(c) for c in zip(*faithful, strict=True)))
        for m, r, rnd in todo:
            if not isinstance(m.matcher, MapMatcher):
                m.matcher.update_observation(r, t=rnd.t)
        for m, _, rnd in todo:
            m.matched(rnd)

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        """The members' poses; the compiled validity-set passes their estimates need run
        first, all in one call (:meth:`MapMatcher.prepare_evidence`)."""
        members = [m for k, m in self.members.items() if entities is None or k in entities]
        MapMatcher.prepare_evidence(
            [m.matcher for m in members if isinstance(m.matcher, MapMatcher)]
        )
        return [o for m in members for o in m.outputs()]

    def entities(self) -> list[EntityInfo]:
        return [i for m in self.members.values() for i in m.entities()]

    def snapshot(self) -> dict[str, Any]:
        return {"members": {k: m.snapshot() for k, m in self.members.items()}}

    def restore(self, snap: dict[str, Any]) -> None:
        for k, m in self.members.items():
            m.restore(snap["members"][k])

    def reset(self) -> None:
        """Forget every member's pose (an action on one object resets only that one)."""
        for m in self.members.values():
            m.reset()


def _observed_by(site: Site, object_id: str) -> AntennaRef:
    obj = site.object(object_id)
    assert obj is not None
    return obj.observed_by


PLUGIN = MapMatchPlugin()
