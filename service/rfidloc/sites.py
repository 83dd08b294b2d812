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
import math
import re
import string
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, Self, cast

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    model_validator,
)

from rfidloc.core.antenna import AntennaPattern
from rfidloc.core.hf import lattice_pitch
from rfidloc.core.pathloss import PathLossModel, RssiModel, TabulatedLoss, TagPattern
from rfidloc.core.residual_field import ResidualField
from rfidloc.wire import NO_ZONE, Epc, Identifier
from rfidloc.yamldoc import parse_yaml, validate_document

if TYPE_CHECKING:
    from rfidloc.estimation.base import EstimatorPlugin


def _estimator(kind: str) -> EstimatorPlugin[Any]:
    """The registered plug-in of ``kind`` (ValueError naming the known kinds)."""
    from rfidloc.estimation import plugin

    return plugin(kind)


def _registered(kind: str) -> str:
    _estimator(kind)
    return kind


def registered_kinds_schema(schema: dict[str, Any]) -> None:
    """JSON-schema hook: an estimator kind is one of the kinds registered when the schema
    is generated (so openapi.yaml lists them)."""
    from rfidloc.estimation import ESTIMATORS

    schema["enum"] = list(ESTIMATORS)


EstimatorKind = Annotated[
    str,
    AfterValidator(_registered),
    Field(
        description="an estimator kind (rfidloc.estimation)",
        json_schema_extra=registered_kinds_schema,
    ),
]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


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
    detection_sphere_radius_m: float | None = Field(
        default=None,
        gt=0,
        description="HF: radius R of the detection sphere (Mi eq. 5), centred the MCL's "
        "detection_centre_depth_m below the antenna; the disc it cuts in the tag plane is "
        "smaller the higher the antenna is (site validation reports that disc)",
    )
    detection_radius_m: float | None = Field(
        default=None,
        gt=0,
        description="deprecated: the former name of detection_sphere_radius_m, read as it",
        json_schema_extra={"deprecated": True},
    )

    @model_validator(mode="after")
    def _former_name(self) -> Self:
        old, new = self.detection_radius_m, self.detection_sphere_radius_m
        if old is not None and new is not None and old != new:
            raise ValueError(
                "detection_radius_m: the former name of detection_sphere_radius_m; "
                "give only detection_sphere_radius_m"
            )
        if old is not None:
            self.detection_sphere_radius_m = old
        return self

    gain_offset_db: FiniteFloat = Field(
        default=0.0, description="UHF: gain offset g_a of the reader's rssi_model, dB"
    )
    boresight_offset_deg: FiniteFloat = Field(
        default=0.0,
        ge=-180.0,
        le=180.0,
        description="UHF: the antenna's calibrated aim less pose.theta (yaw, left +), deg; "
        "every estimator that models RSSI takes the boresight as pose.theta plus this",
    )
    residual_field: ResidualField | None = Field(
        default=None,
        description="UHF, fixed antennas: a Gaussian process of the calibrated model's mean "
        "residuals at surveyed tag positions (core.residual_field; rfidloc calibrate "
        "--residual-field writes it); used by fixed_tag's residual_field variants only",
    )

    @property
    def boresight_rad(self) -> float:
        """The antenna's main-beam direction in its mount frame: ``pose.theta`` plus the
        calibrated ``boresight_offset_deg``."""
        return float(self.pose.theta + math.radians(self.boresight_offset_deg))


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
    rssi_model: RssiModel | None = Field(
        default=None,
        description="calibrated RSSI model (core.pathloss.RssiModel, rfidloc calibrate); "
        "None: each estimator's default",
    )
    phase_offsets_rad: dict[str, dict[float, FiniteFloat]] | None = Field(
        default=None,
        description="calibrated phase offset per antenna port (key: the port) and channel "
        "(MHz), rad: phase = 4 pi d f / c + offset (mod 2 pi)",
    )

    @model_validator(mode="after")
    def _unique_ports(self) -> Self:
        ports = [a.port for a in self.antennas]
        dup = sorted({p for p in ports if ports.count(p) > 1})
        if dup:
            raise ValueError(f"antennas: port {dup[0]} listed twice")
        for key in self.phase_offsets_rad or {}:
            if not key.isdigit() or int(key) not in ports:
                raise ValueError(f"phase_offsets_rad: {key!r} is not one of the antenna ports")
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
            if _estimator(kind).on_fixed_tags:
                raise ValueError(f"estimators: {kind} localises the site's tags, not robots")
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
        default=None,
        description="log-distance model (core.pathloss); None: the observing reader's "
        "rssi_model, else the estimator default",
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


class FixedTagSpec(_Strict):
    """A tag localised in the world from the reads of fixed antennas (its EPC is its entity
    id, as the truth files name a tag)."""

    epc: Epc
    observed_by: list[Identifier] = Field(
        default_factory=list,
        description="fixed UHF readers whose antennas read it (empty: every fixed UHF reader)",
    )
    bounds: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] | None = Field(
        default=None,
        description="x_min, y_min, x_max, y_max of the search, m; None: the bounding box of "
        "the observing antennas",
    )
    estimator: EstimatorSpec = Field(
        default_factory=lambda: EstimatorSpec(kind="fixed_tag"), validate_default=True
    )

    @model_validator(mode="after")
    def _check(self) -> Self:
        if not _estimator(self.estimator.kind).on_fixed_tags:
            raise ValueError(f"estimator.kind: {self.estimator.kind} does not localise tags")
        if len(set(self.observed_by)) != len(self.observed_by):
            raise ValueError("observed_by: a reader is listed twice")
        if self.bounds is not None:
            x0, y0, x1, y1 = self.bounds
            if not (x1 > x0 and y1 > y0):
                raise ValueError("bounds: need x_max > x_min and y_max > y_min")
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

DEFAULT_EPC_PREFIX = "F100"
"""A lattice's EPC prefix when the site gives neither ``epc_prefix`` nor ``epc_pattern``."""

LatticeOrder = Literal["x_fastest", "y_fastest", "serpentine_x", "serpentine_y"]
"""How a lattice numbers its tags: column ``i`` runs along x, row ``j`` along y.
``x_fastest``: n = j * nx + i; ``y_fastest``: n = i * ny + j; ``serpentine_x``: x fastest,
odd rows numbered in -x (a boustrophedon laid row by row); ``serpentine_y``: y fastest, odd
columns numbered in -y."""


def _lattice_number(order: LatticeOrder, i: int, j: int, nx: int, ny: int) -> int:
    """The number (from 0) of the tag in column ``i``, row ``j``, in ``order``."""
    if order == "x_fastest":
        return j * nx + i
    if order == "y_fastest":
        return i * ny + j
    if order == "serpentine_x":
        return j * nx + (i if j % 2 == 0 else nx - 1 - i)
    return i * ny + (j if i % 2 == 0 else ny - 1 - j)


def _lattice_position(order: LatticeOrder, n: int, nx: int, ny: int) -> tuple[int, int]:
    """Column and row of tag number ``n`` (from 0): the inverse of :func:`_lattice_number`."""
    if order in ("x_fastest", "serpentine_x"):
        j, i = divmod(n, nx)
        return (nx - 1 - i if order == "serpentine_x" and j % 2 else i), j
    i, j = divmod(n, ny)
    return i, (ny - 1 - j if order == "serpentine_y" and i % 2 else j)


@dataclass(frozen=True)
class _PatternField:
    name: Literal["i", "j", "n"]
    width: int
    base: Literal[10, 16]


@dataclass(frozen=True)
class _EpcPattern:
    """A parsed ``epc_pattern``: literal hex text and fixed-width fields, with the regular
    expression that reads the fields back out of an EPC."""

    template: str
    fields: tuple[_PatternField, ...]
    regex: re.Pattern[str]
    length: int


_FIELD_SPEC = re.compile(r"0(?P<width>[1-9][0-9]?)(?P<type>[dXx])")


@functools.lru_cache(maxsize=64)
def _parse_epc_pattern(pattern: str) -> _EpcPattern:
    """Parse ``pattern`` (a format string over ``{i}``, ``{j}``, ``{n}``); raises ValueError
    naming what is wrong."""
    fields: list[_PatternField] = []
    regex = []
    template = []
    length = 0
    try:
        parts = list(string.Formatter().parse(pattern))
    except ValueError as exc:
        raise ValueError(f"epc_pattern: {exc}") from None
    for literal, name, spec, conversion in parts:
        if literal:
            if not re.fullmatch(r"[0-9A-Fa-f]+", literal):
                raise ValueError(f"epc_pattern: {literal!r} is not hex digits (an EPC is hex)")
            regex.append(re.escape(literal.upper()))
            template.append(literal.upper())  # hex digits: no braces to escape
            length += len(literal)
        if name is None:
            continue
        if conversion:
            raise ValueError(f"epc_pattern: {{{name}!{conversion}}}: no conversions, only a width")
        if name not in ("i", "j", "n"):
            raise ValueError(
                f"epc_pattern: unknown field {{{name}}}: use {{i}} (column), {{j}} (row) "
                "or {n} (number in order)"
            )
        match = _FIELD_SPEC.fullmatch(spec or "")
        if match is None:
            given = f"{{{name}:{spec}}}" if spec else f"{{{name}}}"
            raise ValueError(
                f"epc_pattern: {given} needs a zero-padded width and a type, "
                f"e.g. {{{name}:04X}} (hex) or {{{name}:03d}} (decimal)"
            )
        width = int(match["width"])
        base: Literal[10, 16] = 10 if match["type"] == "d" else 16
        fields.append(_PatternField(cast(Literal["i", "j", "n"], name), width, base))
        digits = "[0-9]" if base == 10 else "[0-9A-F]"
        regex.append(f"({digits}{{{width}}})")
        template.append(f"{{{name}:0{width}{'d' if base == 10 else 'X'}}}")
        length += width
    return _EpcPattern("".join(template), tuple(fields), re.compile("".join(regex)), length)


_PITCH_CHOICES = (("spacing_m", "density_per_m2"), ("density_per_m2", "spacing_m"))


class Lattice(_Strict):
    """A square lattice of floor tags: column ``i`` along x, row ``j`` along y.

    Exactly one of ``spacing_m`` and ``density_per_m2`` (the schema's ``oneOf``); at most
    1,000,000 tags (``nx * ny``, a rule JSON Schema cannot state).

    EPCs are ``epc_prefix`` + the tag's number in ``order`` in hex (at least 4 digits), or
    ``epc_pattern`` filled in for each tag.
    """

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "oneOf": [
                {
                    "required": [given],
                    "properties": {given: {"type": "number"}, other: {"type": "null"}},
                }
                for given, other in _PITCH_CHOICES
            ]
        },
    )

    origin_x: float = 0.0
    origin_y: float = 0.0
    nx: int = Field(ge=1, description="columns (along x)")
    ny: int = Field(ge=1, description="rows (along y)")
    spacing_m: float | None = Field(default=None, gt=0)
    density_per_m2: float | None = Field(default=None, gt=0, description="pitch 1/sqrt(density)")
    z: float = 0.0
    epc_prefix: Annotated[str, Field(pattern=r"^[0-9A-Fa-f]{0,56}$")] | None = Field(
        default=None,
        description=f"hex digits before the tag number (default {DEFAULT_EPC_PREFIX})",
    )
    order: LatticeOrder = Field(
        default="x_fastest",
        description="how tags are numbered: x_fastest (n = j*nx + i), y_fastest "
        "(n = i*ny + j), serpentine_x (x fastest, odd rows in -x), serpentine_y (y fastest, "
        "odd columns in -y)",
    )
    first_index: int = Field(
        default=0, ge=0, description="number of the first tag, column and row (e.g. 1)"
    )
    epc_pattern: str | None = Field(
        default=None,
        description="instead of epc_prefix: a format string over {i} (column), {j} (row) and "
        "{n} (number in order), hex text and fields of fixed width, e.g. 'F1{j:03d}{i:03d}' "
        "or 'E200{n:06X}'",
    )

    @model_validator(mode="after")
    def _pitch(self) -> Self:
        if (self.spacing_m is None) == (self.density_per_m2 is None):
            raise ValueError("spacing_m: give exactly one of spacing_m or density_per_m2")
        if self.nx * self.ny > MAX_LATTICE_TAGS:
            raise ValueError(
                f"nx, ny: a lattice of at most {MAX_LATTICE_TAGS:,} tags "
                f"(nx x ny = {self.nx * self.ny:,})"
            )
        if self.epc_pattern is None:
            if len(self._prefix) + self._digits > 64:
                raise ValueError("epc_prefix: prefix and tag number exceed 64 hex digits")
            return self
        if self.epc_prefix is not None:
            raise ValueError("epc_pattern: give either epc_prefix or epc_pattern, not both")
        self._check_pattern(_parse_epc_pattern(self.epc_pattern))
        return self

    def _check_pattern(self, pattern: _EpcPattern) -> None:
        names = {f.name for f in pattern.fields}
        if "n" not in names and not (
            ("i" in names or self.nx == 1) and ("j" in names or self.ny == 1)
        ):
            raise ValueError(
                "epc_pattern: two tags would share an EPC: use {n}, or both {i} and {j}"
            )
        largest = {"i": self.nx, "j": self.ny, "n": self.nx * self.ny}
        for f in pattern.fields:
            top = self.first_index + largest[f.name] - 1
            if len(f"{top:X}" if f.base == 16 else f"{top}") > f.width:
                raise ValueError(
                    f"epc_pattern: {{{f.name}}} reaches {top}, wider than {f.width} digits"
                )
        if not 4 <= pattern.length <= 64:
            raise ValueError(f"epc_pattern: EPCs of {pattern.length} hex digits (4 to 64)")

    @property
    def pitch_m(self) -> float:
        """Lattice pitch in metres."""
        if self.spacing_m is not None:
            return self.spacing_m
        assert self.density_per_m2 is not None
        return lattice_pitch(self.density_per_m2)

    @property
    def _prefix(self) -> str:
        return (DEFAULT_EPC_PREFIX if self.epc_prefix is None else self.epc_prefix).upper()

    @property
    def _digits(self) -> int:
        return max(4, len(f"{self.first_index + self.nx * self.ny - 1:X}"))

    @property
    def _template(self) -> str:
        """The EPC format string over i, j, n (first_index already added)."""
        if self.epc_pattern is not None:
            return _parse_epc_pattern(self.epc_pattern).template
        return f"{self._prefix}{{n:0{self._digits}X}}"

    def contains_epc(self, epc: str) -> bool:
        """Whether ``epc`` (upper case) is one of the lattice's: O(1), nothing generated."""
        n_tags = self.nx * self.ny
        if self.epc_pattern is None:
            prefix = self._prefix
            number = epc[len(prefix) :]
            if not epc.startswith(prefix) or len(number) != self._digits:
                return False
            return 0 <= int(number, 16) - self.first_index < n_tags  # an Epc is hex digits
        pattern = _parse_epc_pattern(self.epc_pattern)
        match = pattern.regex.fullmatch(epc)
        if match is None:
            return False
        values: dict[str, int] = {}
        for f, text in zip(pattern.fields, match.groups(), strict=True):
            value = int(text, f.base) - self.first_index
            if values.setdefault(f.name, value) != value:
                return False  # one field written twice, with two values
        limits = {"i": self.nx, "j": self.ny, "n": n_tags}
        if not all(0 <= value < limits[name] for name, value in values.items()):
            return False
        if "n" not in values:
            return True
        i, j = _lattice_position(self.order, values["n"], self.nx, self.ny)
        return values.get("i", i) == i and values.get("j", j) == j

    def tags(self) -> list[FloorTag]:
        """The generated tags, x fastest in space (each EPC numbered as ``order`` says).

        Memoised per lattice object (a site's estimators ask for the same lattice many
        times; regenerating a few thousand validated tags each time dominated site loading)
        and freed with it, so a deleted site's tags go with its document.
        """
        tags = _LATTICE_TAGS.get(id(self))
        if tags is None:
            key = (self.origin_x, self.origin_y, self.nx, self.ny, self.pitch_m, self.z)
            tags = _lattice_tags(*key, self._template, self.order, self.first_index)
            _LATTICE_TAGS[id(self)] = tags
            weakref.finalize(self, _LATTICE_TAGS.pop, id(self), None)
        return list(tags)


_LATTICE_TAGS: dict[int, tuple[FloorTag, ...]] = {}
"""id of a live :class:`Lattice` -> its generated tags (dropped when the lattice is
collected; not a field, so equal documents stay equal)."""


def _lattice_tags(
    origin_x: float,
    origin_y: float,
    nx: int,
    ny: int,
    pitch: float,
    z: float,
    template: str,
    order: LatticeOrder,
    first: int,
) -> tuple[FloorTag, ...]:
    return tuple(
        FloorTag(
            epc=template.format(
                i=first + i, j=first + j, n=first + _lattice_number(order, i, j, nx, ny)
            ),
            x=origin_x + i * pitch,
            y=origin_y + j * pitch,
            z=z,
        )
        for j in range(ny)
        for i in range(nx)
    )


class FloorMap(_Strict):
    """Floor tags for HF MCL: an explicit list, a lattice, or both (the schema's ``anyOf``);
    every EPC once (a rule JSON Schema cannot state)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "anyOf": [
                {"required": ["tags"], "properties": {"tags": {"minItems": 1}}},
                {"required": ["lattice"], "properties": {"lattice": {"type": "object"}}},
            ]
        },
    )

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

    def tag_heights(self) -> set[float]:
        """The heights of its tags, without generating the lattice's."""
        return {t.z for t in self.tags} | ({self.lattice.z} if self.lattice else set())

    def all_tags(self) -> list[FloorTag]:
        """Explicit tags followed by the lattice's."""
        return list(self.tags) + (self.lattice.tags() if self.lattice else [])


ROS_NAME = r"^[A-Za-z][A-Za-z0-9]*(_[A-Za-z0-9]+)*$"
"""One token of a ROS 2 name: letters, digits and single ``_`` between them, no token
starting with a digit (design.ros2.org, topic and service names)."""

RosName = Annotated[str, StringConstraints(pattern=ROS_NAME, max_length=128)]
RosFrame = Annotated[
    str,
    StringConstraints(pattern=r"^[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$", max_length=256),
]
RosNamespace = Annotated[
    str, StringConstraints(pattern=r"^(/[A-Za-z][A-Za-z0-9_]*)*$", max_length=256)
]


def ros_name(ident: str) -> str:
    """The default ROS name of an entity id: each run of characters ROS does not allow
    becomes one ``_`` (``agv-a`` -> ``agv_a``), ``_`` at either end goes, and a name that
    would start with a digit gets the prefix ``id_``."""
    name = re.sub(r"[^A-Za-z0-9]+", "_", ident).strip("_")
    return f"id_{name}" if not name or name[0].isdigit() else name


class Ros2Entity(_Strict):
    """One entity published to ROS 2 (opt-in), under its ROS name."""

    id: str = Field(min_length=1, description="a robot, object or tag (EPC) of the site")
    name: RosName | None = Field(
        default=None, description="its ROS name (topics /{name}/...); None: the id mapped"
    )
    frame: RosFrame = Field(
        default="base_link", description="robots: the frame its UHF tags' poses are given in"
    )
    tags: bool = Field(
        default=True,
        description="robots: publish the poses of their UHF tags, and their 2-sigma ellipses "
        "as a visualization_msgs/msg/MarkerArray on /{name}/tag_markers",
    )
    particles: int = Field(
        default=0,
        ge=0,
        le=100_000,
        description="publish up to this many particles of its filter with each pose, as a "
        "geometry_msgs/msg/PoseArray on /{name}/particle_cloud (0: none)",
    )
    odometry: bool = Field(
        default=False,
        description="robots: take nav_msgs/msg/Odometry on /{name}/odom as its odometry (in "
        "place of the project's odom messages: use one or the other)",
    )
    initial_pose: bool = Field(
        default=True,
        description="robots: take geometry_msgs/msg/PoseWithCovarianceStamped on "
        "/{name}/initialpose as the initial-pose action",
    )

    @property
    def ros_name(self) -> str:
        """Its ROS name (given, or the id mapped)."""
        return self.name if self.name is not None else ros_name(self.id)


Ros2Wire = Literal["rmw_zenoh", "zenoh_bridge_ros2dds"]
Ros2Distro = Literal["humble", "iron", "jazzy", "kilted"]


class Ros2Spec(_Strict):
    """ROS 2 output and input over Zenoh: rmw_zenoh's keys, or zenoh-bridge-ros2dds's."""

    wire: Ros2Wire = Field(
        default="rmw_zenoh",
        description="'rmw_zenoh': rmw_zenoh's key expressions, attachment and liveliness "
        "tokens; 'zenoh_bridge_ros2dds': the bridge's keys (the topic), CDR only",
    )
    domain_id: int | None = Field(
        default=None, ge=0, le=232, description="rmw_zenoh: ROS_DOMAIN_ID (None: 0)"
    )
    distro: Ros2Distro | None = Field(
        default=None,
        description="rmw_zenoh: the ROS 2 distribution (humble: no type hash; None: jazzy)",
    )
    namespace: RosNamespace = Field(
        default="",
        description="rmw_zenoh: the ROS namespace of every topic (e.g. /warehouse); "
        "zenoh_bridge_ros2dds: the bridge's key prefix",
    )
    node: RosName = Field(default="rfidloc", description="rmw_zenoh: the node's name")
    map_frame: RosFrame = Field(default="map", description="frame of robots' and objects' poses")
    entities: list[Ros2Entity] = Field(min_length=1, description="the entities published")

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.wire != "rmw_zenoh":
            for field in ("domain_id", "distro"):
                if getattr(self, field) is not None:
                    raise ValueError(f"{field}: only for wire rmw_zenoh")
        _unique("entities", [e.id for e in self.entities])
        names = [e.ros_name for e in self.entities]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ValueError(f"entities[{i}].name: ROS name {name!r} is used twice")
        return self

    @property
    def domain(self) -> int:
        """The ROS domain id (0 unless given)."""
        return 0 if self.domain_id is None else self.domain_id

    @property
    def ros_distro(self) -> Ros2Distro:
        """The distribution (jazzy unless given)."""
        return "jazzy" if self.distro is None else self.distro

    def entity(self, entity_id: str) -> Ros2Entity | None:
        """The published entity ``entity_id``, or None."""
        return next(
            (e for e in self.entities if e.id == entity_id or e.id.upper() == entity_id), None
        )


Position = tuple[FiniteFloat, FiniteFloat]
"""A GeoJSON position in site metres: x, y (no altitude)."""


class PolygonGeometry(_Strict):
    """A GeoJSON Polygon (RFC 7946 3.1.6): an exterior ring then holes, each closed (its last
    position equals its first) with at least 4 positions."""

    type: Literal["Polygon"]
    coordinates: list[list[Position]] = Field(min_length=1)


class MultiPolygonGeometry(_Strict):
    """A GeoJSON MultiPolygon (RFC 7946 3.1.7): polygons as in :class:`PolygonGeometry`."""

    type: Literal["MultiPolygon"]
    coordinates: list[list[list[Position]]] = Field(min_length=1)


class ZoneSpec(_Strict):
    """A zone: a GeoJSON Polygon or MultiPolygon whose coordinates are site metres in the
    site's world frame (``crs: local``, as omlox zones; not RFC 7946's WGS84 longitude and
    latitude), validated with shapely (closed rings, no self-intersection, an area). Events
    (docs/zones.md): ``entered`` once the probability that an entity is inside reaches
    ``p_in``, ``exited`` once it stayed below ``p_out`` for ``exit_delay_s``, ``dwell`` after
    ``dwell_s`` inside."""

    id: Identifier = Field(description="the {zone} key chunk of its events ('_' is reserved)")
    name: str = Field(default="", max_length=200, description="shown name (empty: the id)")
    kind: Literal["area", "dock_door", "shelf"] = "area"
    crs: Literal["local"] = Field(
        default="local", description="coordinates are site metres (x, y), the site's frame"
    )
    geometry: PolygonGeometry | MultiPolygonGeometry = Field(discriminator="type")
    dwell_s: float | None = Field(
        default=None, gt=0, description="a dwell event after this long inside (unset: none)"
    )
    exit_delay_s: float = Field(
        default=0.0, ge=0, description="exited only once below p_out this long"
    )
    p_in: float = Field(default=0.7, gt=0, le=1, description="entered at this probability")
    p_out: float = Field(default=0.3, ge=0, lt=1, description="exited below this probability")

    @model_validator(mode="after")
    def _check(self) -> Self:
        from rfidloc.zones import zone_geometry

        if self.id == NO_ZONE:
            raise ValueError(f"id: {NO_ZONE!r} is reserved (events of no zone)")
        if self.p_out >= self.p_in:
            raise ValueError(f"p_out: {self.p_out} must be below p_in {self.p_in} (hysteresis)")
        zone_geometry(self.geometry.model_dump())
        return self


class MovedSpec(_Strict):
    """When a static entity (object, tag) counts as ``moved``: the squared Mahalanobis
    distance of its mean's displacement, under the sum of the two poses' x-y covariances,
    above ``chi2`` on ``confirm`` poses in a row (not lost, after it appeared), and at least
    ``min_m``."""

    chi2: float = Field(default=13.82, gt=0, description="default: chi-square(2) at 0.999")
    min_m: float = Field(default=0.0, ge=0, description="and moved at least this far")
    confirm: int = Field(default=3, ge=1, description="poses in a row beyond it")


class FloorPlan(_Strict):
    """An image drawn under the dashboard's map, placed in the site frame as ROS places a map
    (map_server's ``map.yaml``): ``origin`` is the pose of the image's lower-left pixel
    corner, x and y in metres and yaw in radians, ``resolution_m`` the size of a pixel.
    Either ``image`` with its placement, or ``nav2_map``, a Nav2/ROS ``map.yaml`` whose
    occupancy image is shown as RViz shows it (occupied black, free white, unknown grey, by
    its ``negate``, ``occupied_thresh`` and ``free_thresh``). Paths are relative to the site
    file and stay inside its folder; only a site file loaded at start-up (``--site``) can
    name one (a document sent over the API cannot make the service read files)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"oneOf": [{"required": ["image"]}, {"required": ["nav2_map"]}]},
    )

    image: str | None = Field(default=None, description="PNG or PGM image, beside the site file")
    nav2_map: str | None = Field(default=None, description="a Nav2/ROS map.yaml")
    resolution_m: float | None = Field(default=None, gt=0, description="metres per pixel")
    origin: tuple[FiniteFloat, FiniteFloat, FiniteFloat] = Field(
        default=(0.0, 0.0, 0.0), description="[x, y, yaw] of the lower-left pixel corner"
    )
    opacity: float = Field(default=1.0, ge=0, le=1, description="how opaque it is drawn")

    @model_validator(mode="after")
    def _one_source(self) -> Self:
        if (self.image is None) == (self.nav2_map is None):
            raise ValueError("give either image (with resolution_m) or nav2_map")
        if self.image is not None and self.resolution_m is None:
            raise ValueError("resolution_m: an image needs its metres per pixel")
        if self.nav2_map is not None and self.resolution_m is not None:
            raise ValueError("resolution_m: a nav2_map gives its own resolution and origin")
        return self


class Site(_Strict):
    """A whole site. ``name`` is the ``{site}`` key chunk."""

    v: Literal[1] = 1
    name: Identifier
    description: str = ""
    readers: list[ReaderSpec] = Field(default_factory=list)
    robots: list[RobotSpec] = Field(default_factory=list)
    objects: list[ObjectSpec] = Field(default_factory=list)
    tags: list[FixedTagSpec] = Field(
        default_factory=list, description="tags localised from fixed antennas' reads"
    )
    floor_maps: list[FloorMap] = Field(default_factory=list)
    floor_plan: FloorPlan | None = Field(
        default=None, description="an image under the dashboard's map (docs/maps.md)"
    )
    variants: list[VariantSpec] = Field(default_factory=list)
    tag_offsets_db: dict[Epc, FiniteFloat] = Field(
        default_factory=dict,
        description="per-tag sensitivity offset tau_t of the readers' rssi_model, dB "
        "(tags not listed: 0)",
    )
    tag_angle_loss_db: dict[Epc, TabulatedLoss] = Field(
        default_factory=dict,
        description="per-tag angle loss L_t(phi) beyond the readers' L_D, dB (subtracted; "
        "zero mean over the calibrated tags at each angle; tags not listed: none)",
    )
    tag_patterns: dict[Epc, TagPattern] = Field(
        default_factory=dict,
        description="per-tag gain pattern (a dipole of given axis, counted twice in the "
        "backscatter link; core.pathloss.TagPattern), subtracted from the readers' "
        "rssi_model; the axis in the world frame for a fixed tag, in the object's frame for "
        "a tag of an object (map_match); tags not listed: none",
    )
    clock: Literal["wall", "replay"] = Field(
        default="wall",
        description="'replay': a round's or odometry's freshness (stale, future) is judged "
        "against the replay clock it declares (wall time plus its clock_offset_s), for a site "
        "loaded to replay a log (its queued work is not shed for its age, every update "
        "publishes its pose, and open periods close on POST /sites/{site}/close, not on an "
        "idle timer: docs/replay.md); 'wall': wall time, whatever a message declares",
    )
    ros2: Ros2Spec | None = Field(
        default=None, description="ROS 2 output (and input) over Zenoh (docs/ros2.md)"
    )
    zones: list[ZoneSpec] = Field(
        default_factory=list, description="zones of the site's events (docs/zones.md)"
    )
    moved: MovedSpec = Field(
        default_factory=MovedSpec, description="when a static entity counts as moved"
    )

    @model_validator(mode="after")
    def _cross_check(self) -> Self:
        _unique("readers", [r.id for r in self.readers])
        _unique("robots", [r.id for r in self.robots])
        _unique("objects", [o.id for o in self.objects])
        _unique("floor_maps", [m.id for m in self.floor_maps])
        _unique("variants", [v.name for v in self.variants])
        _unique("zones", [z.id for z in self.zones])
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
        _unique("tags", [t.epc for t in self.tags], "epc")
        for i, fixed in enumerate(self.tags):
            if fixed.epc in claimed:
                owner = claimed[fixed.epc]
                raise ValueError(f"tags[{i}].epc: {fixed.epc} is a tag of object {owner!r}")
            for j, rid in enumerate(fixed.observed_by):
                observer = readers.get(rid)
                if observer is None:
                    raise ValueError(f"tags[{i}].observed_by[{j}]: unknown reader {rid!r}")
                if observer.robot is not None:
                    raise ValueError(f"tags[{i}].observed_by[{j}]: {rid!r} is robot-mounted")
            _check_variant(f"tags[{i}].estimator.variant", fixed.estimator, variants)
        if self.ros2 is not None:
            self._check_ros2(self.ros2, robots)
        from rfidloc.estimation import check_site

        check_site(self)  # each plug-in's own checks
        return self

    def _check_ros2(self, ros2: Ros2Spec, robots: dict[str, RobotSpec]) -> None:
        objects = {o.id for o in self.objects}
        tags = {t.epc for t in self.tags}
        for i, ent in enumerate(ros2.entities):
            where = f"ros2.entities[{i}]"
            if ent.id not in robots and ent.id not in objects and ent.id.upper() not in tags:
                raise ValueError(f"{where}.id: {ent.id!r} is no robot, object or tag of the site")
            if ent.id not in robots:
                for field in ("odometry", "tags"):
                    if field in ent.model_fields_set and getattr(ent, field):
                        raise ValueError(f"{where}.{field}: only for a robot")

    def deprecations(self) -> list[str]:
        """One line per deprecated field name the document uses, naming the field."""
        return [
            f"readers[{i}].antennas[{k}].detection_radius_m: deprecated name, read as "
            "detection_sphere_radius_m (the radius of the detection sphere, Mi eq. 5, not of "
            "the disc it cuts in the tag plane); rename it"
            for i, reader in enumerate(self.readers)
            for k, antenna in enumerate(reader.antennas)
            if antenna.detection_radius_m is not None
        ]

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

    def tag(self, epc: str) -> FixedTagSpec | None:
        """The fixed-antenna tag with ``epc`` (any case), or None."""
        return next((t for t in self.tags if t.epc == epc.upper()), None)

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
        the robots' estimators, then the objects', then the tags'."""
        for i, robot in enumerate(self.robots):
            for j, est in enumerate(robot.estimators):
                yield f"robots[{i}].estimators[{j}]", robot.id, est
        for i, obj in enumerate(self.objects):
            yield f"objects[{i}].estimator", obj.id, obj.estimator
        for i, tag in enumerate(self.tags):
            yield f"tags[{i}].estimator", tag.epc, tag.estimator

    def estimator_entities(self) -> Iterator[tuple[str, str]]:
        """Every (estimator kind, entity id) the site runs."""
        for _, entity_id, spec in self.estimator_specs():
            yield spec.kind, entity_id


def _unique(field: str, ids: list[str], key: str = "id") -> None:
    seen: set[str] = set()
    for i, ident in enumerate(ids):
        if ident in seen:
            raise ValueError(f"{field}[{i}].{key}: {ident!r} is used twice")
        seen.add(ident)


def _check_variant(where: str, spec: EstimatorSpec, variants: dict[str, VariantSpec]) -> None:
    variant = variants.get(spec.variant)
    if variant is not None and variant.kind != spec.kind:
        raise ValueError(
            f"{where}: variant {spec.variant!r} is for {variant.kind}, not {spec.kind}"
        )


def load_site(path: str | Path) -> Site:
    """Read and validate a site YAML (or JSON) file.

    Raises :class:`rfidloc.yamldoc.DocumentError` (a ValueError) with one line naming the
    file and the line and column (syntax) or the field (schema), and OSError when it cannot
    be read.
    """
    path = Path(path)
    doc = parse_yaml(path.read_text(encoding="utf-8"), str(path))
    return validate_document(Site, doc, str(path), "a site (name, readers, ...)")


def dump_site(site: Site) -> str:
    """The site as YAML."""
    return yaml.safe_dump(site.model_dump(mode="json"), sort_keys=False)
