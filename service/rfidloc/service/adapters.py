"""The one layer that maps routed wire messages onto the estimators' calls.

- ``hf_mcl`` (Mi & Takahashi): a robot's HF rounds are grouped into sampling periods of
  ``robot.hf_period_s`` by their ``t``; a period closes when a round at or after its end
  arrives, when odometry arrives, or when no round came for two periods (engine tick). One
  period is one ``update_observation(detections)`` with (reader index, tag index) pairs: the
  reader index is the position of the (reader, antenna) pair among the robot's HF antennas
  in site order, the tag index the EPC's position in the robot's floor map. EPCs not in the
  map are ignored (counted in the pose quality as ``unknown_epcs``).
- ``uhf_tag_pf`` (Deyle et al.): rounds of a robot's UHF readers are grouped into sweeps. A
  JSON-array batch is one sweep. Single rounds accumulate until odometry arrives, an
  (antenna, power) pair repeats, every (antenna x power level) pair the site lists has been
  tried, or ``robot.sweep_period_s`` passed; then every tracked tag's filter gets the whole
  sweep, read or not (a round that saw nothing informs every tracked tag). One filter per
  (robot, EPC); a tag is tracked from its first read (or listed in ``robot.tracked_tags``).
- ``map_match`` (Saab & Msheik): every round of the observing antenna is one observation,
  one RSSI per object tag in site order (the strongest PeakRSSI of the round; None if unread).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, get_args

import numpy as np
from pydantic import BaseModel, ValidationError

from rfidloc import wire
from rfidloc.core.types import Estimate, Status
from rfidloc.sites import EstimatorKind, EstimatorSpec, Site


class ActionNotSupported(Exception):
    """The estimator has no such action (the API answers 409)."""


@dataclass(frozen=True)
class Output:
    """One estimate ready to publish."""

    entity_id: str
    kind: str
    frame: str
    estimate: Estimate
    estimator: str
    variant: str
    source_seq: int | None

    def pose_message(self, site: str, now: float) -> wire.PoseMessage:
        """The wire message; non-finite covariance entries become 1e9, others are dropped."""
        e = self.estimate
        cov = np.asarray(e.cov, dtype=float).reshape(3, 3)
        cov = np.where(np.isfinite(cov), cov, 1e9)
        return wire.PoseMessage(
            site=site,
            entity_id=self.entity_id,
            kind=self.kind,  # type: ignore[arg-type]
            frame=self.frame,
            t=_finite_or_none(e.t),
            t_update=now,
            x=float(e.x),
            y=float(e.y),
            theta=_finite_or_none(e.theta),
            cov=cov.tolist(),
            range_m=_finite_or_none(e.range_m),
            bearing_rad=_finite_or_none(e.bearing_rad),
            estimator=self.estimator,
            variant=self.variant,
            status=str(e.status),  # type: ignore[arg-type]
            quality={k: float(v) for k, v in e.quality.items() if math.isfinite(float(v))},
            source_seq=self.source_seq,
        )


def _peak_rssi(rnd: wire.QueuedRound) -> dict[str, float]:
    """The strongest RSSI of each EPC read with one in the round (the map matcher's P_i)."""
    best: dict[str, float] = {}
    for epc, rssi in rnd.reads:
        if rssi is not None:
            best[epc] = max(rssi, best.get(epc, -math.inf))
    return best


def _finite_or_none(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(float(v)) else float(v)


@dataclass(frozen=True)
class EntityInfo:
    """What ``GET /entities`` lists."""

    entity_id: str
    kind: str
    estimator: str
    variant: str
    status: str
    updates: int
    last_update: float | None


# ---------------------------------------------------------------- config resolution


@dataclass(frozen=True)
class ResolvedSpec:
    """An estimator of one entity with its validated config."""

    kind: EstimatorKind
    entity_id: str
    variant: str
    config: BaseModel
    site: Site


def _validated(model: type[BaseModel], fields: dict[str, Any], where: str) -> BaseModel:
    try:
        return model.model_validate(fields)
    except ValidationError as exc:
        msgs = "; ".join(
            f"{where}.{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in exc.errors()
        )
        raise ValueError(msgs) from None


def _variant_transform(kind: EstimatorKind, name: str) -> Callable[[BaseModel], BaseModel] | None:
    """Built-in named variants, as their estimator's author defined them (None: unknown).

    uhf_tag_pf: "kld" (``kld_variant_config``); hf_mcl: the overlays of
    ``rfidloc.core.estimators.hf_mcl.VARIANTS`` ("negative", "recovery", "kld", "cluster", ...);
    map_match: its config's own ``variant`` field (``map_match.Variant``).
    """
    if name == "faithful":
        return lambda c: c
    if kind == "uhf_tag_pf" and name == "kld":
        from rfidloc.core.estimators.uhf_tag_pf import kld_variant_config

        return kld_variant_config  # type: ignore[return-value]
    if kind == "hf_mcl":
        from rfidloc.core.estimators.hf_mcl import VARIANTS, apply_variant

        if name not in VARIANTS:
            return None
        return lambda c: apply_variant(c, name)  # type: ignore[arg-type]
    if kind == "map_match":
        from rfidloc.core.estimators.map_match import Variant

        if name not in get_args(Variant):
            return None
        return lambda c: type(c).model_validate({**c.model_dump(), "variant": name})
    return None


def _config(
    site: Site,
    kind: EstimatorKind,
    spec: EstimatorSpec,
    where: str,
    derived: dict[str, Any],
    extra: dict[str, Any] | None = None,
) -> BaseModel:
    model = _config_class(kind)
    params = site.effective_params(spec)
    fields = derived | (extra or {}) | params
    config = _validated(model, fields, f"{where}.params")
    if site.variant(spec.variant) is None:
        transform = _variant_transform(kind, spec.variant)
        if transform is None:
            raise ValueError(
                f"{where}.variant: unknown variant {spec.variant!r} (not a site variant and "
                f"not built into {kind})"
            )
        config = transform(config)
    return config


def _config_class(kind: EstimatorKind) -> type[BaseModel]:
    if kind == "uhf_tag_pf":
        from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilterConfig

        return UhfTagFilterConfig
    if kind == "hf_mcl":
        from rfidloc.core.estimators.hf_mcl import HfMclConfig

        return HfMclConfig
    try:
        from rfidloc.core.estimators.map_match import (  # type: ignore[import-not-found]
            MapMatchConfig,
        )
    except ImportError:
        raise ValueError("objects: the map_match estimator is not available yet") from None
    return MapMatchConfig  # type: ignore[no-any-return]


def resolve_site(site: Site) -> list[ResolvedSpec]:
    """Validate every estimator config the site implies; errors name the site field."""
    out: list[ResolvedSpec] = []
    for i, robot in enumerate(site.robots):
        for j, est in enumerate(robot.estimators):
            where = f"robots[{i}].estimators[{j}]"
            if est.kind == "hf_mcl":
                derived = _hf_derived(site, robot.id)
            else:
                derived = _uhf_derived(site, robot.id)
            config = _config(site, est.kind, est, where, derived, dict(robot.motion_noise))
            out.append(ResolvedSpec(est.kind, robot.id, est.variant, config, site))
    for i, obj in enumerate(site.objects):
        where = f"objects[{i}].estimator"
        config = _config(site, "map_match", obj.estimator, where, _map_match_derived(site, obj.id))
        out.append(ResolvedSpec("map_match", obj.id, obj.estimator.variant, config, site))
    return out


def _robot_antennas(site: Site, robot_id: str, band: str) -> list[tuple[str, Any]]:
    """(reader id, antenna) pairs of a robot's readers of one band, in site order."""
    return [
        (r.id, a)
        for r in site.readers
        if r.robot == robot_id and r.band == band
        for a in r.antennas
    ]


def _hf_derived(site: Site, robot_id: str) -> dict[str, Any]:
    robot = site.robot(robot_id)
    assert robot is not None and robot.floor_map is not None
    antennas = _robot_antennas(site, robot_id, "hf")
    derived: dict[str, Any] = {
        "reader_positions_m": [(a.pose.x, a.pose.y) for _, a in antennas],
        "update_period_s": robot.hf_period_s,
    }
    radii = {a.detection_radius_m for _, a in antennas if a.detection_radius_m is not None}
    if len(radii) == 1:
        derived["detection_radius_m"] = radii.pop()
    heights = {a.pose.z for _, a in antennas if a.pose.z > 0}
    if len(heights) == 1:
        derived["reader_height_m"] = heights.pop()
    fmap = site.floor_map(robot.floor_map)
    assert fmap is not None
    zs = {t.z for t in fmap.all_tags()}
    if len(zs) == 1:
        derived["tag_height_m"] = zs.pop()
    return derived


def _uhf_derived(site: Site, robot_id: str) -> dict[str, Any]:
    derived: dict[str, Any] = {}
    mounts = []
    for _, a in _robot_antennas(site, robot_id, "uhf"):
        m: dict[str, Any] = {"azimuth_rad": a.pose.theta, "x_m": a.pose.x, "y_m": a.pose.y}
        if a.pose.z > 0:
            m["height_m"] = a.pose.z
        if a.pattern is not None:
            m["pattern"] = a.pattern.model_dump()
        mounts.append(m)
    derived["antennas"] = mounts
    readers = [r for r in site.readers if r.robot == robot_id and r.band == "uhf"]
    losses = {r.cable_loss_db for r in readers if r.cable_loss_db is not None}
    if len(losses) == 1:
        derived["cable_loss_db"] = losses.pop()
    freqs = {r.frequency_mhz for r in readers if r.frequency_mhz is not None}
    if len(freqs) == 1:
        derived["frequency_hz"] = freqs.pop() * 1e6
    return derived


def _map_match_derived(site: Site, object_id: str) -> dict[str, Any]:
    """Fields of MapMatchConfig the site determines: tags, EPCs, antenna pose, path loss."""
    obj = site.object(object_id)
    assert obj is not None
    reader = site.reader(obj.observed_by.reader)
    assert reader is not None
    antenna = reader.antenna(obj.observed_by.antenna)
    assert antenna is not None
    derived: dict[str, Any] = {
        "tags_xy": [(t.x, t.y) for t in obj.tags],
        "tag_epcs": [t.epc for t in obj.tags],
        "antenna_xy": (antenna.pose.x, antenna.pose.y),
        "antenna_boresight_rad": antenna.pose.theta,
    }
    if obj.path_loss is not None:
        derived["path_loss"] = obj.path_loss.model_dump()
    elif reader.rssi_model is not None:  # the reader's calibrated model, this antenna's gain
        derived["path_loss"] = reader.rssi_model.path_loss(antenna.gain_offset_db).model_dump()
        derived["sigma_db"] = reader.rssi_model.sigma_db
    return derived


_WARM: set[str] = set()


def _warm_hf_kernels(config: BaseModel, tags_xy: np.ndarray) -> None:
    """Run a throwaway filter step once per process, so the compiled kernels are loaded
    (numba's cache, a few seconds) at site load, not during the first rounds."""
    if "hf" in _WARM:
        return
    from rfidloc.core.estimators.hf_mcl import HfMcl

    f = HfMcl(config, tags_xy, 0)  # type: ignore[arg-type]
    f.update_motion(0.01, 0.0, 0.001)
    f.update_observation([(0, 0)], t=0.0)
    f.estimate()
    _WARM.add("hf")


def _warm_uhf_kernels(config: BaseModel) -> None:
    """The same for the UHF tag filter's sweep kernel."""
    if "uhf" in _WARM:
        return
    from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter

    f = UhfTagFilter(config, seed=0)  # type: ignore[arg-type]
    f.update_observation(np.array([0, 0]), np.array([15.0, 30.0]), np.array([False, True]))
    f.update_motion(0.0, 0.0, 0.01)
    f.estimate()
    _WARM.add("uhf")


def _seed(base: int, *parts: str) -> int:
    return (base * 1_000_003 + zlib.crc32("/".join(parts).encode())) % (2**63)


def _fingerprint(config: BaseModel, extra: Any = None) -> str:
    doc = json.dumps([config.model_dump(mode="json"), extra], sort_keys=True, default=str)
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


# ---------------------------------------------------------------- adapters


class Adapter:
    """Base: one estimator slot of one entity (a robot, an object, a robot's tags)."""

    kind: ClassVar[EstimatorKind]
    entity_kind: ClassVar[str]

    def __init__(self, spec: ResolvedSpec, seed: int) -> None:
        self.spec = spec
        self.entity_id = spec.entity_id
        self.variant = spec.variant
        self.config = spec.config
        self.seed = seed
        self.resets = 0
        self.updates = 0
        self.last_update: float | None = None
        self.last_seq: int | None = None
        self._update_counts: list[str] = []
        self._last_arrival = 0.0

    @property
    def key(self) -> str:
        """Snapshot key: ``{kind}:{entity_id}``."""
        return f"{self.kind}:{self.entity_id}"

    @property
    def fingerprint(self) -> str:
        """Hash of the config; a snapshot is only restored into the same config."""
        return _fingerprint(self.config, self._fingerprint_extra())

    def _fingerprint_extra(self) -> Any:
        return None

    def owns(self, entity_id: str) -> bool:
        """Whether this slot publishes ``entity_id``."""
        return entity_id == self.entity_id

    def routed_entities(self) -> list[str]:
        """The site entities (routing targets of :meth:`Site.routes`) this slot serves."""
        return [self.entity_id]

    def for_entity(self, entity_id: str) -> Adapter:
        """The adapter an action on ``entity_id`` applies to (a group's member; else self)."""
        return self

    def _counted(self, update: str) -> None:
        self._update_counts.append(update)
        self.updates += 1
        self.last_update = time.time()

    def take_update_counts(self) -> list[str]:
        """Update kinds done since the last call (for the metrics)."""
        out, self._update_counts = self._update_counts, []
        return out

    # hooks: updates return the entity ids whose estimate changed (the engine asks for
    # their outputs once per batch of queued updates, so bursts cost one estimate) ------
    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        raise NotImplementedError

    def on_odometry(self, msg: wire.Odometry) -> set[str]:
        raise ActionNotSupported(f"{self.kind} takes no odometry")

    def wants_tick(self, now_mono: float) -> bool:
        """True when a partly filled period or sweep has been idle long enough to close."""
        return False

    def tick(self) -> set[str]:
        """Close an idle period or sweep."""
        return set()

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        """Current estimates of ``entities`` (all when None)."""
        raise NotImplementedError

    def entities(self) -> list[EntityInfo]:
        raise NotImplementedError

    def particles(self, entity_id: str, max_n: int | None) -> tuple[Any, Any, Any]:
        raise ActionNotSupported(f"{self.kind} has no particles")

    def snapshot(self) -> dict[str, Any]:
        raise NotImplementedError

    def restore(self, snap: dict[str, Any]) -> None:
        raise NotImplementedError

    def reset(self) -> None:
        raise NotImplementedError

    def relocalise(self) -> None:
        self.reset()

    def initial_pose(self, x: float, y: float, theta: float, std: Sequence[float] | None) -> None:
        raise ActionNotSupported(f"{self.kind} takes no initial pose")

    def _output(self, entity_id: str, kind: str, frame: str, est: Estimate) -> Output:
        return Output(entity_id, kind, frame, est, self.kind, self.variant, self.last_seq)

    def _info(self, entity_id: str, kind: str, status: Status) -> EntityInfo:
        return EntityInfo(
            entity_id, kind, self.kind, self.variant, str(status), self.updates, self.last_update
        )


class HfMclAdapter(Adapter):
    """A robot's HF floor-map MCL; rounds grouped into sampling periods (module docstring)."""

    kind = "hf_mcl"
    entity_kind = "robot"

    def __init__(self, spec: ResolvedSpec, seed: int) -> None:
        super().__init__(spec, seed)
        site, robot = spec.site, spec.site.robot(spec.entity_id)
        assert robot is not None and robot.floor_map is not None
        fmap = site.floor_map(robot.floor_map)
        assert fmap is not None
        tags = fmap.all_tags()
        self._tag_index = {t.epc: i for i, t in enumerate(tags)}
        self._tag_xy = np.array([(t.x, t.y) for t in tags], dtype=float)
        self._reader_index = {
            (rid, a.port): i for i, (rid, a) in enumerate(_robot_antennas(site, robot.id, "hf"))
        }
        self._period_s = robot.hf_period_s
        n_readers = len(self.config.reader_positions_m)  # type: ignore[attr-defined]
        if n_readers != len(self._reader_index):
            raise ValueError(
                f"robots.{robot.id}: {n_readers} reader positions but "
                f"{len(self._reader_index)} HF antennas"
            )
        self._period_start: float | None = None
        self._period_t: float | None = None
        self._detections: set[tuple[int, int]] = set()
        self._unknown_epcs = 0
        self._odom_t: float | None = None
        self._period_seq: int | None = None
        self.filter = self._new_filter(self.config)
        if getattr(self.config, "kernel", "numpy") == "numba":
            _warm_hf_kernels(self.config, self._tag_xy)

    def _fingerprint_extra(self) -> Any:
        return [self._tag_xy.tolist(), sorted(self._reader_index.values())]

    def _new_filter(self, config: BaseModel) -> Any:
        from rfidloc.core.estimators.hf_mcl import HfMcl

        return HfMcl(config, self._tag_xy, _seed(self.seed, self.key, str(self.resets)))  # type: ignore[arg-type]

    def _close_period(self) -> set[str]:
        if self._period_start is None:
            return set()
        dets = sorted(self._detections)
        t = self._period_t
        self._period_start, self._period_t, self._detections = None, None, set()
        self.filter.update_observation(dets, t=t)
        self.last_seq = self._period_seq
        self._counted("observation")
        return {self.entity_id}

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        out: set[str] = set()
        for rnd in rounds:
            reader = self._reader_index.get((rnd.reader_id, rnd.antenna))
            if reader is None:
                continue
            if self._period_start is not None and rnd.t >= self._period_start + self._period_s:
                out |= self._close_period()
            if self._period_start is None:
                self._period_start = rnd.t
            self._period_t = max(rnd.t, self._period_t or rnd.t)
            for epc, _ in rnd.reads:
                tag = self._tag_index.get(epc)
                if tag is None:
                    self._unknown_epcs += 1
                else:
                    self._detections.add((reader, tag))
            self._period_seq = rnd.seq
        self._last_arrival = time.monotonic()
        return out

    def on_odometry(self, msg: wire.Odometry) -> set[str]:
        """Close the open period, then move (eq. 1's noise scales with the odometry interval,
        the time since the previous message when it is in (0, 5] s, else the period)."""
        out = self._close_period()
        dt = None if self._odom_t is None else msg.t - self._odom_t
        self._odom_t = msg.t
        self.filter.update_motion(
            msg.dx, msg.dy, msg.dtheta, dt=dt if dt is not None and 0 < dt <= 5.0 else None
        )
        self._counted("motion")
        self._last_arrival = time.monotonic()
        return out

    def wants_tick(self, now_mono: float) -> bool:
        return self._period_start is not None and now_mono - self._last_arrival > 2 * self._period_s

    def tick(self) -> set[str]:
        return self._close_period()

    def _estimate(self) -> Estimate:
        est = self.filter.estimate()
        quality = dict(est.quality) | {"unknown_epcs": float(self._unknown_epcs)}
        return Estimate(est.x, est.y, est.theta, est.cov, est.status, t=est.t, quality=quality)

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        if entities is not None and self.entity_id not in entities:
            return []
        return [self._output(self.entity_id, "robot", "world", self._estimate())]

    def entities(self) -> list[EntityInfo]:
        return [self._info(self.entity_id, "robot", self.filter.status)]

    def particles(self, entity_id: str, max_n: int | None) -> tuple[Any, Any, Any]:
        return self.filter.particles(max_n)  # type: ignore[no-any-return]

    def snapshot(self) -> dict[str, Any]:
        return {
            "filter": self.filter.snapshot(),
            "resets": self.resets,
            "updates": self.updates,
            "last_seq": self.last_seq,
            "unknown_epcs": self._unknown_epcs,
            "odom_t": self._odom_t,
            "period": [
                self._period_start,
                self._period_t,
                self._period_seq,
                sorted([r, t] for r, t in self._detections),
            ],
        }

    def restore(self, snap: dict[str, Any]) -> None:
        from rfidloc.core.estimators.hf_mcl import HfMcl

        self.filter = HfMcl.restore(snap["filter"])
        self.resets, self.updates = int(snap["resets"]), int(snap["updates"])
        self.last_seq, self._unknown_epcs = snap["last_seq"], int(snap["unknown_epcs"])
        self._odom_t = snap.get("odom_t")
        start, t, seq, dets = snap.get("period", [None, None, None, []])
        self._period_start, self._period_t, self._period_seq = start, t, seq
        self._detections = {(int(r), int(k)) for r, k in dets}

    def reset(self) -> None:
        self.resets += 1
        self._period_start, self._period_t, self._detections = None, None, set()
        self.filter = self._new_filter(self.config)

    def relocalise(self) -> None:
        """Global relocalisation: particles uniform over the map, heading uniform."""
        self.resets += 1
        self.filter = self._new_filter(self.config.model_copy(update={"initial_pose": None}))

    def initial_pose(self, x: float, y: float, theta: float, std: Sequence[float] | None) -> None:
        update: dict[str, Any] = {"initial_pose": (x, y, theta)}
        if std is not None:
            update["initial_std"] = tuple(std)
        self.resets += 1
        cfg = _validated(type(self.config), self.config.model_dump() | update, "initial_pose")
        self.filter = self._new_filter(cfg)


class UhfTagsAdapter(Adapter):
    """A robot's UHF tag tracker: one Deyle filter per tracked EPC; rounds grouped in sweeps."""

    kind = "uhf_tag_pf"
    entity_kind = "robot"

    def __init__(self, spec: ResolvedSpec, seed: int) -> None:
        super().__init__(spec, seed)
        site, robot = spec.site, spec.site.robot(spec.entity_id)
        assert robot is not None
        self._robot = robot
        pairs = _robot_antennas(site, robot.id, "uhf")
        self._antenna_index = {(rid, a.port): i for i, (rid, a) in enumerate(pairs)}
        self._levels: dict[str, list[float]] = {
            r.id: list(r.power_levels_dbm)
            for r in site.readers
            if r.robot == robot.id and r.band == "uhf"
        }
        self._sweep_size = (
            sum(len(self._levels[rid]) for rid, _ in pairs if self._levels[rid]) or None
        )
        self.filters: dict[str, Any] = {}
        self._tag_seq: dict[str, int | None] = {}
        self._attempts: list[tuple[int, float, frozenset[str]]] = []
        self._sweep_t: float | None = None
        self._sweep_started = 0.0
        for epc in robot.tracked_tags:
            self._track(epc)
        if getattr(self.config, "kernel", "numpy") == "numba":
            _warm_uhf_kernels(self.config)

    def owns(self, entity_id: str) -> bool:
        prefix = f"{self.entity_id}/tags/"
        return entity_id.startswith(prefix) and entity_id[len(prefix) :] in self.filters

    def _track(self, epc: str) -> Any | None:
        f = self.filters.get(epc)
        if f is None and len(self.filters) < self._robot.max_tracked_tags:
            from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter

            f = UhfTagFilter(self.config, _seed(self.seed, self.key, epc, str(self.resets)))  # type: ignore[arg-type]
            self.filters[epc] = f
            self._tag_seq[epc] = None
        return f

    def _close_sweep(self) -> set[str]:
        if not self._attempts:
            return set()
        attempts, self._attempts = self._attempts, []
        ant = np.array([a for a, _, _ in attempts], dtype=np.intp)
        tx = np.array([p for _, p, _ in attempts], dtype=float)
        seen = frozenset().union(*(s for _, _, s in attempts))
        if not self._robot.tracked_tags:
            for epc in sorted(seen):
                self._track(epc)
        touched = []
        for epc, f in self.filters.items():
            read = np.array([epc in s for _, _, s in attempts], dtype=bool)
            f.update_observation(ant, tx, read, t=self._sweep_t)
            if epc in seen:
                self._tag_seq[epc] = self.last_seq
            touched.append(epc)
        if touched:
            self._counted("observation")
        return {wire.tag_entity_id(self.entity_id, epc) for epc in touched}

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        out: set[str] = set()
        for rnd in rounds:
            ant = self._antenna_index.get((rnd.reader_id, rnd.antenna))
            if ant is None:
                continue
            power = rnd.tx_power_dbm
            levels = self._levels.get(rnd.reader_id, [])
            if power is None:
                if len(levels) != 1:
                    raise wire.WireError(
                        wire.DropReason.INVALID_FIELD,
                        f"tx_power_dbm: required for UHF reader {rnd.reader_id}",
                    )
                power = levels[0]
            repeated = any(a == ant and p == power for a, p, _ in self._attempts)
            overdue = (
                self._robot.sweep_period_s > 0
                and self._attempts
                and self._sweep_t is not None
                and rnd.t - self._sweep_started >= self._robot.sweep_period_s
            )
            if not batch and (repeated or overdue):
                out |= self._close_sweep()
            if not self._attempts:
                self._sweep_started = rnd.t
            self._attempts.append((ant, float(power), frozenset([epc for epc, _ in rnd.reads])))
            self._sweep_t = rnd.t
            self.last_seq = rnd.seq
            if not batch and self._sweep_size and len(self._attempts) >= self._sweep_size:
                out |= self._close_sweep()
        if batch:
            out |= self._close_sweep()
        self._last_arrival = time.monotonic()
        return out

    def on_odometry(self, msg: wire.Odometry) -> set[str]:
        out = self._close_sweep()
        for f in self.filters.values():
            f.update_motion(msg.dx, msg.dy, msg.dtheta)
        self._counted("motion")
        self._last_arrival = time.monotonic()
        return out

    def wants_tick(self, now_mono: float) -> bool:
        period = self._robot.sweep_period_s
        return bool(self._attempts) and period > 0 and now_mono - self._last_arrival > period

    def tick(self) -> set[str]:
        return self._close_sweep()

    def _tag_output(self, epc: str) -> Output:
        return Output(
            wire.tag_entity_id(self.entity_id, epc),
            "tag",
            f"robot/{self.entity_id}",
            self.filters[epc].estimate(),
            self.kind,
            self.variant,
            self._tag_seq.get(epc),
        )

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        return [
            self._tag_output(epc)
            for epc in self.filters
            if entities is None or wire.tag_entity_id(self.entity_id, epc) in entities
        ]

    def entities(self) -> list[EntityInfo]:
        return [
            self._info(wire.tag_entity_id(self.entity_id, epc), "tag", f.status)
            for epc, f in self.filters.items()
        ]

    def particles(self, entity_id: str, max_n: int | None) -> tuple[Any, Any, Any]:
        epc = entity_id.rsplit("/", 1)[-1]
        if epc not in self.filters:
            raise KeyError(entity_id)
        return self.filters[epc].particles(max_n)  # type: ignore[no-any-return]

    def snapshot(self) -> dict[str, Any]:
        return {
            "filters": {epc: f.snapshot() for epc, f in self.filters.items()},
            "tag_seq": self._tag_seq,
            "resets": self.resets,
            "updates": self.updates,
            "last_seq": self.last_seq,
            "sweep": {
                "attempts": [[a, p, sorted(seen)] for a, p, seen in self._attempts],
                "t": self._sweep_t,
                "started": self._sweep_started,
            },
        }

    def restore(self, snap: dict[str, Any]) -> None:
        from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter

        self.filters = {epc: UhfTagFilter.restore(s) for epc, s in snap["filters"].items()}
        self._tag_seq = dict(snap["tag_seq"])
        self.resets, self.updates = int(snap["resets"]), int(snap["updates"])
        self.last_seq = snap["last_seq"]
        sweep = snap.get("sweep", {"attempts": [], "t": None, "started": 0.0})
        self._attempts = [(int(a), float(p), frozenset(seen)) for a, p, seen in sweep["attempts"]]
        self._sweep_t, self._sweep_started = sweep["t"], float(sweep["started"])

    def reset(self) -> None:
        """Forget every tag hypothesis: filters start over from the uniform prior."""
        self.resets += 1
        self._attempts = []
        self.filters, self._tag_seq = {}, {}
        for epc in self._robot.tracked_tags:
            self._track(epc)


class MapMatchAdapter(Adapter):
    """An object's power-map matcher: one observation per round of its observing antenna."""

    kind = "map_match"
    entity_kind = "object"

    def __init__(self, spec: ResolvedSpec, seed: int, resources: Resources | None = None) -> None:
        super().__init__(spec, seed)
        obj = spec.site.object(spec.entity_id)
        assert obj is not None
        self._epcs = [t.epc for t in obj.tags]
        self._cache = resources.power_maps if resources is not None else None
        self.matcher = self._new_matcher()
        # Build the shared table's lazy search structures at site load, not during the
        # first rounds (once per cached table; ~2 s of CPU on a 1M-cell map).
        _ = self.matcher.power_map.tree, self.matcher.power_map.cell_frames

    def _new_matcher(self) -> Any:
        from rfidloc.core.estimators.map_match import MapMatcher

        return MapMatcher(
            self.config,  # type: ignore[arg-type]
            _seed(self.seed, self.key, str(self.resets)),
            self._cache,
        )

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        for rnd in rounds:
            best = _peak_rssi(rnd)
            self.matcher.update_observation([best.get(e) for e in self._epcs], t=rnd.t)
            self.last_seq = rnd.seq
            self._counted("observation")
        return {self.entity_id} if rounds else set()

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        if entities is not None and self.entity_id not in entities:
            return []
        if self.matcher.current_pose() is None:
            return []
        return [self._output(self.entity_id, "object", "world", self.matcher.estimate())]

    def entities(self) -> list[EntityInfo]:
        return [self._info(self.entity_id, "object", self.matcher.status)]

    def snapshot(self) -> dict[str, Any]:
        return {
            "matcher": self.matcher.snapshot(),
            "resets": self.resets,
            "updates": self.updates,
            "last_seq": self.last_seq,
        }

    def restore(self, snap: dict[str, Any]) -> None:
        from rfidloc.core.estimators.map_match import MapMatcher

        self.matcher = MapMatcher.restore(snap["matcher"], self._cache)
        self.resets, self.updates = int(snap["resets"]), int(snap["updates"])
        self.last_seq = snap["last_seq"]

    def reset(self) -> None:
        """Forget the pose (and the RSSI averaging window)."""
        self.resets += 1
        self.matcher = self._new_matcher()


class MapMatchGroupAdapter(Adapter):
    """The map matchers of every object one fixed reader observes, in one slot.

    The rounds of a payload (one per antenna) update all of them with one batched k-d search
    per shared table (:meth:`MapMatcher.update_many`; the same cells as one search each, and
    each object's rounds still in order), and their poses leave in one batch. Each object
    keeps its own :class:`MapMatchAdapter` (seed, state, snapshot, actions), so the results
    equal those of one adapter per object.
    """

    kind = "map_match"
    entity_kind = "object"

    def __init__(
        self, specs: list[ResolvedSpec], seed: int, resources: Resources | None = None
    ) -> None:
        site = specs[0].site
        seen = [site.object(s.entity_id).observed_by for s in specs]  # type: ignore[union-attr]
        group = ResolvedSpec(
            "map_match", group_id(seen[0].reader), specs[0].variant, specs[0].config, site
        )
        super().__init__(group, seed)
        self.members = {s.entity_id: MapMatchAdapter(s, seed, resources) for s in specs}
        self._by_antenna: dict[int, list[MapMatchAdapter]] = {}
        for spec, where in zip(specs, seen, strict=True):
            self._by_antenna.setdefault(where.antenna, []).append(self.members[spec.entity_id])

    @property
    def fingerprint(self) -> str:
        return _fingerprint(
            self.config, sorted((k, m.fingerprint) for k, m in self.members.items())
        )

    def owns(self, entity_id: str) -> bool:
        return entity_id in self.members

    def routed_entities(self) -> list[str]:
        return list(self.members)

    def for_entity(self, entity_id: str) -> Adapter:
        return self.members.get(entity_id, self)

    def take_update_counts(self) -> list[str]:
        return [u for m in self.members.values() for u in m.take_update_counts()]

    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        todo: list[tuple[MapMatchAdapter, list[float | None], wire.QueuedRound]] = []
        dirty: set[str] = set()
        for rnd in rounds:
            members = self._by_antenna.get(rnd.antenna, [])
            if any(m.entity_id in dirty for m in members):
                self._match(todo)  # an object's second round waits for its first
                todo, dirty = [], set()
            best = _peak_rssi(rnd)
            todo += [(m, [best.get(e) for e in m._epcs], rnd) for m in members]
            dirty.update(m.entity_id for m in members)
        self._match(todo)
        return set(self.members) if rounds else set()

    @staticmethod
    def _match(todo: list[tuple[MapMatchAdapter, list[float | None], wire.QueuedRound]]) -> None:
        if not todo:
            return
        matchers = [m.matcher for m, _, _ in todo]
        matchers[0].update_many(matchers, [r for _, r, _ in todo], [rnd.t for _, _, rnd in todo])
        for m, _, rnd in todo:
            m.last_seq = rnd.seq
            m._counted("observation")

    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        return [
            o
            for k, m in self.members.items()
            if entities is None or k in entities
            for o in m.outputs()
        ]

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


def group_id(reader: str) -> str:
    """Slot id of the objects observed by one fixed reader (no object id contains '/')."""
    return f"reader/{reader}"


@dataclass
class Resources:
    """Shared, read-only helpers owned by the engine (the map matchers' table cache)."""

    power_maps: Any = None

    @classmethod
    def create(cls, max_power_maps: int = 8) -> Resources:
        """A fresh set of resources."""
        try:
            from rfidloc.core.estimators.map_match import PowerMapCache
        except ImportError:
            return cls()
        return cls(power_maps=PowerMapCache(max_entries=max_power_maps))


def build_adapters(
    specs: list[ResolvedSpec], *, seed: int, resources: Resources | None = None
) -> list[Adapter]:
    """The service's adapters: one per robot estimator, one per observing fixed reader."""
    out: list[Adapter] = []
    by_reader: dict[str, list[ResolvedSpec]] = {}
    for spec in specs:
        if spec.kind != "map_match":
            out.append(build_adapter(spec, seed=seed, resources=resources))
            continue
        obj = spec.site.object(spec.entity_id)
        assert obj is not None
        by_reader.setdefault(obj.observed_by.reader, []).append(spec)
    out += [MapMatchGroupAdapter(g, seed, resources) for g in by_reader.values()]
    return out


def build_adapter(spec: ResolvedSpec, *, seed: int, resources: Resources | None = None) -> Adapter:
    """The adapter for one resolved estimator."""
    if spec.kind == "hf_mcl":
        return HfMclAdapter(spec, seed)
    if spec.kind == "uhf_tag_pf":
        return UhfTagsAdapter(spec, seed)
    return MapMatchAdapter(spec, seed, resources)


def validate_site(site: Site) -> list[ResolvedSpec]:
    """Full validation of a site: the document and every estimator config it implies."""
    return resolve_site(site)
