"""Ground truth files turned into :class:`wire.Truth` messages aligned with a log's rounds.

The file a round came from decides which truth applies: every truth message of a file is
stamped with the time of that file's first message (its epoch), so the evaluation's "latest
truth at or before the pose's time" picks it for the file's rounds. Three layouts are read
(the keys decide):

- ``experiments`` (AdaRF): per experiment (the archive's or folder's name) ``tags`` (``epc``,
  ``x``, ``y``) and ``antenna.apertures`` (``file``, ``x``, ``y``). Per aperture file: the
  track robot's pose (the aperture, heading 0: the robot moves along its own x axis, which
  is the world's, as the ``adarf`` reader's odometry says), and, at the experiment's first
  file, every tag's world position.
- ``tests`` (RFID-Locate): per test ``tag.epc`` and ``files`` (``file`` with ``x``, ``y``, or
  with ``distance_m``: the tag that far along the boresight of the test's ``antenna.port``,
  posed by the site when one is given, else at the origin facing +x).
- ``truth`` (anyone's own log): a list of ``{"entity", "kind", "x", "y", "theta"}`` entries,
  each with ``"file"`` (from that file's first message), ``"t"`` (from that time, the log's
  own clock) or neither (from the log's start).

Names follow the site when one is given: a tag is ``EPC`` (world frame) and, for every robot
tracking tags, ``{robot}/tags/{EPC}``; the robot is the site's robot carrying the reader
(``track`` without a site); every site object whose tags all have a true position gets its
own truth, its pose fitted to those positions (least squares, Umeyama's 2D rotation).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rfidloc import wire
from rfidloc.logs.model import Log, LogError, LogItem
from rfidloc.sites import Site

DEFAULT_ROBOT = "track"


class _Loose(BaseModel):
    model_config = ConfigDict(extra="ignore")


class _Tag(_Loose):
    epc: wire.Epc
    x: float
    y: float


class _Aperture(_Loose):
    file: str
    x: float
    y: float = 0.0


class _ApertureAntenna(_Loose):
    port: int = 1
    apertures: list[_Aperture] = Field(default_factory=list)


class _Experiment(_Loose):
    archive: str | None = None
    tags: list[_Tag] = Field(default_factory=list)
    antenna: _ApertureAntenna = Field(default_factory=_ApertureAntenna)


class _TestTag(_Loose):
    epc: wire.Epc


class _TestFile(_Loose):
    file: str
    x: float | None = None
    y: float | None = None
    distance_m: float | None = None


class _TestAntenna(_Loose):
    port: int = 1


class _Position(_Loose):
    x: float
    y: float


class _Test(_Loose):
    archive: str | None = None
    tag: _TestTag
    files: list[_TestFile] = Field(default_factory=list)
    antenna: _TestAntenna = Field(default_factory=_TestAntenna)
    antennas: dict[int, _Position] = Field(default_factory=dict)
    """Where the test placed each antenna (by port), as the truth records it."""


class TruthEntry(BaseModel):
    """One entry of the generic layout: where an entity is from a file, a time or the start."""

    model_config = ConfigDict(extra="forbid")

    entity: str = Field(min_length=1, max_length=300)
    kind: wire.EntityKind
    x: float
    y: float
    theta: float | None = None
    file: str | None = Field(default=None, description="from this file's first message")
    t: float | None = Field(default=None, description="from this time (the log's clock)")


class TruthDocument(BaseModel):
    """The generic layout: ``{"truth": [TruthEntry, ...]}``."""

    model_config = ConfigDict(extra="ignore")
    truth: list[TruthEntry]


Layout = Literal["experiments", "tests", "truth"]


@dataclass
class Truths:
    """The truth messages of a log and the files that had none."""

    items: list[LogItem]
    missing: list[str]
    notes: list[str] = dataclasses.field(default_factory=list)
    """Where the truth and the site disagree (antennas placed elsewhere, tags outside their
    search bounds): the poses are still scored, the notes say why they may be far off."""
    unknown_tags: list[str] = dataclasses.field(default_factory=list)
    """Tags the truth places that no estimator of the site takes (a test of another tag)."""


def load_truth(path: str | Path) -> dict[str, Any]:
    """A truth file as JSON; ``LogError`` names the file when it is no JSON object."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LogError(f"truth file {path}: {exc}") from None
    if not isinstance(doc, dict) or not ({"experiments", "tests", "truth"} & set(doc)):
        raise LogError(
            f"truth file {path}: none of the layouts 'experiments', 'tests', 'truth' "
            "(docs/replay.md)"
        )
    return doc


def truth_messages(doc: dict[str, Any], log: Log, site: Site | None = None) -> Truths:
    """The truth of ``log`` from a truth document, one epoch per file (module docstring)."""
    try:
        if "experiments" in doc:
            return _experiments(doc["experiments"], log, site)
        if "tests" in doc:
            return _tests(doc["tests"], log, site)
        return _generic(TruthDocument.model_validate(doc), log)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        raise LogError(f"truth: {where}: {err['msg']}") from None


def _epochs(log: Log) -> dict[str, float]:
    """The first time of each source (a file, or the ``source`` a JSON-lines log recorded),
    by its ``group/file`` name, in log order."""
    first: dict[str, float] = {}
    for item in log.items:
        first.setdefault(item.source, item.t)
    return first


def _group_of(name: str) -> tuple[str, str]:
    group, _, rest = name.partition("/")
    return group, rest.rsplit("/", 1)[-1]


def _pick(table: dict[str, Any], name: str) -> Any | None:
    """The experiment or test of a file ``group/.../file``: the first of its folders (the
    group, then those inside it: an archive of ``Testing/Test7/...``) that is a key or the
    name of an entry's archive; else the only entry."""
    folders = name.split("/")[:-1]
    for group in folders:
        if group in table:
            return table[group]
        for value in table.values():
            archive = value.get("archive") if isinstance(value, dict) else None
            if isinstance(archive, str) and archive.split(".", 1)[0] == group:
                return value
    return next(iter(table.values())) if len(table) == 1 else None


def _same_file(entry: str, file: str) -> bool:
    """Whether a truth entry's ``file`` names the log's ``file`` (with or without folders)."""
    return entry.rsplit("/", 1)[-1] == file


def _robot(site: Site | None, port: int) -> str:
    """The site's robot carrying a reader with antenna ``port`` (else the only robot)."""
    if site is None:
        return DEFAULT_ROBOT
    for reader in site.readers:
        if reader.robot is not None and reader.antenna(port) is not None:
            return reader.robot
    return site.robots[0].id if len(site.robots) == 1 else DEFAULT_ROBOT


def _trackers(site: Site | None, default: list[str]) -> list[str]:
    """The robots tracking tags relative to themselves (``default`` without a site)."""
    if site is None:
        return default
    from rfidloc.estimation import plugin

    return [
        r.id for r in site.robots if any(plugin(e.kind).entity_kind == "tag" for e in r.estimators)
    ]


def _tag_truths(robots: list[str], epc: str, t: float, x: float, y: float) -> list[wire.Truth]:
    """A tag in the world frame, under its EPC and as each robot's ``{robot}/tags/{EPC}``."""
    out = [wire.Truth(entity_id=epc, kind="tag", t=t, x=x, y=y)]
    out += [
        wire.Truth(entity_id=wire.tag_entity_id(r, epc), kind="tag", t=t, x=x, y=y) for r in robots
    ]
    return out


def object_pose(
    frame_xy: list[tuple[float, float]], world_xy: list[tuple[float, float]]
) -> tuple[float, float, float]:
    """The pose (x, y, theta) that maps object-frame tag positions onto world ones, in the
    least-squares sense (Umeyama 1991, the 2D rotation of the centred cross-covariance)."""
    n = len(frame_xy)
    px = sum(p[0] for p in frame_xy) / n
    py = sum(p[1] for p in frame_xy) / n
    qx = sum(q[0] for q in world_xy) / n
    qy = sum(q[1] for q in world_xy) / n
    sxx = sum((p[0] - px) * (q[0] - qx) for p, q in zip(frame_xy, world_xy, strict=True))
    syy = sum((p[1] - py) * (q[1] - qy) for p, q in zip(frame_xy, world_xy, strict=True))
    sxy = sum((p[0] - px) * (q[1] - qy) for p, q in zip(frame_xy, world_xy, strict=True))
    syx = sum((p[1] - py) * (q[0] - qx) for p, q in zip(frame_xy, world_xy, strict=True))
    theta = math.atan2(sxy - syx, sxx + syy)
    c, s = math.cos(theta), math.sin(theta)
    return qx - (c * px - s * py), qy - (s * px + c * py), theta


def _object_truths(
    site: Site | None, t: float, tags: dict[str, tuple[float, float]]
) -> list[wire.Truth]:
    out: list[wire.Truth] = []
    for obj in site.objects if site else []:
        if obj.tags and all(tag.epc in tags for tag in obj.tags):
            frame = [(tag.x, tag.y) for tag in obj.tags]
            x, y, theta = object_pose(frame, [tags[tag.epc] for tag in obj.tags])
            out.append(wire.Truth(entity_id=obj.id, kind="object", t=t, x=x, y=y, theta=theta))
    return out


def _experiments(table: dict[str, Any], log: Log, site: Site | None) -> Truths:
    items: list[LogItem] = []
    missing: list[str] = []
    started: set[int] = set()
    for name, t in _epochs(log).items():
        file = _group_of(name)[1]
        raw = _pick(table, name)
        if raw is None:
            missing.append(name)
            continue
        exp = _Experiment.model_validate(raw)
        robot = _robot(site, exp.antenna.port)
        msgs: list[wire.Truth] = []
        if id(raw) not in started:  # static tags: once, at the experiment's first file
            started.add(id(raw))
            for tag in exp.tags:
                msgs += _tag_truths(_trackers(site, [robot]), tag.epc, t, tag.x, tag.y)
            msgs += _object_truths(site, t, {tag.epc: (tag.x, tag.y) for tag in exp.tags})
        aperture = next((a for a in exp.antenna.apertures if _same_file(a.file, file)), None)
        if aperture is None:
            missing.append(name)
        else:
            msgs.append(
                wire.Truth(
                    entity_id=robot, kind="robot", t=t, x=aperture.x, y=aperture.y, theta=0.0
                )
            )
        items += [LogItem(m, name) for m in msgs]
    return Truths(items, missing)


def _boresight(
    site: Site | None, port: int, default: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> tuple[float, float, float]:
    """The world pose of the fixed antenna on ``port`` (the origin facing +x by default)."""
    for reader in site.readers if site else []:
        antenna = reader.antenna(port)
        if reader.robot is None and antenna is not None:
            return antenna.pose.x, antenna.pose.y, antenna.pose.theta
    return default


LAYOUT_TOLERANCE_M = 0.05
"""A truth antenna this far from the site's pose of its port is noted as another layout."""


def _layout_notes(site: Site | None, group: str, test: _Test) -> list[str]:
    """The antennas the test's truth places away from the site's poses of their ports."""
    notes: list[str] = []
    for port, where in sorted(test.antennas.items()) if site is not None else []:
        x, y, _ = _boresight(site, port, default=(math.nan, math.nan, 0.0))
        if math.isnan(x):
            notes.append(f"truth: {group} has antenna {port}; no fixed reader of the site has it")
        elif math.hypot(where.x - x, where.y - y) > LAYOUT_TOLERANCE_M:
            notes.append(
                f"truth: {group} places antenna {port} at ({where.x:.2f}, {where.y:.2f}) m, "
                f"the site at ({x:.2f}, {y:.2f}) m: the site describes another layout"
            )
    return notes


def _outside_notes(site: Site | None, epc: str, xy: list[tuple[float, float]]) -> list[str]:
    """How many true positions of a site tag lie outside its ``fixed_tag`` search bounds."""
    tag = site.tag(epc) if site is not None else None
    if site is None or tag is None or tag.estimator.kind != "fixed_tag" or not xy:
        return []
    from rfidloc.estimation import plugin

    bounds = plugin("fixed_tag").derive(site, epc).get("bounds")
    if bounds is None:
        return []
    x0, y0, x1, y1 = bounds
    tol = 1e-6
    out = sum(1 for x, y in xy if not (x0 - tol <= x <= x1 + tol and y0 - tol <= y <= y1 + tol))
    if not out:
        return []
    return [
        f"truth: {out} of {len(xy)} positions of tag {epc} lie outside its search bounds "
        f"x {x0:.2f}..{x1:.2f}, y {y0:.2f}..{y1:.2f} m (no pose can be there)"
    ]


def _known_tag(site: Site, epc: str) -> bool:
    """Whether an estimator of the site takes the tag: a site tag, tracked, or an object's."""
    return (
        site.tag(epc) is not None
        or any(epc in r.tracked_tags for r in site.robots)
        or any(t.epc == epc for o in site.objects for t in o.tags)
    )


def _tests(table: dict[str, Any], log: Log, site: Site | None) -> Truths:
    items: list[LogItem] = []
    missing: list[str] = []
    notes: list[str] = []
    noted: set[int] = set()
    placed: dict[str, list[tuple[float, float]]] = {}
    for name, t in _epochs(log).items():
        group, file = _group_of(name)
        raw = _pick(table, name)
        entry = None
        if raw is not None:
            test = _Test.model_validate(raw)
            entry = next((f for f in test.files if _same_file(f.file, file)), None)
        if raw is not None and id(raw) not in noted:
            noted.add(id(raw))
            notes += _layout_notes(site, group, test)
        if raw is None or entry is None:
            missing.append(name)
            continue
        if entry.x is not None and entry.y is not None:
            x, y = entry.x, entry.y
        elif entry.distance_m is not None:
            ax, ay, heading = _boresight(site, test.antenna.port, default=(math.nan, 0.0, 0.0))
            if math.isnan(ax) and site is not None:
                raise LogError(
                    f"truth: tests.{group}.antenna.port {test.antenna.port}: no fixed antenna "
                    f"of site {site.name!r} is on that port, so distance_m places no tag"
                )
            if math.isnan(ax):  # no site: the antenna at the origin facing +x
                ax = 0.0
            x = ax + entry.distance_m * math.cos(heading)
            y = ay + entry.distance_m * math.sin(heading)
        else:
            raise LogError(f"truth: tests.{group}.files[{entry.file}]: no x, y or distance_m")
        placed.setdefault(test.tag.epc, []).append((x, y))
        msgs = _tag_truths(_trackers(site, []), test.tag.epc, t, x, y)
        msgs += _object_truths(site, t, {test.tag.epc: (x, y)})
        items += [LogItem(m, name) for m in msgs]
    for epc, xy in placed.items():
        notes += _outside_notes(site, epc, xy)
    unknown = [epc for epc in placed if site is not None and not _known_tag(site, epc)]
    return Truths(items, missing, notes, unknown)


def _generic(doc: TruthDocument, log: Log) -> Truths:
    epochs = _epochs(log)
    by_file = {_group_of(name)[1]: t for name, t in epochs.items()} | epochs
    start = min(epochs.values(), default=0.0)
    items: list[LogItem] = []
    missing: list[str] = []
    for e in doc.truth:
        if e.file is not None and e.file not in by_file:
            missing.append(e.file)
            continue
        t = by_file[e.file] if e.file is not None else e.t if e.t is not None else start
        msg = wire.Truth(entity_id=e.entity, kind=e.kind, t=t, x=e.x, y=e.y, theta=e.theta)
        items.append(LogItem(msg, e.file or log.name))
    return Truths(items, missing)


def with_truth(log: Log, truths: Truths) -> list[LogItem]:
    """The log's items with the truth merged in time order (truth first at equal times)."""
    tagged = [(i.t, 0, n, i) for n, i in enumerate(truths.items)]
    tagged += [(i.t, 1, n, i) for n, i in enumerate(log.items)]
    tagged.sort(key=lambda x: (x[0], x[1], x[2]))
    return [item for *_, item in tagged]
