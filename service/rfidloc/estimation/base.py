"""The estimator plug-in contract, after Nav2 AMCL's plug-in models, and what feeders share.

An :class:`EstimatorPlugin` is everything the rest of rfidloc knows about one estimator
kind: the entity kind its poses describe, its core config class, its named variants (config
overlays), which entities of a site it runs and which readers feed them (its routing rule),
the config fields the site determines (:meth:`EstimatorPlugin.derive`), its site checks, and
how to build its :class:`Feeder` s. A feeder turns routed wire messages (read rounds,
odometry) into calls of one core estimator (or a group of them) and its estimates into
:class:`Output` s; it holds no threads, no clocks and no I/O, so the same feeders run inside
the service (scheduled by its engine) and offline (:mod:`rfidloc.estimation.offline`).
"""

from __future__ import annotations

import hashlib
import json
import zlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from math import isfinite
from typing import TYPE_CHECKING, Any, Generic, Literal, TypeVar, cast

import numpy as np
from pydantic import BaseModel, ValidationError

from rfidloc import wire
from rfidloc.core.types import Estimate, Estimator, FloatArray, Status

if TYPE_CHECKING:
    from rfidloc.sites import AntennaSpec, EstimatorSpec, Site

EntityKind = Literal["robot", "object", "tag"]
"""What an estimator's poses describe: a robot (world frame), an object (world frame) or a
tag: one a robot tracks (robot frame, ``{robot}/tags/{EPC}``) or one of the site's tags
located from fixed antennas (world frame, its EPC)."""

C = TypeVar("C", bound=BaseModel)
E = TypeVar("E", bound=Estimator)
T = TypeVar("T")

FAITHFUL = "faithful"
"""The variant every estimator has: its paper, no overlay."""


class ActionNotSupported(Exception):
    """The estimator has no such action (the API answers 409)."""


@dataclass(frozen=True)
class Route:
    """Where a reader's antenna feeds: an estimator (``kind``) of one entity."""

    kind: str
    entity_id: str


@dataclass(frozen=True)
class Output:
    """One estimate ready to publish."""

    entity_id: str
    kind: EntityKind
    frame: str
    estimate: Estimate
    estimator: str
    variant: str
    source_seq: int | None

    def pose_message(self, site: str, now: float) -> wire.PoseMessage:
        """The wire message (``t_update = now``) of :meth:`pose_doc`, validated."""
        return wire.PoseMessage.model_validate(self.pose_doc(site, now))

    def pose_doc(self, site: str, now: float) -> dict[str, Any]:
        """The wire message as its JSON document (``PoseMessage.model_dump(mode="json")``,
        built without a model): ``t_update = now``; non-finite covariance entries become
        1e9, other non-finite optional fields None (:func:`_finite_or_none`), non-finite
        quality entries are left out (``x``, ``y`` as they are: :meth:`pose_payload` refuses
        them non-finite)."""
        e = self.estimate
        cov = np.asarray(e.cov, dtype=float).reshape(3, 3).tolist()
        if not all(map(isfinite, cov[0] + cov[1] + cov[2])):  # rare: no array pass
            cov = [[c if isfinite(c) else 1e9 for c in row] for row in cov]
        return {
            "v": wire.WIRE_VERSION,
            "site": site,
            "entity_id": self.entity_id,
            "kind": self.kind,
            "frame": self.frame,
            "t": _finite_or_none(e.t),
            "t_update": float(now),
            "x": float(e.x),
            "y": float(e.y),
            "theta": _finite_or_none(e.theta),
            "cov": cov,
            "range_m": _finite_or_none(e.range_m),
            "bearing_rad": _finite_or_none(e.bearing_rad),
            "estimator": self.estimator,
            "variant": self.variant,
            "status": e.status.value,
            "quality": {k: q for k, v in e.quality.items() if isfinite(q := float(v))},
            "source_seq": self.source_seq,
        }

    def pose_payload(self, site: str, now: float) -> tuple[dict[str, Any], bytes]:
        """:meth:`pose_doc` and its JSON (:func:`wire.encode_pose_doc`): the one way a pose
        is encoded. ``ValueError`` when ``x``, ``y`` or ``now`` is not finite; the
        document's other numbers are finite by construction."""
        doc = self.pose_doc(site, now)
        if not (isfinite(doc["x"]) and isfinite(doc["y"]) and isfinite(doc["t_update"])):
            raise ValueError(f"pose of {self.entity_id}: a number is NaN or infinite")
        return doc, wire.encode_pose_doc(doc)


def _finite_or_none(value: float | None) -> float | None:
    """An optional field of a pose: ``value`` as a float, None when it is None or not finite."""
    return None if value is None or not isfinite(v := float(value)) else v


@dataclass(frozen=True)
class EntityInfo:
    """What ``GET /entities`` lists of one entity (the service adds when it last updated:
    ``counted_by`` names the feeder whose update counts it follows)."""

    entity_id: str
    kind: EntityKind
    estimator: str
    variant: str
    status: str
    updates: int
    counted_by: str


@dataclass(frozen=True)
class ResolvedSpec:
    """An estimator of one entity with its validated config."""

    kind: str
    entity_id: str
    variant: str
    config: BaseModel
    site: Site


class Resources:
    """Shared, read-only helpers of the feeders of one engine or offline run (e.g. the map
    matchers' power-map cache), each made on first use by the plug-in that needs it."""

    def __init__(self) -> None:
        self._items: dict[str, object] = {}

    def get(self, name: str, make: Callable[[], T]) -> T:
        """The resource called ``name``, made by ``make()`` the first time."""
        if name not in self._items:
            self._items[name] = make()
        return cast(T, self._items[name])


# ---------------------------------------------------------------- configs and variants


def overlay(base: Mapping[str, Any], *layers: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with each layer laid over it in turn: a mapping laid over a mapping merges
    key by key (a nested config in a layer contributes only the fields it sets), anything
    else replaces."""
    out = dict(base)
    for layer in layers:
        for key, value in layer.items():
            below = out.get(key)
            if isinstance(value, Mapping) and isinstance(below, Mapping):
                out[key] = overlay(below, value)
            else:
                out[key] = value
    return out


def validated(model: type[C], fields: Mapping[str, Any], where: str) -> C:
    """``model`` validated from ``fields``; errors name ``where`` and the field."""
    try:
        return model.model_validate(fields)
    except ValidationError as exc:
        msgs = "; ".join(
            f"{where}.{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in exc.errors()
        )
        raise ValueError(msgs) from None


def derive_seed(base: int, *parts: str) -> int:
    """A filter's seed from the service seed and its identity (stable across processes)."""
    return (base * 1_000_003 + zlib.crc32("/".join(parts).encode())) % (2**63)


IMPLEMENTATION_FIELDS = frozenset({"kernel"})
"""Config fields that choose how a step is computed, not what it computes (the compiled and
reference kernels are tested equal): a snapshot restores across them."""


def fingerprint(config: BaseModel, extra: object = None) -> str:
    """Hash of a config (and whatever else a snapshot depends on), its
    :data:`IMPLEMENTATION_FIELDS` left out."""
    fields = config.model_dump(mode="json", exclude=set(IMPLEMENTATION_FIELDS))
    doc = json.dumps([fields, extra], sort_keys=True, default=str)
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


def robot_antennas(site: Site, robot_id: str, band: str) -> list[tuple[str, AntennaSpec]]:
    """(reader id, antenna) pairs of a robot's readers of one band, in site order."""
    return [
        (r.id, a)
        for r in site.readers
        if r.robot == robot_id and r.band == band
        for a in r.antennas
    ]


# ---------------------------------------------------------------- the plug-in


class EstimatorPlugin(ABC, Generic[C]):
    """One estimator kind, as the rest of rfidloc sees it (see the module docstring).

    A plug-in whose ``entity_kind`` is ``"object"`` runs on the site's objects (their
    ``estimator``); the others on robots (one entry of a robot's ``estimators``).
    """

    kind: str
    """The name sites, poses and the API use (``EstimatorSpec.kind``)."""
    entity_kind: EntityKind
    config_class: type[C]
    """The core estimator's pydantic config; ``estimator.params`` are its fields."""
    variants: Mapping[str, Mapping[str, Any]]
    """Named presets: config overlays (``faithful`` is ``{}``); a site's own ``variants``
    are overlays of the same kind."""
    band: Literal["hf", "uhf"] | None = None
    """The band of the robot's readers that feed it (robot estimators)."""

    on_fixed_tags: bool = False
    """True when it runs on the site's ``tags`` (tags localised from fixed antennas)."""

    @property
    def on_objects(self) -> bool:
        """True when it runs on the site's objects, else on robots (or the site's tags)."""
        return self.entity_kind == "object"

    def entities(self, site: Site) -> list[tuple[str, EstimatorSpec]]:
        """The entity ids of ``site`` it runs, with their estimator spec, in site order."""
        if self.on_objects:
            return [(o.id, o.estimator) for o in site.objects if o.estimator.kind == self.kind]
        if self.on_fixed_tags:
            return [(t.epc, t.estimator) for t in site.tags if t.estimator.kind == self.kind]
        return [(r.id, e) for r in site.robots for e in r.estimators if e.kind == self.kind]

    def routes(self, site: Site, reader_id: str, antenna: int) -> list[str]:
        """The entities one antenna of one reader feeds (the routing rule): by default, a
        robot's readers of the plug-in's ``band`` feed its estimator on that robot."""
        reader = site.reader(reader_id)
        if reader is None or reader.robot is None or reader.band != self.band:
            return []
        robot = site.robot(reader.robot)
        return [reader.robot] if robot is not None and robot.estimator(self.kind) else []

    @abstractmethod
    def derive(self, site: Site, entity_id: str) -> dict[str, Any]:
        """The config fields the site determines for ``entity_id`` (antenna positions, tag
        maps, ...); the variant and the entity's ``params`` are laid over them."""

    def check_site(self, site: Site) -> None:
        """Raise ValueError naming the site field when the site cannot feed this estimator
        (called from the site's own validation for every kind it uses). By default: each
        robot running it carries a reader of the plug-in's band."""
        if self.band is None or self.on_objects:
            return
        carried = {(r.robot, r.band) for r in site.readers if r.robot is not None}
        for i, robot in enumerate(site.robots):
            if robot.estimator(self.kind) is not None and (robot.id, self.band) not in carried:
                raise ValueError(f"robots[{i}].estimators: {self.kind} needs a {self.band} reader")

    def needs_tx_power(self, site: Site, reader_id: str, antenna: int) -> bool:
        """Whether rounds of this antenna must carry ``tx_power_dbm`` (checked at ingest)."""
        return False

    def config(self, fields: Mapping[str, Any], variant: str = FAITHFUL, where: str = "") -> C:
        """The config from ``fields`` with the named built-in variant laid over them."""
        if variant not in self.variants:
            known = ", ".join(self.variants)
            raise ValueError(f"{where}variant: unknown {self.kind} variant {variant!r}; {known}")
        return validated(self.config_class, overlay(fields, self.variants[variant]), where)

    def with_variant(self, config: C, variant: str) -> C:
        """``config`` with the named built-in variant laid over it."""
        return self.config(config.model_dump(), variant)

    @abstractmethod
    def feeder(self, spec: ResolvedSpec, *, seed: int, resources: Resources) -> Feeder[Any]:
        """The feeder of one resolved estimator."""

    def feeders(
        self, specs: Sequence[ResolvedSpec], *, seed: int, resources: Resources
    ) -> list[Feeder[Any]]:
        """The feeders of every resolved estimator of this kind in a site (one each by
        default; a plug-in may group several entities into one feeder)."""
        return [self.feeder(s, seed=seed, resources=resources) for s in specs]


# ---------------------------------------------------------------- the feeder


class Feeder(ABC, Generic[E]):
    """One estimator slot of one entity (a robot, an object, a robot's tags) or a group.

    Update hooks return the entity ids whose estimate changed; the caller asks for their
    :meth:`outputs` once per batch of updates, so bursts cost one estimate.
    """

    entity_kind: EntityKind

    def __init__(self, spec: ResolvedSpec, seed: int) -> None:
        self.spec = spec
        self.kind = spec.kind
        self.entity_id = spec.entity_id
        self.variant = spec.variant
        self.seed = seed
        self.resets = 0
        self.updates = 0
        self.last_seq: int | None = None
        self._update_counts: list[tuple[str, str]] = []

    @property
    def key(self) -> str:
        """Snapshot key: ``{kind}:{entity_id}``."""
        return f"{self.kind}:{self.entity_id}"

    @property
    def fingerprint(self) -> str:
        """Hash of the config; a snapshot is only restored into the same config."""
        return fingerprint(self.spec.config, self._fingerprint_extra())

    def _fingerprint_extra(self) -> object:
        return None

    def owns(self, entity_id: str) -> bool:
        """Whether this feeder publishes ``entity_id``."""
        return entity_id == self.entity_id

    def routed_entities(self) -> list[str]:
        """The site entities (routing targets) this feeder serves."""
        return [self.entity_id]

    def for_entity(self, entity_id: str) -> Feeder[Any]:
        """The feeder an action on ``entity_id`` applies to (a group's member; else self)."""
        return self

    def _counted(self, update: str) -> None:
        self._update_counts.append((self.entity_id, update))
        self.updates += 1

    def take_update_counts(self) -> list[tuple[str, str]]:
        """(feeder entity id, update kind) of the updates done since the last call."""
        out, self._update_counts = self._update_counts, []
        return out

    @abstractmethod
    def on_rounds(self, rounds: list[wire.QueuedRound], *, batch: bool) -> set[str]:
        """Rounds of the readers routed here (``batch``: one JSON-array payload)."""

    def on_odometry(self, msg: wire.Motion) -> set[str]:
        """The robot moved."""
        raise ActionNotSupported(f"{self.kind} takes no odometry")

    def wants_tick(self, idle_s: float) -> bool:
        """True when a partly filled period or sweep, idle for ``idle_s`` (no round or
        odometry since), should close."""
        return False

    def tick(self) -> set[str]:
        """Close an idle period or sweep."""
        return set()

    @abstractmethod
    def outputs(self, entities: set[str] | None = None) -> list[Output]:
        """Current estimates of ``entities`` (all when None)."""

    @abstractmethod
    def entities(self) -> list[EntityInfo]:
        """The entities this feeder publishes, with their status."""

    def particles(
        self, entity_id: str, max_n: int | None
    ) -> tuple[FloatArray, FloatArray | None, FloatArray]:
        """(xy, theta or None, weights) of a particle filter's set."""
        raise ActionNotSupported(f"{self.kind} has no particles")

    @abstractmethod
    def snapshot(self) -> dict[str, Any]:
        """JSON-safe state; :meth:`restore` continues bit-exactly."""

    @abstractmethod
    def restore(self, snap: dict[str, Any]) -> None:
        """Continue from a :meth:`snapshot` of a feeder with the same fingerprint."""

    @abstractmethod
    def reset(self) -> None:
        """Start over from the configured prior."""

    def relocalise(self) -> None:
        """Forget the pose (global relocalisation where the estimator has one)."""
        self.reset()

    def initial_pose(self, x: float, y: float, theta: float, std: Sequence[float] | None) -> None:
        """Start over around a known pose."""
        raise ActionNotSupported(f"{self.kind} takes no initial pose")

    def _output(self, entity_id: str, frame: str, est: Estimate) -> Output:
        return Output(
            entity_id, self.entity_kind, frame, est, self.kind, self.variant, self.last_seq
        )

    def _info(self, entity_id: str, status: Status, kind: EntityKind | None = None) -> EntityInfo:
        return EntityInfo(
            entity_id,
            kind or self.entity_kind,
            self.kind,
            self.variant,
            status.value,
            self.updates,
            self.entity_id,
        )
