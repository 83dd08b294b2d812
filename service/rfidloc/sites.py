"""The site document: readers, robots, objects, floor tag maps and estimator variants.

One validated pydantic document, loaded from YAML at start-up (``rfidloc serve --site``) or
sent over REST (``PUT /api/v1/sites/{site}``). Cross-field errors name the offending field.
Routing (which reader feeds which estimator) is derived from it by each estimator's plug-in
(:func:`rfidloc.estimation.routes`).

Estimator kinds are the names in :data:`rfidloc.estimation.ESTIMATORS`; validation checks
them, and runs each plug-in's site checks, through that registry (imported when a document
is validated: the estimation layer imports this module, not the other way round). Estimator
parameters (``estimator.params``) are the fields of the estimator's own pydantic config
class; :func:`rfidloc.estimation.resolve_site` builds and validates that config from the
site, so a parameter has exactly one definition (the estimator's).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, Self

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from rfidloc.core.antenna import AntennaPattern
from rfidloc.core.hf import lattice_pitch
from rfidloc.core.pathloss import PathLossModel
from rfidloc.wire import Epc, Identifier

if TYPE_CHECKING:
    from rfidloc.estimation.base import EstimatorPlugin


def _estimator(kind: str) -> EstimatorPlugin[Any]:
    """The registered plug-in of ``kind`` (ValueError naming the known kinds)."""
    from rfidloc.estimation import plugin

    return plugin(kind)


def _registered(kind: str) -> str:
    _estimator(kind)
    return kind


EstimatorKind = Annotated[
    str, AfterValidator(_registered), Field(description="an estimator kind (rfidloc.estimation)")
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Pose2D(_Strict):
    """A planar pose (metres, radians); ``z`` is the height above the floor."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    theta: float = Field(default=0.0, description="heading / antenna boresight azimuth, rad")


class AntennaSpec(_Strict):
    """One antenna port of a reader, posed in its mount frame (world or robot)."""

    port: int = Field(ge=1, description="LLRP AntennaID")
    pose: Pose2D = Field(default_factory=Pose2D)
    pattern: AntennaPattern | None = Field(
        default=None, description="gain pattern (core.antenna); None: the estimator's default"
    )
    detection_radius_m: float | None = Field(
        default=None, gt=0, description="HF: radius of the detection sphere (Mi eq. 5)"
    )


class ReaderSpec(_Strict):
    """A reader: fixed in the world (``robot`` unset) or mounted on a robot."""

    id: Identifier
    band: Literal["uhf", "hf"] = "uhf"
    robot: Identifier | None = Field(default=None, description="robot it is mounted on")
    frequency_mhz: float | None = Field(
        default=None, gt=0, description="carrier; None: the estimator's default"
    )
    cable_loss_db: float | None = Field(
        default=None, le=0, description="cable gain, dB (negative = loss, Deyle's CL)"
    )
    power_levels_dbm: list[float] = Field(
        default_factory=list, description="UHF transmit power sweep, dBm"
    )
    antennas: list[AntennaSpec] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique_ports(self) -> Self:
        ports = [a.port for a in self.antennas]
        dup = sorted({p for p in ports if ports.count(p) > 1})
        if dup:
            raise ValueError(f"antennas: port {dup[0]} listed twice")
        if len(set(self.power_levels_dbm)) != len(self.power_levels_dbm):
            raise ValueError("power_levels_dbm: a power level is listed twice")
        return self

    def antenna(self, port: int) -> AntennaSpec | None:
        """The antenna on ``port``, or None."""
        return next((a for a in self.antennas if a.port == port), None)


class EstimatorSpec(_Strict):
    """Which estimator runs, which variant, and overrides of its config fields."""

    kind: EstimatorKind
    variant: str = Field(default="faithful", description="'faithful' or a site variant's name")
    params: dict[str, Any] = Field(default_factory=dict)


class VariantSpec(_Strict):
    """A named set of estimator parameters that entities can refer to."""

    name: Identifier
    kind: EstimatorKind
    params: dict[str, Any] = Field(default_factory=dict)


class RobotSpec(_Strict):
    """A robot: its estimators (HF floor-map MCL and/or UHF tag tracking) and motion noise."""

    id: Identifier
    floor_map: Identifier | None = Field(default=None, description="floor map its MCL uses")
    motion_noise: dict[str, float] = Field(
        default_factory=dict, description="motion-noise fields of the estimator's config"
    )
    estimators: list[EstimatorSpec] = Field(min_length=1)
    tracked_tags: list[Epc] = Field(
        default_factory=list, description="UHF: EPCs to track (empty: every EPC seen)"
    )
    max_tracked_tags: int = Field(default=256, ge=1)
    sweep_period_s: float = Field(
        default=0.0, ge=0, description="UHF: close a sweep after this long (0: by content)"
    )
    hf_period_s: float = Field(
        default=0.05, gt=0, description="HF MCL sampling period (Mi's delta t)"
    )

    @model_validator(mode="after")
    def _one_of_each(self) -> Self:
        kinds = [e.kind for e in self.estimators]
        for kind in kinds:
            if _estimator(kind).on_objects:
                raise ValueError(f"estimators: {kind} localises objects, not robots")
        if len(set(kinds)) != len(kinds):
            raise ValueError("estimators: one estimator of each kind per robot")
        return self

    def estimator(self, kind: str) -> EstimatorSpec | None:
        """The robot's estimator of ``kind``, or None."""
        return next((e for e in self.estimators if e.kind == kind), None)


class ObjectTag(_Strict):
    """A tag on an object, at (x, y) in the object frame (Saab: tag 1 is the pivot)."""

    epc: Epc
    x: float
    y: float


class AntennaRef(_Strict):
    """A reader's antenna port."""

    reader: Identifier
    antenna: int = Field(ge=1)


class ObjectSpec(_Strict):
    """An object localised by the map matcher from one fixed antenna's RSSI."""

    id: Identifier
    tags: list[ObjectTag] = Field(min_length=3)
    observed_by: AntennaRef
    path_loss: PathLossModel | None = Field(
        default=None, description="log-distance model (core.pathloss); None: estimator default"
    )
    estimator: EstimatorSpec = Field(
        default_factory=lambda: EstimatorSpec(kind="map_match"), validate_default=True
    )

    @model_validator(mode="after")
    def _check(self) -> Self:
        if not _estimator(self.estimator.kind).on_objects:
            raise ValueError(f"estimator.kind: {self.estimator.kind} does not localise objects")
        epcs = [t.epc for t in self.tags]
        dup = sorted({e for e in epcs if epcs.count(e) > 1})
        if dup:
            raise ValueError(f"tags: EPC {dup[0]} listed twice")
        return self


class FloorTag(_Strict):
    """A floor tag at a known world position."""

    epc: Epc
    x: float
    y: float
    z: float = 0.0


MAX_LATTICE_TAGS = 1_000_000
"""Largest floor lattice a site may declare (100 m x 100 m at Mi's densest 0.1 m pitch): an
estimator holds every lattice tag, so an unbounded ``nx x ny`` would let one site document
take the service's memory."""


class Lattice(_Strict):
    """A square lattice of floor tags; EPCs are ``epc_prefix`` + row-major index in hex."""

    origin_x: float = 0.0
    origin_y: float = 0.0
    nx: int = Field(ge=1)
    ny: int = Field(ge=1)
    spacing_m: float | None = Field(default=None, gt=0)
    density_per_m2: float | None = Field(default=None, gt=0, description="pitch 1/sqrt(density)")
    z: float = 0.0
    epc_prefix: Annotated[str, Field(pattern=r"^[0-9A-Fa-f]{0,56}$")] = "F100"

    @model_validator(mode="after")
    def _pitch(self) -> Self:
        if (self.spacing_m is None) == (self.density_per_m2 is None):
            raise ValueError("spacing_m: give exactly one of spacing_m or density_per_m2")
        if self.nx * self.ny > MAX_LATTICE_TAGS:
            raise ValueError(
                f"nx, ny: a lattice of at most {MAX_LATTICE_TAGS:,} tags "
                f"(nx x ny = {self.nx * self.ny:,})"
            )
        return self

    @property
    def pitch_m(self) -> float:
        """Lattice pitch in metres."""
        if self.spacing_m is not None:
            return self.spacing_m
        assert self.density_per_m2 is not None
        return lattice_pitch(self.density_per_m2)

    @property
    def _digits(self) -> int:
        return max(4, len(f"{self.nx * self.ny - 1:X}"))

    def contains_epc(self, epc: str) -> bool:
        """Whether ``epc`` (upper case) is one of the lattice's, without generating them."""
        prefix = self.epc_prefix.upper()
        index = epc[len(prefix) :]
        if not epc.startswith(prefix) or len(index) != self._digits:
            return False
        return int(index, 16) < self.nx * self.ny  # an Epc is hex digits

    def tags(self) -> list[FloorTag]:
        """The generated tags, row-major (x fastest).

        Memoised per lattice value (a site's estimators ask for the same lattice many
        times; regenerating a few thousand validated tags each time dominated site loading).
        """
        key = (self.origin_x, self.origin_y, self.nx, self.ny, self.pitch_m, self.z)
        return list(_lattice_tags(*key, self.epc_prefix, self._digits))


@functools.lru_cache(maxsize=16)
def _lattice_tags(
    origin_x: float,
    origin_y: float,
    nx: int,
    ny: int,
    pitch: float,
    z: float,
    prefix: str,
    digits: int,
) -> tuple[FloorTag, ...]:
    return tuple(
        FloorTag(
            epc=f"{prefix}{j * nx + i:0{digits}X}",
            x=origin_x + i * pitch,
            y=origin_y + j * pitch,
            z=z,
        )
        for j in range(ny)
        for i in range(nx)
    )


class FloorMap(_Strict):
    """Floor tags for HF MCL: an explicit list, a lattice, or both."""

    id: Identifier
    tags: list[FloorTag] = Field(default_factory=list)
    lattice: Lattice | None = None

    @model_validator(mode="after")
    def _nonempty(self) -> Self:
        if not self.tags and self.lattice is None:
            raise ValueError("tags: a floor map needs tags or a lattice")
        epcs = [t.epc for t in self.tags]  # the lattice's own are distinct by construction
        if len(set(epcs)) != len(epcs):
            raise ValueError("tags: an EPC appears twice in the floor map")
        lattice = self.lattice
        if lattice is not None and (twice := next(filter(lattice.contains_epc, epcs), None)):
            raise ValueError(f"tags: EPC {twice} is also one of the lattice's")
        return self

    def all_tags(self) -> list[FloorTag]:
        """Explicit tags followed by the lattice's."""
        return list(self.tags) + (self.lattice.tags() if self.lattice else [])


class Site(_Strict):
    """A whole site. ``name`` is the ``{site}`` key chunk."""

    v: Literal[1] = 1
    name: Identifier
    description: str = ""
    readers: list[ReaderSpec] = Field(default_factory=list)
    robots: list[RobotSpec] = Field(default_factory=list)
    objects: list[ObjectSpec] = Field(default_factory=list)
    floor_maps: list[FloorMap] = Field(default_factory=list)
    variants: list[VariantSpec] = Field(default_factory=list)

    @model_validator(mode="after")
    def _cross_check(self) -> Self:
        _unique("readers", [r.id for r in self.readers])
        _unique("robots", [r.id for r in self.robots])
        _unique("objects", [o.id for o in self.objects])
        _unique("floor_maps", [m.id for m in self.floor_maps])
        _unique("variants", [v.name for v in self.variants])
        robots = {r.id: r for r in self.robots}
        readers = {r.id: r for r in self.readers}
        maps = {m.id for m in self.floor_maps}
        variants = {v.name: v for v in self.variants}
        for i, reader in enumerate(self.readers):
            if reader.robot is not None and reader.robot not in robots:
                raise ValueError(f"readers[{i}].robot: unknown robot {reader.robot!r}")
        mounted: dict[str, list[ReaderSpec]] = {}
        for reader in self.readers:
            if reader.robot is not None:
                mounted.setdefault(reader.robot, []).append(reader)
        for i, robot in enumerate(self.robots):
            own = mounted.get(robot.id, [])
            if not own:
                raise ValueError(f"robots[{i}]: robot {robot.id!r} has no readers")
            if robot.floor_map is not None and robot.floor_map not in maps:
                raise ValueError(f"robots[{i}].floor_map: unknown floor map {robot.floor_map!r}")
            for j, est in enumerate(robot.estimators):
                _check_variant(f"robots[{i}].estimators[{j}].variant", est, variants)
        claimed: dict[str, str] = {}
        for i, obj in enumerate(self.objects):
            observing = readers.get(obj.observed_by.reader)
            where = f"objects[{i}].observed_by"
            if observing is None:
                raise ValueError(f"{where}.reader: unknown reader {obj.observed_by.reader!r}")
            if observing.robot is not None:
                raise ValueError(f"{where}.reader: {observing.id!r} is robot-mounted, not fixed")
            if observing.antenna(obj.observed_by.antenna) is None:
                raise ValueError(
                    f"{where}.antenna: reader {observing.id!r} has no antenna "
                    f"{obj.observed_by.antenna}"
                )
            for tag in obj.tags:
                if tag.epc in claimed:
                    raise ValueError(
                        f"objects[{i}].tags: EPC {tag.epc} is already on object "
                        f"{claimed[tag.epc]!r}"
                    )
                claimed[tag.epc] = obj.id
            _check_variant(f"objects[{i}].estimator.variant", obj.estimator, variants)
        from rfidloc.estimation import check_site

        check_site(self)  # each plug-in's own checks
        return self

    # ------------------------------------------------------------ lookups

    def reader(self, reader_id: str) -> ReaderSpec | None:
        """The reader with ``reader_id``, or None."""
        return next((r for r in self.readers if r.id == reader_id), None)

    def robot(self, robot_id: str) -> RobotSpec | None:
        """The robot with ``robot_id``, or None."""
        return next((r for r in self.robots if r.id == robot_id), None)

    def object(self, object_id: str) -> ObjectSpec | None:
        """The object with ``object_id``, or None."""
        return next((o for o in self.objects if o.id == object_id), None)

    def floor_map(self, map_id: str) -> FloorMap | None:
        """The floor map with ``map_id``, or None."""
        return next((m for m in self.floor_maps if m.id == map_id), None)

    def variant(self, name: str) -> VariantSpec | None:
        """The site variant called ``name``, or None."""
        return next((v for v in self.variants if v.name == name), None)

    def hf_readers(self, robot_id: str) -> list[ReaderSpec]:
        """A robot's HF readers in site order (the MCL's reader index follows it)."""
        return [r for r in self.readers if r.robot == robot_id and r.band == "hf"]

    def effective_params(self, spec: EstimatorSpec) -> dict[str, Any]:
        """The site variant's params overlaid by the entity's own params."""
        variant = self.variant(spec.variant)
        base = dict(variant.params) if variant is not None else {}
        return base | spec.params

    def estimator_specs(self) -> Iterator[tuple[str, str, EstimatorSpec]]:
        """(field path, entity id, spec) of every estimator the site runs, in site order:
        the robots' estimators, then the objects'."""
        for i, robot in enumerate(self.robots):
            for j, est in enumerate(robot.estimators):
                yield f"robots[{i}].estimators[{j}]", robot.id, est
        for i, obj in enumerate(self.objects):
            yield f"objects[{i}].estimator", obj.id, obj.estimator

    def estimator_entities(self) -> Iterator[tuple[str, str]]:
        """Every (estimator kind, entity id) the site runs."""
        for _, entity_id, spec in self.estimator_specs():
            yield spec.kind, entity_id


def _unique(field: str, ids: list[str]) -> None:
    seen: set[str] = set()
    for i, ident in enumerate(ids):
        if ident in seen:
            raise ValueError(f"{field}[{i}].id: {ident!r} is used twice")
        seen.add(ident)


def _check_variant(where: str, spec: EstimatorSpec, variants: dict[str, VariantSpec]) -> None:
    variant = variants.get(spec.variant)
    if variant is not None and variant.kind != spec.kind:
        raise ValueError(
            f"{where}: variant {spec.variant!r} is for {variant.kind}, not {spec.kind}"
        )


def load_site(path: str | Path) -> Site:
    """Read and validate a site YAML (or JSON) file."""
    doc = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    return Site.model_validate(doc)


def dump_site(site: Site) -> str:
    """The site as YAML."""
    return yaml.safe_dump(site.model_dump(mode="json"), sort_keys=False)
