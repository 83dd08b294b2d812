"""HF-band RFID physics for floor-tag localisation (Mi & Takahashi, Sensors 2016).

Detection sphere (eq. 5), reader positions in the world frame (eq. 2), the two reader
layouts of the paper (96 small readers, 8 large readers) and square floor-tag lattices.

The paper's Figures 4 and 6 (exact reader arrangements) are not available; the layouts
below are the simplest cross patterns consistent with the stated counts and intervals:

* 96 readers: a plus-shaped cross of two 4-wide, 14-long arms (14*4 + 14*4 - 4*4 = 96) on a
  grid of l1 = 44.5 mm in x and l2 = 37.5 mm in y, centred on the robot.
* 8 readers: two readers on each of the four arms of a cross, at 100 mm and 200 mm from
  the centre (l1 = l2 = 100 mm), i.e. (+-0.1, 0), (+-0.2, 0), (0, +-0.1), (0, +-0.2) m.
  The paper reduced 24 readers to "a quarter" and needed a cross; four arms of two readers
  is the only cross with eight readers and a uniform 100 mm interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import chain

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]

#: Tag densities (tags per square metre) studied by the paper (Section 4.3).
PAPER_DENSITIES: tuple[int, ...] = (400, 100, 25, 16)


@dataclass(frozen=True)
class ReaderLayout:
    """Reader antennas on the robot and their detection sphere (Section 5.1, Figure 8).

    ``antenna_height_m`` is the antenna height above the floor (h_a, i.e. wz_r),
    ``centre_depth_m`` the depth h_c of the sphere centre below the antenna and
    ``radius_m`` the sphere radius R.
    """

    name: str
    positions_xy: FloatArray
    antenna_size_m: float
    antenna_height_m: float
    centre_depth_m: float
    radius_m: float

    @property
    def n_readers(self) -> int:
        """Number of readers."""
        return int(self.positions_xy.shape[0])

    def horizontal_radius(self, tag_height_m: float = 0.0) -> float:
        """Radius of the disc where the sphere (eq. 5) meets the tag plane."""
        return horizontal_detection_radius(
            self.antenna_height_m, self.centre_depth_m, self.radius_m, tag_height_m
        )


def horizontal_detection_radius(
    antenna_height_m: float, centre_depth_m: float, radius_m: float, tag_height_m: float = 0.0
) -> float:
    """sqrt(R^2 - (z_r - h_c - z_tag)^2): eq. 5 restricted to the tag plane (0 if it misses)."""
    dz = antenna_height_m - centre_depth_m - tag_height_m
    return math.sqrt(max(radius_m * radius_m - dz * dz, 0.0))


def reader_positions_world(pose: ArrayLike, reader_xy: ArrayLike) -> FloatArray:
    """World (x, y) of each reader for one or many robot poses, eq. 2.

    ``pose`` is (3,) or (N, 3) as (x, y, theta); ``reader_xy`` is (R, 2) in the robot frame.
    Returns (R, 2) for one pose, (N, R, 2) for many.
    """
    p = np.asarray(pose, dtype=float)
    r = np.asarray(reader_xy, dtype=float)
    single = p.ndim == 1
    p = np.atleast_2d(p)
    c = np.cos(p[:, 2])[:, None]
    s = np.sin(p[:, 2])[:, None]
    wx = c * r[None, :, 0] - s * r[None, :, 1] + p[:, 0:1]
    wy = s * r[None, :, 0] + c * r[None, :, 1] + p[:, 1:2]
    out = np.stack([wx, wy], axis=-1)
    return out[0] if single else out


def in_detection_sphere(
    reader_xyz: ArrayLike, tag_xyz: ArrayLike, centre_depth_m: float, radius_m: float
) -> NDArray[np.bool_]:
    """Eq. 5, elementwise over broadcast (..., 3) reader and tag positions.

    (x_r - x_tag)^2 + (y_r - y_tag)^2 + (z_r - h_c - z_tag)^2 < R^2.
    """
    r = np.asarray(reader_xyz, dtype=float)
    t = np.asarray(tag_xyz, dtype=float)
    dx = r[..., 0] - t[..., 0]
    dy = r[..., 1] - t[..., 1]
    dz = r[..., 2] - centre_depth_m - t[..., 2]
    return dx * dx + dy * dy + dz * dz < radius_m * radius_m


def detection_matrix(
    reader_xyz: ArrayLike, tag_xyz: ArrayLike, centre_depth_m: float, radius_m: float
) -> NDArray[np.bool_]:
    """Eq. 5 for every reader x tag pair: (R, K) True where the tag is detected."""
    r = np.asarray(reader_xyz, dtype=float)
    t = np.asarray(tag_xyz, dtype=float)
    return in_detection_sphere(r[:, None, :], t[None, :, :], centre_depth_m, radius_m)


class TagField:
    """The tags actually on the floor, and which of them the readers detect (eq. 5).

    A k-d tree over the tags keeps a detection query O(readers log K); eq. 5 is then applied
    exactly to the candidates.
    """

    def __init__(self, tag_xy: ArrayLike, tag_height_m: float = 0.0) -> None:
        xy = np.asarray(tag_xy, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"tag_xy must have shape (K, 2), got {xy.shape}")
        self.tag_xyz = np.column_stack([xy, np.full(xy.shape[0], tag_height_m)])
        self._tree = cKDTree(xy)

    def detect(self, pose: ArrayLike, layout: ReaderLayout) -> list[tuple[int, int]]:
        """(reader, tag) pairs detected with the robot at ``pose`` (eq. 2, eq. 5), sorted."""
        reader_xy = reader_positions_world(pose, layout.positions_xy)
        candidates = self._tree.query_ball_point(reader_xy, layout.radius_m)
        counts = np.fromiter((len(c) for c in candidates), dtype=np.intp, count=len(candidates))
        if not counts.any():
            return []
        reader = np.repeat(np.arange(counts.size), counts)
        tag = np.fromiter(chain.from_iterable(candidates), dtype=np.intp, count=int(counts.sum()))
        rxyz = np.column_stack([reader_xy[reader], np.full(reader.size, layout.antenna_height_m)])
        hit = in_detection_sphere(rxyz, self.tag_xyz[tag], layout.centre_depth_m, layout.radius_m)
        reader, tag = reader[hit], tag[hit]
        order = np.lexsort((tag, reader))
        return list(zip(reader[order].tolist(), tag[order].tolist(), strict=True))


def cross_layout_96() -> ReaderLayout:
    """The 96-reader system: 30x30 mm antennas, l1 = 44.5 mm, l2 = 37.5 mm (Section 4.1).

    Heights from Section 5.3: h_a = 20 mm, h_c = 8 mm, R = 15 mm.
    """
    l1, l2 = 0.0445, 0.0375
    long_axis = np.arange(14) - 6.5
    short_axis = np.arange(4) - 1.5
    cells: set[tuple[float, float]] = set()
    for a in long_axis:
        for b in short_axis:
            cells.add((a, b))  # arm along x
            cells.add((b, a))  # arm along y
    grid = np.array(sorted(cells), dtype=float)
    positions = grid * np.array([l1, l2])
    return ReaderLayout(
        name="96 readers",
        positions_xy=positions,
        antenna_size_m=0.030,
        antenna_height_m=0.020,
        centre_depth_m=0.008,
        radius_m=0.015,
    )


def cross_layout_8(antenna_height_m: float = 0.024) -> ReaderLayout:
    """The 8-reader system: 60x60 mm antennas, l1 = l2 = 100 mm (Section 4.2).

    Section 5.4: R = 30 mm, h_c = 24 mm, wz_r = 24 mm (simulation); the real robot used
    15 mm (Section 6), passed as ``antenna_height_m``.
    """
    d = 0.100
    positions = np.array(
        [
            [d, 0.0],
            [2 * d, 0.0],
            [-d, 0.0],
            [-2 * d, 0.0],
            [0.0, d],
            [0.0, 2 * d],
            [0.0, -d],
            [0.0, -2 * d],
        ]
    )
    return ReaderLayout(
        name="8 readers",
        positions_xy=positions,
        antenna_size_m=0.060,
        antenna_height_m=antenna_height_m,
        centre_depth_m=0.024,
        radius_m=0.030,
    )


def lattice_pitch(density_per_m2: float) -> float:
    """Pitch of a square lattice with the given density: 1 / sqrt(density)."""
    if density_per_m2 <= 0:
        raise ValueError("density_per_m2 must be positive")
    return 1.0 / math.sqrt(density_per_m2)


def tag_lattice(
    density_per_m2: float,
    width_m: float,
    height_m: float,
    *,
    origin_xy: tuple[float, float] = (0.0, 0.0),
    jitter_std_m: float = 0.0,
    rng: np.random.Generator | None = None,
) -> FloatArray:
    """Square floor-tag lattice (Section 4.3, Figure 7) covering [0, width] x [0, height].

    Tags sit at origin + pitch * (i, j). With ``jitter_std_m`` > 0 each tag is displaced by
    isotropic Gaussian installation error (Section 6) drawn from ``rng``.
    """
    pitch = lattice_pitch(density_per_m2)
    nx = math.floor(width_m / pitch + 1e-9) + 1
    ny = math.floor(height_m / pitch + 1e-9) + 1
    gx, gy = np.meshgrid(np.arange(nx) * pitch, np.arange(ny) * pitch, indexing="ij")
    xy = np.column_stack([gx.ravel(), gy.ravel()]) + np.asarray(origin_xy, dtype=float)
    if jitter_std_m > 0.0:
        if rng is None:
            raise ValueError("jitter_std_m > 0 needs an rng")
        xy = xy + rng.normal(0.0, jitter_std_m, size=xy.shape)
    return xy


class TagDiscIndex:
    """Exact "is any tag strictly within r of this point?" for many points at once.

    When the tags form a complete square lattice with pitch > r (the paper's floors), only the
    four lattice nodes at the corners of the point's lattice cell can be within r: O(1) per
    point. Any other
    map falls back to a k-d tree query (O(log K) per point). Used for negative information,
    where every silent reader at every particle is queried.
    """

    def __init__(self, tag_xy: ArrayLike, radius_m: float) -> None:
        xy = np.asarray(tag_xy, dtype=float)
        if radius_m <= 0.0:
            raise ValueError("radius_m must be positive")
        self.radius_m = float(radius_m)
        self._lattice = _as_lattice(xy)
        if self._lattice is not None and self._lattice[1] <= radius_m:
            self._lattice = None
        self._tree = cKDTree(xy) if self._lattice is None else None

    @property
    def uses_lattice(self) -> bool:
        """True when the O(1) lattice arithmetic is in use."""
        return self._lattice is not None

    def any_within(self, points: ArrayLike) -> NDArray[np.bool_]:
        """(P,) True where some tag lies strictly closer than ``radius_m`` to the point."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if self._lattice is None:
            assert self._tree is not None
            dist, _ = self._tree.query(p, k=1, distance_upper_bound=self.radius_m)
            return np.asarray(np.isfinite(dist) & (dist < self.radius_m))
        origin, pitch, counts = self._lattice
        q = (p - origin) / pitch
        r2 = (self.radius_m / pitch) ** 2
        # With r < pitch / 2 only the nearest node can be inside; otherwise the four corners.
        corners = ((0.0, 0.0),) if 2.0 * self.radius_m < pitch else _CORNERS
        base = np.rint(q) if len(corners) == 1 else np.floor(q)
        hit = np.zeros(p.shape[0], dtype=bool)
        for di, dj in corners:
            ni, nj = base[:, 0] + di, base[:, 1] + dj
            inside = (ni >= 0.0) & (ni < counts[0]) & (nj >= 0.0) & (nj < counts[1])
            hit |= inside & ((q[:, 0] - ni) ** 2 + (q[:, 1] - nj) ** 2 < r2)
        return hit


_CORNERS = ((0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0))


def _as_lattice(xy: FloatArray) -> tuple[FloatArray, float, tuple[int, int]] | None:
    """(origin, pitch, (nx, ny)) if ``xy`` is exactly a full square lattice, else None."""
    if xy.shape[0] < 4:
        return None
    origin = xy.min(axis=0)
    span = xy.max(axis=0) - origin
    xs = np.unique(np.round(xy[:, 0] - origin[0], 9))
    if xs.size < 2:
        return None
    pitch = float(xs[1] - xs[0])
    if pitch <= 0.0:
        return None
    nx = round(float(span[0]) / pitch) + 1
    ny = round(float(span[1]) / pitch) + 1
    if nx * ny != xy.shape[0]:
        return None
    ij = (xy - origin) / pitch
    if not np.allclose(ij, np.rint(ij), atol=1e-6, rtol=0.0):
        return None
    flat = np.rint(ij[:, 0]).astype(np.int64) * ny + np.rint(ij[:, 1]).astype(np.int64)
    if np.unique(flat).size != xy.shape[0]:
        return None
    return origin, pitch, (nx, ny)
