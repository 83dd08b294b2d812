"""Zones and the events of entities in them: pure logic (no I/O, no clock, deterministic).

A zone is a GeoJSON Polygon or MultiPolygon in site metres (the site's world frame, ``crs:
local``), validated with shapely (:func:`zone_geometry`). :class:`EventTracker` turns the
poses of one site, in the order they are published, into events:

- ``entered`` / ``exited``: the probability that the entity is inside a zone, ``p``, is the
  pose's Gaussian (mean x, y and the x-y block of its covariance) integrated over the
  polygon, on a fixed set of :data:`SIGMA_POINTS` equal-mass points of that Gaussian
  (:func:`inside_probability`). Hysteresis: ``entered`` when ``p >= p_in``; ``exited`` once
  ``p < p_out`` has held for the zone's ``exit_delay_s`` (a pose with ``p_out <= p < p_in``
  changes nothing), so a pose flickering on a border gives one pair, not one per flicker.
- ``dwell``: inside for the zone's ``dwell_s`` (once per stay).
- ``moved``: a static entity (object or tag) whose mean moved beyond the uncertainty of the
  two poses: squared Mahalanobis distance of the displacement under the sum of their x-y
  covariances above ``MovedRule.chi2`` (and at least ``min_m``), on ``confirm``
  poses in a row (one outlier pose moves nothing).
- ``appeared``: the first ``converged`` pose of an entity (again after it was lost);
  ``lost``: its status turns ``lost``.

Only world-frame poses take part (a robot's tags, in its frame, do not). Zone membership
and ``moved`` are judged on every pose but a ``lost`` one (the covariance says how sure an
initialising or ambiguous pose is) and held while the entity is lost. Time is each pose's
``t_update`` (the service's clock when it computed the pose).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import shapely
from shapely.geometry import shape
from shapely.geometry.base import BaseGeometry

from rfidloc.wire import EventType

ZoneKind = Literal["area", "dock_door", "shelf"]

RINGS, SPOKES = 8, 16
"""The sigma-point set: rings of equal probability mass of the standard bivariate normal
(radius at each ring's median mass, r^2 being chi-square with 2 degrees of freedom), each
with evenly spaced spokes (alternate rings offset half a spoke)."""

STATIC_KINDS = frozenset({"object", "tag"})


def unit_sigma_points(rings: int = RINGS, spokes: int = SPOKES) -> np.ndarray:
    """``rings * spokes`` points of equal mass of the standard bivariate normal, (N, 2)."""
    k = np.arange(rings)
    radius = np.sqrt(-2.0 * np.log1p(-(k + 0.5) / rings))
    pts = []
    for i, r in enumerate(radius):
        angle = (np.arange(spokes) + 0.5 * (i % 2)) * (2.0 * math.pi / spokes)
        pts.append(np.column_stack([r * np.cos(angle), r * np.sin(angle)]))
    return np.vstack(pts)


SIGMA_POINTS = unit_sigma_points()


def zone_geometry(geojson: Mapping[str, Any]) -> BaseGeometry:
    """The shapely geometry of a GeoJSON Polygon or MultiPolygon (site metres); ValueError
    with one line saying what is wrong (an unclosed ring, too few positions, a
    self-intersection and where, no area)."""
    kind = geojson.get("type")
    coords = geojson.get("coordinates")
    polygons = [coords] if kind == "Polygon" else coords if kind == "MultiPolygon" else None
    if polygons is None:
        raise ValueError(f"geometry: type {kind!r} is neither Polygon nor MultiPolygon")
    for p, rings in enumerate(polygons or []):
        if not rings:
            raise ValueError(f"geometry: polygon {p} has no ring")
        for r, ring in enumerate(rings):
            where = f"geometry: polygon {p} ring {r}" if kind == "MultiPolygon" else f"ring {r}"
            where = where if where.startswith("geometry") else f"geometry: {where}"
            if len(ring) < 4:
                raise ValueError(f"{where}: {len(ring)} positions, a ring needs at least 4")
            if tuple(ring[0]) != tuple(ring[-1]):
                raise ValueError(f"{where}: not closed (the last position must equal the first)")
    if not polygons:
        raise ValueError("geometry: a MultiPolygon without polygons")
    geom = shape({"type": kind, "coordinates": coords})
    if not geom.is_valid:
        raise ValueError(f"geometry: invalid polygon: {shapely.is_valid_reason(geom)}")
    if geom.area <= 0:
        raise ValueError("geometry: the polygon has no area")
    return geom


CovRoot = tuple[np.ndarray, float]
"""A square root ``L`` of a 2x2 covariance (``L @ L.T`` is it) and its largest standard
deviation."""


def cov_root(cov_xy: np.ndarray | list[list[float]]) -> CovRoot | None:
    """:data:`CovRoot` of a 2x2 covariance, in closed form (eigenvalues clipped at 0); None
    when it is not finite."""
    a, b, c = (
        float(cov_xy[0][0]),
        0.5 * (float(cov_xy[0][1]) + float(cov_xy[1][0])),
        float(cov_xy[1][1]),
    )
    if not all(math.isfinite(v) for v in (a, b, c)):
        return None
    half, gap = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
    big, small = max(half + gap, 0.0), max(half - gap, 0.0)
    if b == 0.0:  # axis-aligned
        vx, vy = (1.0, 0.0) if a >= c else (0.0, 1.0)
    else:
        vx, vy = big - c, b
        norm = math.hypot(vx, vy)
        vx, vy = vx / norm, vy / norm
    root = np.array([[vx, -vy], [vy, vx]]) * np.array([math.sqrt(big), math.sqrt(small)])
    return root, math.sqrt(big)


def _probability(
    geom: BaseGeometry,
    boundary: BaseGeometry,
    bounds: tuple[float, float, float, float],
    x: float,
    y: float,
    root: CovRoot | None,
    points: np.ndarray,
) -> float:
    if root is None:
        return 0.0
    scale, sigma = root
    x0, y0, x1, y1 = bounds
    if math.hypot(max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1)) > 5.0 * sigma:
        return 0.0  # far outside its bounding box: no point reaches it
    if sigma == 0.0:
        return float(shapely.contains_xy(geom, x, y))
    if float(shapely.distance(boundary, shapely.points(x, y))) > 5.0 * sigma:
        return float(shapely.contains_xy(geom, x, y))  # all points on one side
    pts = points @ scale.T + np.array([x, y])
    return float(np.mean(shapely.contains_xy(geom, pts[:, 0], pts[:, 1])))


def inside_probability(
    geom: BaseGeometry,
    x: float,
    y: float,
    cov_xy: np.ndarray | list[list[float]],
    points: np.ndarray = SIGMA_POINTS,
) -> float:
    """P(inside ``geom``) of the Gaussian N((x, y), cov_xy), on the fixed sigma points (a
    point test when the covariance is zero, 0 when it is not finite)."""
    return _probability(geom, geom.boundary, geom.bounds, x, y, cov_root(cov_xy), points)


@dataclass(frozen=True)
class Zone:
    """A zone as the tracker uses it."""

    id: str
    kind: ZoneKind
    geom: BaseGeometry
    p_in: float = 0.7
    p_out: float = 0.3
    dwell_s: float | None = None
    exit_delay_s: float = 0.0

    boundary: BaseGeometry = field(init=False, repr=False, compare=False)
    bounds: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        shapely.prepare(self.geom)
        object.__setattr__(self, "boundary", self.geom.boundary)
        object.__setattr__(self, "bounds", tuple(self.geom.bounds))
        shapely.prepare(self.boundary)

    def probability(self, x: float, y: float, root: CovRoot | None) -> float:
        """P(inside) of a pose with mean (x, y) and covariance root ``root``."""
        return _probability(self.geom, self.boundary, self.bounds, x, y, root, SIGMA_POINTS)


@dataclass(frozen=True)
class MovedRule:
    """When a static entity counts as moved (see the module docstring)."""

    chi2: float = 13.82
    """chi-square, 2 degrees of freedom, at 0.999."""
    min_m: float = 0.0
    confirm: int = 3


@dataclass(frozen=True)
class Event:
    """One event; ``pose`` is the pose document that caused it."""

    type: EventType
    t: float
    entity: str
    kind: str
    zone: str | None
    zone_kind: str | None
    probability: float | None
    pose: Mapping[str, Any]
    duration_s: float | None = None
    """dwell and exited: how long the entity had been inside, s."""
    distance_m: float | None = None
    """moved: how far its mean moved, m."""


@dataclass
class _Stay:
    inside: bool = False
    since: float = 0.0
    below_since: float | None = None
    dwelt: bool = False


@dataclass
class _Entity:
    t_update: float = -math.inf
    status: str | None = None
    tracked: bool = False
    """Appeared and not lost since."""
    anchor: tuple[float, float, np.ndarray] | None = None
    away: int = 0
    stays: dict[str, _Stay] = field(default_factory=dict)


def _cov_xy(pose: Mapping[str, Any]) -> np.ndarray:
    cov = pose.get("cov") or [[0.0, 0.0], [0.0, 0.0]]
    return np.array([[cov[0][0], cov[0][1]], [cov[1][0], cov[1][1]]], dtype=float)


class EventTracker:
    """The events of one site's entities, from its poses (not thread-safe: one caller at a
    time)."""

    def __init__(self, zones: Iterable[Zone], moved: MovedRule | None = None) -> None:
        self.zones = list(zones)
        self.moved = moved or MovedRule()
        self._entities: dict[str, _Entity] = {}

    def occupants(self) -> dict[str, list[str]]:
        """Zone id -> the entities inside it now (sorted)."""
        out: dict[str, list[str]] = {z.id: [] for z in self.zones}
        for eid, ent in self._entities.items():
            for zid, stay in ent.stays.items():
                if stay.inside and zid in out:
                    out[zid].append(eid)
        return {z: sorted(v) for z, v in out.items()}

    def update(self, pose: Mapping[str, Any]) -> list[Event]:
        """The events one newly published pose causes (none for an older or equal
        ``t_update`` than the entity's last, or a pose not in the world frame)."""
        if pose.get("frame") != "world":
            return []
        eid, t = str(pose["entity_id"]), float(pose["t_update"])
        ent = self._entities.setdefault(eid, _Entity())
        if t <= ent.t_update:
            return []
        ent.t_update = t
        status, kind = str(pose["status"]), str(pose["kind"])
        events: list[Event] = []

        def event(type_: EventType, zone: Zone | None = None, **kw: Any) -> None:
            events.append(
                Event(
                    type_,
                    t,
                    eid,
                    kind,
                    zone.id if zone else None,
                    zone.kind if zone else None,
                    kw.pop("probability", None),
                    pose,
                    **kw,
                )
            )

        if status == "lost" and ent.status != "lost" and ent.tracked:
            ent.tracked = False
            ent.anchor, ent.away = None, 0
            event("lost")
        elif status == "converged" and not ent.tracked:
            ent.tracked = True
            event("appeared")
        ent.status = status
        if status == "lost":
            return events
        x, y, cov = float(pose["x"]), float(pose["y"]), _cov_xy(pose)
        if kind in STATIC_KINDS and ent.tracked:
            self._moved(ent, x, y, cov, event)
        root = cov_root(cov) if self.zones else None
        for zone in self.zones:
            p = zone.probability(x, y, root)
            stay = ent.stays.setdefault(zone.id, _Stay())
            if not stay.inside:
                if p >= zone.p_in:
                    stay.inside, stay.since, stay.below_since, stay.dwelt = True, t, None, False
                    event("entered", zone, probability=p)
                continue
            if p < zone.p_out:
                if stay.below_since is None:
                    stay.below_since = t
                if t - stay.below_since >= zone.exit_delay_s:
                    stay.inside = False
                    event("exited", zone, probability=p, duration_s=stay.below_since - stay.since)
                continue
            stay.below_since = None
            if zone.dwell_s is not None and not stay.dwelt and t - stay.since >= zone.dwell_s:
                stay.dwelt = True
                event("dwell", zone, probability=p, duration_s=t - stay.since)
        return events

    def _moved(self, ent: _Entity, x: float, y: float, cov: np.ndarray, event: Any) -> None:
        if ent.anchor is None:
            ent.anchor, ent.away = (x, y, cov), 0
            return
        ax, ay, acov = ent.anchor
        dx, dy = x - ax, y - ay
        (a, b), (_, c) = acov + cov  # the sum of two covariances: symmetric
        det = a * c - b * b
        d2 = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det if det > 1e-24 else math.inf
        dist = math.hypot(dx, dy)
        if d2 > self.moved.chi2 and dist >= self.moved.min_m:
            ent.away += 1
            if ent.away >= self.moved.confirm:
                ent.anchor, ent.away = (x, y, cov), 0
                event("moved", probability=_chi2_2_cdf(d2), distance_m=dist)
        else:
            ent.away = 0


def _chi2_2_cdf(d2: float) -> float:
    """P(chi-square with 2 degrees of freedom <= d2)."""
    return 1.0 - math.exp(-0.5 * d2) if math.isfinite(d2) else 1.0
