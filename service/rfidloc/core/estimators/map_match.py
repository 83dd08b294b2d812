"""Single-antenna power-map matching of an object's pose (Saab & Msheik, Section IV-B).

An object carries M >= 3 tags at known positions in its own frame; one stationary antenna
reads one RSSI per tag. A lookup table ("power map", Section II-E) holds the modelled RSSI of
all M tags (eq. 4) for every cell ``(d, phi, theta)``: the polar coordinates ``(d, phi)`` of
tag 1 (the pivot) from the antenna and the object's rotation ``theta``. A reading is matched
to the cell minimising ``E(k) = sqrt(sum_j (p_jk - p_hat_j)^2)`` (eq. 14); the match is valid
iff ``E <= C`` (eq. 19), and invalid matches leave the pose unchanged (Remark 3).

**Object frame.** ``tags_xy`` are the tag positions in the object frame; the estimate is the
object frame's origin in world coordinates and its heading. Putting tag 1 at the origin makes
the pose the paper's pivot ``(d_1, phi_1, theta)``.

**Grid.** ``d`` takes ``Q_d + 1`` values from ``d_min`` to ``d_max`` inclusive, ``phi`` takes
``Q_phi + 1`` values over ``[phi_min, phi_max]`` (the paper's ``Delta phi = phi_max / Q`` with
``phi_min = 0``; for a lobe ``±phi_max`` the step is ``(phi_max - phi_min) / Q_phi``), and
``theta`` takes ``Q_theta`` values ``2 pi i / Q_theta`` -- the loops of the paper's
pseudo-code, flattened in that order into cell index ``k``. The table is stored as M contiguous
float64 rows ("M tables, one per tag").

**Search.** ``"scan"`` evaluates eq. 14 over the whole table (the paper's comparator).
``"kdtree"`` is an exact nearest-neighbour search in the M-dimensional power space
(``scipy.spatial.cKDTree``): its candidates within a relative 1e-9 band of the nearest
distance are re-scored with the scan's own arithmetic, and ties go to the lowest cell index,
exactly as ``numpy.argmin`` in the scan, so both return the same cell bit for bit.

**Cache.** Tables are memoised in a :class:`PowerMapCache` the caller owns (bounded LRU keyed
on the hashable :class:`MapGeometry`; no module-level state). A matcher without a cache gets a
private one.

**Improvements** (off by default, the paper's defaults): ``refine=True`` polishes the best cell
by a bounded Levenberg-Marquardt least-squares fit of eq. 14 over continuous
``(d, phi, theta)``; ``temporal=True`` averages successive valid poses of a static or slowly
moving object (cumulative mean turning into an exponential average with weight
``temporal_alpha_min``; circular in heading; restarted when the matcher becomes lost);
``point="posterior"`` reports the likelihood-weighted mean pose of all cells with ``E <= C``
(on a coarser ``posterior_q_levels`` copy of the map) instead of the single best cell
(``point="cell"``). The named variants combining them are the estimation layer's
(:mod:`rfidloc.estimation.map_match`). Remark 1's RSS moving average
(``averaging_window``) and Remark 4's search confinement (``confine_search``) are the paper's
own options, off by default (Remark 4 is a speed-up the paper offers, not part of its
experiments). Confinement searches, by scan, the cells whose tag-1 power is within C of the
first valid match's, and falls back to the full search when that subset has no valid match.

**Phase** (``phase="tags"``, the "phase" variant; not in the paper, which uses RSSI only).
A reader reports each read's round-trip phase ``phi_j = (4 pi d_j / lambda + phi_0) mod 2 pi``
(Nikitin et al., IEEE RFID 2010, eq. 1) with one unknown offset ``phi_0`` per antenna and
channel, common to the object's tags (tags of one model share their backscatter phase). The
difference to tag 1 cancels it; a static object's differences are averaged over the rounds as
unit phasors, ``psi_j = arg sum_r exp(j (phi_jr - phi_1r))`` over the ``n_j`` rounds that read
both. The posterior weights of the valid cells gain a von Mises factor per tag::

    w_k *= exp(kappa_j cos(psi_j - 4 pi (d_jk - d_1k) / lambda))                    (P3)
    1 / kappa_j = 2 sigma_phi^2 / n_j + (4 pi / lambda)^2 (L^2 (dtheta^2 + dphi^2) + dd^2) / 12

(reader phase noise averaged over the rounds, plus the spread of ``d_j - d_1`` inside one
cell of the posterior's grid, ``L`` the largest distance of a tag from tag 1). Distances do
not change when the object turns about the antenna, so phase, like RSSI in the flat part of
the lobe, leaves that rotation open; it sharpens the distances and the side facing the
antenna. Needs ``point="posterior"``.

**Covariance.** From the set of cells whose ``E <= C`` for the current reading (the poses the
validity test cannot tell apart), plus the grid's quantisation variance; the temporal variant
scales it by the averaging's variance factor. Computed lazily in :meth:`MapMatcher.estimate`.

**Status.** ``initialising`` until the first valid match; ``converged`` while valid matches keep
coming; ``lost`` after ``lost_after_invalid`` consecutive rounds without a valid match (invalid
or incomplete); a valid match converges it again.
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Self

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import ndimage
from scipy.sparse import coo_array
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from rfidloc.core import kernels, kernels_map_match, rf
from rfidloc.core.angles import angle_diff, wrap_angle
from rfidloc.core.particles import (
    AmbiguousMinSeparation,
    AmbiguousMinWeight,
    ModeSplit,
    top_std,
)
from rfidloc.core.pathloss import PathLossModel, PiecewiseLoss, TagPattern, polar_from_antenna
from rfidloc.core.planning import COLLINEAR_RATIO, collinearity, match_threshold
from rfidloc.core.types import (
    Estimate,
    Status,
    decode_array,
    encode_array,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

PointEstimate = Literal["cell", "posterior"]
SearchMethod = Literal["scan", "kdtree"]

_KD_BAND_REL = 1e-9
_KD_BAND_ABS = 1e-9
_KD_K = 8
_COV_MIN_CELLS = 32
#: Tables up to this many cells keep per-pivot origin frames (:meth:`PowerMap.origin_frames`).
_ORIGIN_CACHE_MAX_CELLS = 200_000


class MapMatchConfig(BaseModel):
    """Validated configuration of a :class:`MapMatcher` (Saab & Msheik Section IV)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    tags_xy: tuple[tuple[float, float], ...] = Field(
        min_length=3, description="tag positions in the object frame, m; tag 1 is the pivot"
    )
    tag_epcs: tuple[str, ...] | None = Field(None, description="optional EPC per tag")
    tag_patterns: tuple[TagPattern | None, ...] | None = Field(
        None,
        description="per tag (tags_xy order), its own gain pattern with the axis in the "
        "object frame (Site.tag_patterns; None: none)",
    )
    antenna_xy: tuple[float, float] = (0.0, 0.0)
    antenna_boresight_rad: float = Field(0.0, description="main-beam direction, world frame")
    path_loss: PathLossModel = Field(
        default_factory=lambda: PathLossModel(q=2.0, angle_loss=PiecewiseLoss())
    )
    d_min_m: float = Field(0.5, gt=0.0, description="far-field start")
    d_max_m: float = Field(3.5, gt=0.0, description="reader/antenna range")
    phi_min_deg: float = Field(-50.0, ge=-180.0, le=180.0)
    phi_max_deg: float = Field(50.0, ge=-180.0, le=180.0)
    q_levels: int = Field(100, ge=2, le=2000, description="Q, spatial quantising levels")
    q_d: int | None = Field(None, ge=1, le=5000, description="override Q for distance")
    q_phi: int | None = Field(None, ge=1, le=5000, description="override Q for phi")
    q_theta: int | None = Field(None, ge=4, le=5000, description="override Q for rotation")
    sigma_db: float = Field(1.0, ge=0.0, description="shadowing std used for C (eq. 19)")
    delta_p_db: float = Field(1.0, ge=0.0, description="reader resolution used for C")
    match_threshold_db: float | None = Field(None, gt=0.0, description="explicit C, dB")
    averaging_window: int = Field(1, ge=1, le=100_000, description="Remark 1 RSS average, samples")
    confine_search: bool = Field(False, description="Remark 4 search confinement")
    search: SearchMethod = "kdtree"
    point: PointEstimate = Field(
        "cell", description="cell: the best cell (eq. 14); posterior: the valid cells' mean"
    )
    refine: bool = Field(False, description="polish the best cell by least squares (eq. 14)")
    temporal: bool = Field(False, description="average successive valid poses over time")
    temporal_alpha_min: float = Field(0.1, gt=0.0, le=1.0)
    refine_max_iter: int = Field(12, ge=1, le=200)
    posterior_q_levels: int = Field(
        50, ge=2, le=2000, description="Q of the coarser map the posterior variant averages over"
    )
    phase: Literal["off", "tags"] = Field(
        "off",
        description="off: RSSI only (the paper); tags: also weigh the posterior's cells by the "
        "tags' phase differences to tag 1, averaged over the rounds (P3)",
    )
    phase_frequency_hz: float = Field(
        rf.FREQUENCY_HZ, gt=0.0, description="carrier frequency of the phase (lambda = c / f)"
    )
    phase_noise_std_rad: float = Field(
        0.1, gt=0.0, description="reader phase noise per read, rad (sigma_phi of P3)"
    )
    missing_tags: Literal["off", "marginal"] = Field(
        "off",
        description="off: a reading needs every tag (the paper); marginal: match on the tags "
        "read, without the unread tags' terms of eq. 14 (a pose from 2 read tags, converged "
        "from 3)",
    )
    lost_after_invalid: int = Field(10, ge=1)
    cov_max_cells: int = Field(4000, ge=1)
    cov_q_levels: int | None = Field(
        25,
        ge=2,
        le=2000,
        description="Q of the coarser table the validity-set covariance is evaluated on "
        "(None: the search table itself)",
    )
    cov_refresh_valid: int = Field(
        10, ge=1, description="recompute the covariance after this many valid rounds (1: each)"
    )
    cov_refresh_stagger: bool = Field(
        True,
        description="spread the refreshes of matchers with different seeds over "
        "cov_refresh_valid rounds (the objects of one reader start together and would all "
        "recompute in the same round: a latency spike every cov_refresh_valid rounds)",
    )
    cov_of: Literal["estimate", "set"] = Field(
        "estimate",
        description="'set': the validity set's own covariance; 'estimate': the covariance "
        "of the published pose's error, twice the set's for the variants that publish one "
        "cell of the set (the cell and the true pose are both spread like the set), the "
        "set's for 'posterior' (its mean), plus the model's own error (model_xy_error_m, "
        "model_theta_error_rad) and, for a collinear layout, the mirror pose's share",
    )
    model_xy_error_m: float = Field(
        0.224,
        ge=0.0,
        description="std per axis of the model's own position error, which no reading "
        "averages out (the antenna's real pattern, multipath): Table 5's best case (80 cm, "
        "M = 4: mean distance error 28.1 cm) as a 2-D Gaussian (x sqrt(2 / pi))",
    )
    model_theta_error_rad: float = Field(
        0.175,
        ge=0.0,
        description="std of the model's own heading error: Table 5's best case (8.0 deg "
        "mean) as a Gaussian (x sqrt(pi / 2))",
    )
    max_cells: int = Field(20_000_000, ge=1, description="refuse larger tables")
    converged_xy_std_m: float | None = Field(
        None,
        gt=0.0,
        description="converged only while the validity set's largest positional std is "
        "below; None: that of a uniform spread over the object's own extent (its largest "
        "tag separation / sqrt(12)), i.e. the set places the object to within its size",
    )
    converged_theta_std_rad: float = Field(
        math.pi / 2.0 / math.sqrt(12.0),
        gt=0.0,
        description="converged only while the set's heading std is below; default: that of "
        "a uniform heading over a quarter turn, i.e. the side facing the antenna is known",
    )
    ambiguous_min_weight: AmbiguousMinWeight = 0.05  # a connected part of the set
    ambiguous_min_separation: AmbiguousMinSeparation = 2.0  # also the mirror pose's test
    collinear_ratio: float = Field(
        COLLINEAR_RATIO,
        ge=0.0,
        lt=1.0,
        description="the layout is (nearly) collinear when the smallest singular value of its "
        "centred tag positions is below this fraction of the largest (planning.collinearity): "
        "its mirror image about the antenna's ray has the same tag distances, so the heading "
        "is open between the pose and its mirror (pi apart when the line faces the antenna)",
    )

    kernel: Literal["auto", "numpy", "numba"] = Field(
        "auto",
        description="numpy: the reference validity-set evidence (k-d search, labelling, "
        "moments); numba: the same in one compiled pass over the covariance table (the same "
        "cells, parts and counts, the moments equal to summation order); auto: numba when "
        "installed",
    )

    @model_validator(mode="after")
    def _check(self) -> MapMatchConfig:
        if self.phase != "off" and self.point != "posterior":
            raise ValueError("phase: weighs the posterior's cells; needs point='posterior'")
        if self.refine and self.point == "posterior":
            raise ValueError("refine: polishes the best cell; point='posterior' publishes none")
        if self.d_min_m >= self.d_max_m:
            raise ValueError(f"d_min_m ({self.d_min_m}) must be below d_max_m ({self.d_max_m})")
        if self.phi_min_deg >= self.phi_max_deg:
            raise ValueError("phi_min_deg must be below phi_max_deg")
        if len(set(self.tags_xy)) != len(self.tags_xy):
            raise ValueError("tags_xy: tag positions must be distinct")
        if self.tag_patterns is not None and len(self.tag_patterns) != len(self.tags_xy):
            raise ValueError("tag_patterns must have one entry per entry of tags_xy")
        if self.tag_epcs is not None:
            if len(self.tag_epcs) != len(self.tags_xy):
                raise ValueError("tag_epcs must have one EPC per entry of tags_xy")
            if len(set(self.tag_epcs)) != len(self.tag_epcs):
                raise ValueError("tag_epcs must be unique")
        nd, nphi, nth = self.grid_shape
        if nd * nphi * nth > self.max_cells:
            raise ValueError(f"q_levels/q_d/q_phi/q_theta give {nd * nphi * nth} cells > max_cells")
        if self.kernel == "numba" and not kernels.numba_available():
            raise ValueError(kernels.NEEDS_NUMBA)
        for name in ("posterior_q_levels", "cov_q_levels"):
            q = getattr(self, name)
            if q is not None and (q + 1) ** 2 * q > self.max_cells:
                raise ValueError(f"{name}: {q} gives {(q + 1) ** 2 * q:,} cells > max_cells")
        return self

    @property
    def compiled(self) -> bool:
        """Whether the validity-set evidence runs compiled (``kernel``, "auto" resolved)."""
        return self.kernel == "numba" or (self.kernel == "auto" and kernels.numba_available())

    @property
    def n_tags(self) -> int:
        """M, the number of tags on the object."""
        return len(self.tags_xy)

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """Number of (d, phi, theta) grid values."""
        q = self.q_levels
        return ((self.q_d or q) + 1, (self.q_phi or q) + 1, self.q_theta or q)

    @property
    def converged_xy_std(self) -> float:
        """The positional spread below which the matcher may converge (see the field)."""
        if self.converged_xy_std_m is not None:
            return self.converged_xy_std_m
        t = np.asarray(self.tags_xy, dtype=float)
        extent = float(np.max(np.hypot(*(t[:, None, :] - t[None, :, :]).transpose(2, 0, 1))))
        return extent / math.sqrt(12.0)

    @property
    def collinear(self) -> bool:
        """Whether the tag layout leaves the heading open (see ``collinear_ratio``)."""
        return collinearity(self.tags_xy) < self.collinear_ratio

    @property
    def threshold_db(self) -> float:
        """C: explicit, or eq. 19 from sigma, delta P and M."""
        if self.match_threshold_db is not None:
            return self.match_threshold_db
        return match_threshold(self.sigma_db, self.delta_p_db, self.n_tags)

    def geometry(self, q_levels: int | None = None) -> MapGeometry:
        """The hashable table key (antenna-frame table; the antenna pose is applied later).

        ``q_levels`` overrides every Q (the posterior variant's coarser map).
        """
        t1 = self.tags_xy[0]
        rel = tuple((x - t1[0], y - t1[1]) for x, y in self.tags_xy)
        nd, nphi, nth = self.grid_shape if q_levels is None else (q_levels + 1,) * 2 + (q_levels,)
        return MapGeometry(
            tags_rel=rel,
            path_loss=self.path_loss,
            d_min_m=self.d_min_m,
            d_max_m=self.d_max_m,
            phi_min_rad=math.radians(self.phi_min_deg),
            phi_max_rad=math.radians(self.phi_max_deg),
            n_d=nd,
            n_phi=nphi,
            n_theta=nth,
            tag_patterns=self.tag_patterns or (),
        )


@dataclass(frozen=True)
class MapGeometry:
    """Everything a power map depends on; hashable, so it keys the cache."""

    tags_rel: tuple[tuple[float, float], ...]
    path_loss: PathLossModel
    d_min_m: float
    d_max_m: float
    phi_min_rad: float
    phi_max_rad: float
    n_d: int
    n_phi: int
    n_theta: int
    tag_patterns: tuple[TagPattern | None, ...] = ()
    """Per tag, its own pattern (axis in the object frame); empty: none."""

    def axes(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Grid values of d, phi and theta (pseudo-code of Section II-E)."""
        d = np.linspace(self.d_min_m, self.d_max_m, self.n_d)
        phi = np.linspace(self.phi_min_rad, self.phi_max_rad, self.n_phi)
        theta = 2.0 * np.pi * np.arange(self.n_theta) / self.n_theta
        return d, phi, theta

    def steps(self) -> tuple[float, float, float]:
        """Grid steps (Delta d, Delta phi, Delta theta)."""
        return (
            (self.d_max_m - self.d_min_m) / max(self.n_d - 1, 1),
            (self.phi_max_rad - self.phi_min_rad) / max(self.n_phi - 1, 1),
            2.0 * np.pi / self.n_theta,
        )


def tag_powers(geom: MapGeometry, d: FloatArray, phi: FloatArray, theta: FloatArray) -> FloatArray:
    """Modelled RSSI (eq. 4) of every tag for pivot polar ``(d, phi)`` and rotation ``theta``.

    Inputs broadcast together; the result has shape ``(M, *broadcast_shape)``. Antenna at the
    origin with its main beam along +x (the table's frame). A tag with its own pattern
    (``TagPattern``, axis in the object frame, so at ``theta`` plus it in the table's frame)
    has its loss towards the antenna subtracted.
    """
    d, phi, theta = np.broadcast_arrays(
        np.asarray(d, float), np.asarray(phi, float), np.asarray(theta, float)
    )
    px, py = d * np.cos(phi), d * np.sin(phi)
    c, s = np.cos(theta), np.sin(theta)
    out = np.empty((len(geom.tags_rel), *d.shape))
    for j, (rx, ry) in enumerate(geom.tags_rel):
        pattern = geom.tag_patterns[j] if geom.tag_patterns else None
        if rx == 0.0 and ry == 0.0:
            out[j] = geom.path_loss.mean_rss_dbm(d, phi)
            x, y = px, py
        else:
            x = px + c * rx - s * ry
            y = py + s * rx + c * ry
            out[j] = geom.path_loss.mean_rss_dbm(np.hypot(x, y), np.arctan2(y, x))
        if pattern is not None:  # the direction from the tag to the antenna, less theta
            out[j] -= pattern.loss_db(np.arctan2(-y, -x) - theta)
    return out


def squared_match_error(powers: FloatArray, reading: FloatArray) -> FloatArray:
    """``E(k)^2`` of eq. 14 for table columns ``powers`` (M, ...) against one reading (M,).

    The one arithmetic both searches use, so their scores agree bit for bit.
    """
    e2 = np.square(powers[0] - reading[0])
    for j in range(1, powers.shape[0]):
        e2 += np.square(powers[j] - reading[j])
    return e2


def _origins_of_pivots(frames: FloatArray, tag1_xy: Sequence[float]) -> FloatArray:
    """Object origin x, y and cos/sin of heading (4, N), antenna frame, from cell frames
    (4, N: pivot x, y, cos, sin) of objects whose first tag sits at ``tag1_xy``."""
    px, py, c, s = frames
    t1x, t1y = tag1_xy
    return np.stack([px - (c * t1x - s * t1y), py - (s * t1x + c * t1y), c, s])


def _with_heading(origins: FloatArray) -> FloatArray:
    """(5, N): origin x, y, heading, cos, sin from :func:`_origins_of_pivots`' (4, N)."""
    ox, oy, c, s = origins
    return np.stack([ox, oy, np.arctan2(s, c), c, s])


class PowerMap:
    """The lookup table of one geometry: M contiguous rows of modelled RSSI over all cells."""

    def __init__(self, geom: MapGeometry) -> None:
        self.geometry = geom
        self._axes = geom.axes()
        d, phi, theta = self._axes
        dd, pp = np.meshgrid(d, phi, indexing="ij")
        pw = tag_powers(geom, dd.reshape(-1, 1), pp.reshape(-1, 1), theta.reshape(1, -1))
        self.powers: FloatArray = np.ascontiguousarray(pw.reshape(pw.shape[0], -1))
        self._tree: cKDTree | None = None
        self._distinct: tuple[cKDTree, IntArray] | None = None
        self._frames: FloatArray | None = None
        self._origins: dict[tuple[float, float], FloatArray] = {}
        self._bounds: FloatArray | None = None
        self._axes_list = tuple(a.tolist() for a in self._axes)
        self.grid_var = _grid_var(geom)
        """The table's quantisation variance (:func:`_grid_var`)."""

    @property
    def block_bounds(self) -> FloatArray:
        """Per tag and ``(d, phi)`` (its run of ``n_theta`` cells): the least and largest
        modelled power, (M, 2, n_d n_phi); the compiled evidence skips the runs whose
        ranges lie farther than C from a reading."""
        if self._bounds is None:
            p = self.powers.reshape(self.powers.shape[0], -1, self.geometry.n_theta)
            self._bounds = np.ascontiguousarray(np.stack([p.min(axis=2), p.max(axis=2)], axis=1))
        return self._bounds

    def cell_param(self, k: int) -> tuple[float, float, float]:
        """(d, phi, theta) of one cell k (:meth:`cell_params` for one index, as floats)."""
        g = self.geometry
        i_d, rest = divmod(k, g.n_phi * g.n_theta)
        i_p, i_t = divmod(rest, g.n_theta)
        d, phi, theta = self._axes_list
        return d[i_d], phi[i_p], theta[i_t]

    @property
    def cell_frames(self) -> FloatArray:
        """Per cell (4, K): pivot x, y in the antenna frame, cos and sin of the rotation."""
        if self._frames is None:
            d, phi, theta = self.cell_params(np.arange(self.n_cells))
            self._frames = np.ascontiguousarray(
                np.stack([d * np.cos(phi), d * np.sin(phi), np.cos(theta), np.sin(theta)])
            )
        return self._frames

    def origin_frames(self, tag1_xy: tuple[float, float]) -> FloatArray:
        """Per cell (5, K), antenna frame: object origin x, y, heading and its cos, sin, for
        objects whose first tag (the pivot) sits at ``tag1_xy`` in the object frame.

        Computed once per pivot offset and shared by every matcher of this table.
        """
        key = (float(tag1_xy[0]), float(tag1_xy[1]))
        frames = self._origins.get(key)
        if frames is None:
            frames = np.ascontiguousarray(_with_heading(_origins_of_pivots(self.cell_frames, key)))
            self._origins[key] = frames
        return frames

    @property
    def n_cells(self) -> int:
        """Number of cells k."""
        return self.powers.shape[1]

    @property
    def tree(self) -> cKDTree:
        """The k-d tree over the M-dimensional power vectors, built on first use."""
        if self._tree is None:
            self._tree = cKDTree(self.powers.T, balanced_tree=False, compact_nodes=False)
        return self._tree

    @property
    def distinct_tree(self) -> tuple[cKDTree, IntArray]:
        """A k-d tree over the distinct power vectors (cells of equal vectors once) and, per
        distinct vector, its smallest cell; built on first use (:meth:`match_batch`). A map
        whose vectors are all distinct takes the cells' tree (:attr:`tree`), not a copy."""
        if self._distinct is None:
            cells = self.powers.T
            order = np.lexsort(
                cells.T[::-1]
            )  # stable: a run of equal rows starts at its smallest cell
            ranked = cells[order]
            starts = np.ones(len(ranked), dtype=bool)
            starts[1:] = np.any(ranked[1:] != ranked[:-1], axis=1)
            if starts.all():
                self._distinct = (self.tree, np.arange(len(cells), dtype=np.int64))
            else:
                tree = cKDTree(ranked[starts], balanced_tree=False, compact_nodes=False)
                self._distinct = (tree, order[starts].astype(np.int64))
        return self._distinct

    def cell_params(self, k: IntArray | int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(d, phi, theta) of cells k."""
        g = self.geometry
        i_d, i_p, i_t = np.unravel_index(np.asarray(k), (g.n_d, g.n_phi, g.n_theta))
        d, phi, theta = self._axes
        return d[i_d], phi[i_p], theta[i_t]

    def match_scan(self, reading: FloatArray, cells: IntArray | None = None) -> tuple[int, float]:
        """Best cell by the full comparator (eq. 14), or over ``cells`` only; returns (k, E)."""
        if cells is None:
            e2 = squared_match_error(self.powers, reading)
            k = int(np.argmin(e2))
            return k, math.sqrt(e2[k])
        e2 = squared_match_error(self.powers[:, cells], reading)
        i = int(np.argmin(e2))
        return int(cells[i]), math.sqrt(e2[i])

    def match_kdtree(self, reading: FloatArray) -> tuple[int, float]:
        """Same cell as :meth:`match_scan`, via an exact nearest-neighbour query."""
        reading = np.asarray(reading, dtype=float)
        if self.n_cells > 1:
            dist, idx = self.tree.query(reading, k=2)
            if dist[1] > dist[0] * (1.0 + _KD_BAND_REL) + _KD_BAND_ABS:  # no near-tie
                k = int(idx[0])
                e2 = squared_match_error(self.powers[:, k : k + 1], reading)
                return k, math.sqrt(e2[0])
        ks, es = self.match_batch(reading[None, :])
        return int(ks[0]), float(es[0])

    def match_batch(
        self, readings: FloatArray, method: SearchMethod = "kdtree"
    ) -> tuple[IntArray, FloatArray]:
        """Best cell and E for each row of ``readings`` (N, M)."""
        readings = np.atleast_2d(np.asarray(readings, dtype=float))
        n = readings.shape[0]
        if method == "scan":
            ks = np.empty(n, np.int64)
            es = np.empty(n)
            for i, r in enumerate(readings):
                ks[i], es[i] = self.match_scan(r)
            return ks, es
        if self.n_cells <= 2:
            return self._match_near(readings)
        # the two nearest distinct vectors first: without a second one in the band the
        # cell is the nearest vector's smallest (as _match_near finds: its cells' E are
        # equal); the rows with near-ties take the wider search over every cell
        tree, first = self.distinct_tree
        dist, idx = tree.query(readings, k=2)
        dist = dist.reshape(n, 2)
        tie = dist[:, 1] <= dist[:, 0] * (1.0 + _KD_BAND_REL) + _KD_BAND_ABS
        ks = first[idx.reshape(n, 2)[:, 0]]
        cand = self.powers[:, ks]  # (M, n)
        e2 = np.square(cand[0] - readings[:, 0])
        for j in range(1, cand.shape[0]):
            e2 += np.square(cand[j] - readings[:, j])
        es = np.sqrt(e2)
        if tie.any():
            ks[tie], es[tie] = self._match_near(readings[tie])
        return ks, es

    def _match_near(self, readings: FloatArray) -> tuple[IntArray, FloatArray]:
        """:meth:`match_batch` by the ``_KD_K`` nearest cells, re-scored, and every cell in
        the band where those are not enough."""
        n = readings.shape[0]
        kk = min(_KD_K, self.n_cells)
        dist, idx = self.tree.query(readings, k=kk)
        dist = dist.reshape(n, kk)
        idx = idx.reshape(n, kk).astype(np.int64)
        band = dist[:, :1] * (1.0 + _KD_BAND_REL) + _KD_BAND_ABS
        in_band = dist <= band
        # exact re-scoring with the scan's arithmetic, column by column
        cand = self.powers[:, idx]  # (M, n, kk)
        e2 = np.square(cand[0] - readings[:, 0:1])
        for j in range(1, cand.shape[0]):
            e2 += np.square(cand[j] - readings[:, j : j + 1])
        e2 = np.where(in_band, e2, np.inf)
        best = e2.min(axis=1, keepdims=True)
        ks = np.where(e2 == best, idx, np.iinfo(np.int64).max).min(axis=1)
        es = np.sqrt(best[:, 0])
        overflow = np.nonzero(in_band[:, -1] & (kk < self.n_cells))[0]
        for i in overflow.tolist():  # more near-ties than kk: take every cell in the band
            cells = np.asarray(self.tree.query_ball_point(readings[i], band[i, 0]), np.int64)
            ce2 = squared_match_error(self.powers[:, cells], readings[i])
            m = ce2.min()
            ks[i] = cells[ce2 == m].min()
            es[i] = math.sqrt(m)
        return ks, es

    def cells_within(
        self, reading: FloatArray, threshold: float, *, exact: bool = True
    ) -> IntArray:
        """Sorted cells with ``E <= threshold`` (exactly, by the scan's arithmetic); with
        ``exact=False`` the k-d tree's own answer, unsorted (cells at ``E`` within rounding
        of the threshold may differ)."""
        if not exact:
            found = self.tree.query_ball_point(reading, threshold, return_sorted=False)
            return np.fromiter(found, np.int64, len(found))
        r = threshold * (1.0 + _KD_BAND_REL) + _KD_BAND_ABS
        found = self.tree.query_ball_point(reading, r, return_sorted=False)
        cells = np.sort(np.fromiter(found, np.int64, len(found)))
        if cells.size == 0:
            return cells
        e2 = squared_match_error(self.powers[:, cells], reading)
        return cells[e2 <= threshold * threshold]


def _wrap(a: float) -> float:
    """:func:`wrap_angle` of one float (the same remainder, bit for bit)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _grid_var(g: MapGeometry) -> FloatArray:
    """A table's quantisation variance (steps^2 / 12; x and y from d and the arc of phi at
    ``d_max``)."""
    dd, dphi, dth = g.steps()
    return np.diag([(dd**2 + (g.d_max_m * dphi) ** 2) / 12.0] * 2 + [dth**2 / 12.0])


def _mode_split(
    m1: FloatArray,
    s1: FloatArray,
    m2: FloatArray,
    s2: FloatArray,
    share: float,
    g: MapGeometry,
    grid: FloatArray | None = None,
) -> ModeSplit:
    """The set's two largest parts (means, covariances) as a :class:`ModeSplit` on table
    ``g``: Ashman's D ``D^2 = 2 delta^T (S_1 + S_2 + 2 G)^-1 delta``, ``G`` its grid variance
    (``grid``, if given)."""
    delta = m2 - m1
    delta[2] = _wrap(float(m2[2]) - float(m1[2]))
    if grid is None:
        grid = _grid_var(g)
    d2 = 2.0 * float(delta @ np.linalg.solve(s1 + s2 + 2.0 * grid, delta))
    spread = max(top_std(s1 + grid), top_std(s2 + grid))
    return ModeSplit(share, math.sqrt(max(d2, 0.0)), spread)


Evidence = tuple[FloatArray, int, ModeSplit]
"""A validity set's covariance (world frame), size on the search table and modes."""


def _evidence_many(
    matchers: Sequence[MapMatcher], out: FloatArray, pm: PowerMap
) -> list[Evidence | None]:
    """:meth:`MapMatcher._evidence_of` of each matcher's row of one compiled call on the
    covariance table ``pm`` (None for a row that :meth:`MapMatcher._evidence_compiled`
    would not take as it is), with the 3x3 products and solves of all rows stacked: each
    matrix by the same BLAS and LAPACK calls as one row alone, so the same numbers bit for
    bit."""
    km = kernels_map_match
    res: list[Evidence | None] = [None] * len(matchers)
    rows = [i for i, m in enumerate(matchers) if m._evidence_rows_of(out[i])]
    if not rows:
        return res
    sel = out[rows]
    rot = np.array([matchers[i]._rot for i in rows])
    grid = np.array([matchers[i]._grid_var for i in rows])
    covs = rot @ sel[:, km.COV : km.COV + 9].reshape(-1, 3, 3) @ rot.transpose(0, 2, 1) + grid
    split = [j for j in range(len(rows)) if sel[j, km.N_PARTS] >= 2]
    modes = dict.fromkeys(range(len(rows)), ModeSplit(0.0, 0.0))
    if split:
        two = sel[split]
        m1, s1 = two[:, km.MEAN_1 : km.MEAN_1 + 3], two[:, km.COV_1 : km.COV_1 + 9]
        m2, s2 = two[:, km.MEAN_2 : km.MEAN_2 + 3], two[:, km.COV_2 : km.COV_2 + 9]
        s1, s2 = s1.reshape(-1, 3, 3), s2.reshape(-1, 3, 3)
        delta = m2 - m1
        for t, (a, b) in enumerate(zip(m1[:, 2].tolist(), m2[:, 2].tolist(), strict=True)):
            delta[t, 2] = _wrap(b - a)
        g = pm.grid_var
        x = np.linalg.solve(s1 + s2 + 2.0 * g, delta[..., None])[..., 0]
        shares = (two[:, km.SIZE_2] / two[:, km.N_CELLS]).tolist()
        for t, j in enumerate(split):  # t: the row among those of two parts
            d2 = 2.0 * float(delta[t] @ x[t])
            spread = max(top_std(s1[t] + g), top_std(s2[t] + g))
            modes[j] = ModeSplit(shares[t], math.sqrt(max(d2, 0.0)), spread)
    n_all = [m._map.n_cells for m in matchers]
    for j, (i, size) in enumerate(zip(rows, sel[:, km.N_CELLS].tolist(), strict=True)):
        res[i] = (covs[j], round(int(size) * n_all[i] / pm.n_cells), modes[j])
    return res


def _warm(kern: Any) -> None:
    """Call the validity-set kernels once with :meth:`MapMatcher._evidence_compiled`'s and
    :meth:`MapMatcher.prepare_evidence`'s argument types (C-contiguous float64 tables and
    block bounds, an int64 cell list, ints), on a 2-cell table of 2 tags."""
    powers, reading, bounds = np.zeros((2, 2)), np.zeros(2), np.zeros((2, 2, 2))
    frames = np.array([[0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [0.0, 0.0]])
    kern.set_evidence(powers, reading, 1.0, frames, 2, 1, 1, bounds)
    kern.set_evidence_many(powers, np.zeros((1, 2)), np.ones(1), frames, 2, 1, 1, bounds)
    kern.set_evidence_cells(np.arange(2, dtype=np.int64), frames, 2, 2, 1, 1)


@functools.cache
def _compiled_evidence() -> Any:
    """The compiled validity-set kernel, compiled (or loaded from numba's disk cache) and
    called once per process when the first matcher is made (at site load), not in its first
    estimate: a compile on a worker takes seconds (tens on a loaded host) while the rounds
    queued behind it age and are shed."""
    kern = kernels_map_match.compiled()
    _warm(kern)
    return kern


class PowerMapCache:
    """A bounded LRU of power maps keyed on :class:`MapGeometry`, owned by the caller."""

    def __init__(self, max_entries: int = 4) -> None:
        if max_entries < 1:
            raise ValueError("max_entries must be >= 1")
        self.max_entries = max_entries
        self._maps: OrderedDict[MapGeometry, PowerMap] = OrderedDict()
        self.builds = 0

    def get(self, geom: MapGeometry) -> PowerMap:
        """The map for ``geom``, built on a miss (evicting the least recently used)."""
        pm = self._maps.get(geom)
        if pm is not None:
            self._maps.move_to_end(geom)
            return pm
        pm = PowerMap(geom)
        self.builds += 1
        self._maps[geom] = pm
        while len(self._maps) > self.max_entries:
            self._maps.popitem(last=False)
        return pm

    def __len__(self) -> int:
        return len(self._maps)


def refine_cell(
    geom: MapGeometry,
    reading: FloatArray,
    start: tuple[float, float, float],
    max_iter: int = 12,
) -> tuple[tuple[float, float, float], float]:
    """Continuous least squares of eq. 14 over (d, phi, theta) from a cell (``refine``).

    Levenberg-Marquardt in grid-step units with central-difference Jacobians, ``d`` and ``phi``
    clipped to the map's bounds; never returns a worse fit than ``start``. Returns the
    parameters and their E.
    """
    scale = np.array(geom.steps())
    lo = np.array([geom.d_min_m, geom.phi_min_rad, -np.inf])
    hi = np.array([geom.d_max_m, geom.phi_max_rad, np.inf])
    x = np.array(start, dtype=float)
    h = 0.25 * scale
    offsets = np.vstack([np.zeros(3), np.diag(h), -np.diag(h)])  # (7, 3)

    def evaluate(p: FloatArray) -> tuple[FloatArray, FloatArray]:
        pts = np.clip(p + offsets, lo, hi)  # (7, 3): p, p + h_i, p - h_i
        res = tag_powers(geom, pts[:, 0], pts[:, 1], pts[:, 2]) - reading[:, None]
        span = np.diag(pts[1:4] - pts[4:7]) / scale  # actual central-difference widths
        return res, (res[:, 1:4] - res[:, 4:7]) / span

    lam = 1e-2
    res, jac = evaluate(x)
    cost = float(res[:, 0] @ res[:, 0])
    for _ in range(max_iter):
        jtj = jac.T @ jac
        g = jac.T @ res[:, 0]
        step = -np.linalg.solve(jtj + lam * (np.diag(np.diag(jtj)) + np.eye(3) * 1e-3), g)
        x_new = np.clip(x + step * scale, lo, hi)
        res_new, jac_new = evaluate(x_new)
        cost_new = float(res_new[:, 0] @ res_new[:, 0])
        if cost_new < cost:
            moved = np.max(np.abs((x_new - x) / scale))
            x, res, jac, cost = x_new, res_new, jac_new, cost_new
            lam = max(lam / 3.0, 1e-6)
            if moved < 1e-3:
                break
        else:
            lam *= 4.0
            if lam > 1e6:
                break
    return (float(x[0]), float(x[1]), float(x[2])), math.sqrt(cost)


class MapMatcher:
    """Saab & Msheik's power-map matcher as a state object (see the module docstring).

    ``update_observation`` takes one RSSI per tag (config order; ``None``/missing/NaN = not
    read this round); the object is static between calls (no motion input).
    """

    def __init__(
        self, config: MapMatchConfig, seed: int = 0, cache: PowerMapCache | None = None
    ) -> None:
        self.config = config
        self.seed = seed
        self._cache = cache if cache is not None else PowerMapCache(max_entries=1)
        self._map = self._cache.get(config.geometry())
        self._post_map = (
            self._cache.get(config.geometry(config.posterior_q_levels))
            if config.point == "posterior"
            else None
        )
        cov_geom = config.geometry(config.cov_q_levels) if config.cov_q_levels else None
        self._cov_map = (  # the coarser table, if it is coarser than the search table
            self._cache.get(cov_geom)
            if cov_geom is not None
            and cov_geom.n_d * cov_geom.n_phi * cov_geom.n_theta < self._map.n_cells
            else self._map
        )
        m = config.n_tags
        self._window = np.full((config.averaging_window, m), np.nan)
        self._ptr = 0
        self._epc_index = {e: i for i, e in enumerate(config.tag_epcs or ())}
        self._n_tags = m
        self._c = config.threshold_db
        # per-object constants (config properties recomputed per call otherwise)
        self._collinear = config.collinear
        self._converged_xy_std = config.converged_xy_std
        b = config.antenna_boresight_rad  # antenna to world frame: x, y rotate by b
        self._rot = np.array(
            [[math.cos(b), -math.sin(b), 0.0], [math.sin(b), math.cos(b), 0.0], [0, 0, 1.0]]
        )
        self._grid_var = _grid_var(self._map.geometry)
        xy2, th2 = config.model_xy_error_m**2, config.model_theta_error_rad**2
        self._model_var = np.diag([xy2, xy2, th2])
        self._kern = _compiled_evidence() if config.compiled else None
        # match state
        self._n_rounds = 0
        self._n_valid = 0
        self._n_invalid = 0
        self._n_incomplete = 0
        self._consecutive_invalid = 0
        self._last_cell = -1
        self._last_valid_cell = -1
        self._last_error = math.inf
        self._last_valid = False
        self._last_reading = np.full(m, np.nan)
        self._valid_reading = np.full(m, np.nan)
        self._pose = np.full(3, np.nan)  # latest (refined) valid pose, world frame
        self._best_pose = np.full(3, np.nan)  # latest best match, valid or not
        self._filtered = np.full(3, np.nan)
        self._n_filtered = 0
        # P3: per tag, the sum of exp(j (phi_j - phi_1)) and the rounds it holds
        self._phasor = np.zeros(m, dtype=complex)
        self._n_phase = np.zeros(m, dtype=np.int64)
        self._start_cell = -1
        self._t: float | None = None
        self._confined: IntArray | None = None
        # (valid rounds at computation, set covariance, cells within C, its modes, reading)
        self._cov_memo: tuple[int, FloatArray, int, ModeSplit, FloatArray] | None = None
        self._memo_checked: object = None  # the memo found current in round _checked_at
        self._checked_at = -1
        self._stale_at = -1  # the round whose check found the memo due
        # (round, kernel result, the evidence prepare_evidence derived from it, or None)
        self._pending: tuple[int, FloatArray, Evidence | None] | None = None
        # what estimate() and status derive from one memo (layouts without a mirror pose)
        self._derived: tuple[object, FloatArray, Status] | None = None

    @property
    def power_map(self) -> PowerMap:
        """The (shared, read-only) lookup table this matcher searches."""
        return self._map

    # ------------------------------------------------------------------ geometry helpers
    def pose_of(self, d: float, phi: float, theta: float) -> FloatArray:
        """World pose (x, y, heading) of the object origin for pivot polar (d, phi), rotation."""
        cfg = self.config
        b = cfg.antenna_boresight_rad
        t1x, t1y = cfg.tags_xy[0]
        heading = theta + b
        px = cfg.antenna_xy[0] + d * math.cos(phi + b)
        py = cfg.antenna_xy[1] + d * math.sin(phi + b)
        c, s = math.cos(heading), math.sin(heading)
        return np.array([px - (c * t1x - s * t1y), py - (s * t1x + c * t1y), _wrap(heading)])

    def _origins_antenna_frame(self, cells: IntArray, pm: PowerMap | None = None) -> FloatArray:
        """Object origin x, y and cos/sin of heading (4, N), antenna frame, for cells."""
        return _origins_of_pivots((pm or self._map).cell_frames[:, cells], self.config.tags_xy[0])

    def _to_world(self, ox: FloatArray, oy: FloatArray, heading: FloatArray) -> FloatArray:
        cfg = self.config
        b = cfg.antenna_boresight_rad
        cb, sb = math.cos(b), math.sin(b)
        x = cfg.antenna_xy[0] + cb * ox - sb * oy
        y = cfg.antenna_xy[1] + sb * ox + cb * oy
        return np.column_stack([x, y, wrap_angle(heading + b)])

    def poses_of_cells(self, cells: IntArray, pm: PowerMap | None = None) -> FloatArray:
        """World poses (N, 3) of table cells (of ``pm``, default the search table)."""
        ox, oy, c, s = self._origins_antenna_frame(np.asarray(cells), pm)
        return self._to_world(ox, oy, np.arctan2(s, c))

    def tag_positions(self, pose: Sequence[float] | FloatArray) -> FloatArray:
        """World positions (M, 2) of the tags for an object pose (x, y, heading)."""
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        t = np.asarray(self.config.tags_xy, dtype=float)
        return np.column_stack([x + c * t[:, 0] - s * t[:, 1], y + s * t[:, 0] + c * t[:, 1]])

    def polar_of_tags(self, pose: Sequence[float]) -> tuple[FloatArray, FloatArray]:
        """Distance and off-boresight angle of each tag from the antenna for a pose."""
        cfg = self.config
        return polar_from_antenna(
            self.tag_positions(pose), cfg.antenna_xy, cfg.antenna_boresight_rad
        )

    # ------------------------------------------------------------------ observation
    def _reading_vector(
        self, rssi_dbm: Mapping[Any, float | None] | Sequence[float | None]
    ) -> FloatArray:
        m = self._n_tags
        if isinstance(rssi_dbm, Mapping):
            vec = np.full(m, np.nan)
            for key, val in rssi_dbm.items():
                i = self._epc_index[key] if isinstance(key, str) else int(key)
                if not 0 <= i < m:
                    raise ValueError(f"tag index {i} out of range 0..{m - 1}")
                vec[i] = np.nan if val is None else float(val)
        else:
            if len(rssi_dbm) != m:
                raise ValueError(f"expected {m} RSSI values, got {len(rssi_dbm)}")
            vec = np.array([math.nan if v is None else float(v) for v in rssi_dbm], dtype=float)
        return vec

    def _search(self, reading: FloatArray) -> tuple[int, float]:
        cfg = self.config
        if cfg.confine_search and self._start_cell >= 0:
            if self._confined is None:
                p1 = self._map.powers[0]
                self._confined = np.nonzero(np.abs(p1 - p1[self._start_cell]) <= self._c)[0]
            k, e = self._map.match_scan(reading, self._confined)
            if e <= self._c:
                return k, e
        if cfg.search == "scan":
            return self._map.match_scan(reading)
        return self._map.match_kdtree(reading)

    def update_observation(
        self,
        rssi_dbm: Mapping[int, float | None] | Mapping[str, float | None] | Sequence[float | None],
        t: float | None = None,
        *,
        phase_rad: Sequence[float | None] | None = None,
    ) -> None:
        """One round of RSSI readings (dBm), one per tag; matches and maybe updates the pose.

        ``phase_rad`` (one per tag, config order; None/NaN where unread) is used only with
        ``phase="tags"`` (P3)."""
        if phase_rad is not None and self.config.phase != "off":
            self.add_phases(phase_rad)
        reading = self._take_reading(rssi_dbm, t)
        if reading is not None:
            self._apply_match(reading, *self._search(reading))

    @staticmethod
    def update_many(
        matchers: Sequence[MapMatcher],
        readings: Sequence[Sequence[float | None]],
        t: Sequence[float | None],
    ) -> None:
        """``m.update_observation(r, t)`` for each matcher, with one batched k-d search per
        shared table (the same cells and E as one search each, bit for bit)."""
        batches: dict[int, tuple[PowerMap, list[tuple[MapMatcher, FloatArray]]]] = {}
        for m, rssi, ti in zip(matchers, readings, t, strict=True):
            reading = m._take_reading(rssi, ti)
            if reading is None:
                continue
            if m.config.search == "kdtree" and not (m.config.confine_search and m._start_cell >= 0):
                batches.setdefault(id(m._map), (m._map, []))[1].append((m, reading))
            else:
                m._apply_match(reading, *m._search(reading))
        for pm, items in batches.values():
            ks, es = pm.match_batch(np.array([r for _, r in items]))
            for (m, reading), k, e in zip(items, ks.tolist(), es.tolist(), strict=True):
                m._apply_match(reading, k, e)

    def add_phases(self, phase_rad: Sequence[float | None]) -> None:
        """Accumulate one round's phase differences to tag 1 (P3); a round without tag 1's
        phase adds nothing."""
        phi = np.array([np.nan if v is None else float(v) for v in phase_rad], dtype=float)
        if phi.size != self.config.n_tags:
            raise ValueError(f"expected {self.config.n_tags} phases, got {phi.size}")
        ok = np.isfinite(phi) & np.isfinite(phi[0])
        ok[0] = False
        self._phasor[ok] += np.exp(1j * (phi[ok] - phi[0]))
        self._n_phase[ok] += 1

    def phase_log_weights(self, cells: IntArray, pm: PowerMap) -> FloatArray:
        """``sum_j kappa_j cos(psi_j - mu_jk)`` of P3 for table cells (zeros without phase)."""
        cfg = self.config
        out = np.zeros(cells.size)
        tags = np.nonzero(self._n_phase > 0)[0]
        if tags.size == 0:
            return out
        g = pm.geometry
        k4 = 4.0 * math.pi * cfg.phase_frequency_hz / rf.SPEED_OF_LIGHT_M_S
        dd, dphi, dth = g.steps()
        reach = max(math.hypot(x, y) for x, y in g.tags_rel)
        cell_var = k4**2 * (reach**2 * (dth**2 + dphi**2) + dd**2) / 12.0
        px, py, c, s = pm.cell_frames[:, cells]
        d1 = np.hypot(px, py)
        for j in tags.tolist():
            rx, ry = g.tags_rel[j]
            dj = np.hypot(px + c * rx - s * ry, py + s * rx + c * ry)
            kappa = 1.0 / (2.0 * cfg.phase_noise_std_rad**2 / self._n_phase[j] + cell_var)
            out += kappa * np.cos(float(np.angle(self._phasor[j])) - k4 * (dj - d1))
        return out

    def _take_reading(
        self,
        rssi_dbm: Mapping[int, float | None] | Mapping[str, float | None] | Sequence[float | None],
        t: float | None,
    ) -> FloatArray | None:
        """Record a round (and the Remark 1 average); the reading to match, or None when a
        tag is missing from it."""
        cfg = self.config
        if cfg.averaging_window == 1 and not isinstance(rssi_dbm, Mapping):
            # one round, a list: the NaN test on floats, not on the array
            if len(rssi_dbm) != self._n_tags:
                raise ValueError(f"expected {self._n_tags} RSSI values, got {len(rssi_dbm)}")
            vals = [math.nan if v is None else float(v) for v in rssi_dbm]
            vec = np.array(vals)
            self._window[0] = vec
            self._n_rounds += 1
            self._t = t
            self._last_reading = vec
            if any(v != v for v in vals):
                self._n_incomplete += 1
                self._register_invalid()
                return None
            return vec
        vec = self._reading_vector(rssi_dbm)
        self._window[self._ptr] = vec
        self._ptr = (self._ptr + 1) % cfg.averaging_window
        self._n_rounds += 1
        self._t = t
        if cfg.averaging_window > 1:
            counts = np.sum(~np.isnan(self._window), axis=0)
            if np.any(counts == 0):
                reading = np.full_like(vec, np.nan)
            else:
                reading = np.nansum(self._window, axis=0) / counts
        else:
            reading = vec
        self._last_reading = reading
        if np.isnan(reading).any():
            self._n_incomplete += 1
            self._register_invalid()
            return None
        return reading

    def _apply_match(self, reading: FloatArray, k: int, e: float) -> None:
        """The state after matching ``reading`` to cell ``k`` with error ``e`` (eq. 14)."""
        cfg = self.config
        self._last_cell, self._last_error = k, e
        d, phi, theta = self._map.cell_param(int(k))
        self._best_pose = self.pose_of(d, phi, theta)
        if e > self._c:
            self._last_valid = False
            self._n_invalid += 1
            self._register_invalid()
            return
        if self._consecutive_invalid >= cfg.lost_after_invalid:
            self._cov_memo = None  # found again (maybe moved): a fresh covariance now
        self._last_valid = True
        self._n_valid += 1
        self._consecutive_invalid = 0
        self._valid_reading = reading.copy()
        self._last_valid_cell = k
        if self._start_cell < 0:
            self._start_cell = k
        if cfg.refine:
            (d, phi, theta), _ = refine_cell(
                self._map.geometry, reading, (d, phi, theta), cfg.refine_max_iter
            )
            self._pose = self.pose_of(d, phi, theta)
        else:
            self._pose = self._best_pose.copy()
        if cfg.point == "posterior":
            self._pose = self._posterior_mean(reading)
        if cfg.temporal:
            self._n_filtered += 1
            alpha = max(1.0 / self._n_filtered, cfg.temporal_alpha_min)
            if self._n_filtered == 1:
                self._filtered = self._pose.copy()
            else:
                f = self._filtered
                f[:2] += alpha * (self._pose[:2] - f[:2])
                f[2] = float(wrap_angle(f[2] + alpha * float(angle_diff(self._pose[2], f[2]))))

    def _register_invalid(self) -> None:
        self._last_valid = False
        self._consecutive_invalid += 1
        if self._consecutive_invalid >= self.config.lost_after_invalid:
            self._n_filtered = 0  # the object may have moved: restart the temporal average
            self._phasor[:] = 0.0  # and the phase average (P3)
            self._n_phase[:] = 0

    # ------------------------------------------------------------------ outputs
    @property
    def status(self) -> Status:
        """What the validity set of the latest valid reading says (the set of cells within C,
        as memoised for the covariance, see :meth:`_valid_set_cov`).

        Initialising before the first valid match, or while the set's largest positional
        std or its heading std is above ``converged_xy_std`` / ``converged_theta_std_rad``
        (the reading does not pin the pose down); lost after ``lost_after_invalid`` rounds
        in a row without a valid match (no cell explains the reads); ambiguous when a second
        connected set of cells within C holds ``ambiguous_min_weight`` of the set and lies
        ``ambiguous_min_separation`` (Ashman's D) from the main one, both parts spread less
        than ``converged_xy_std`` (converged, but to more than one place), or when the set
        is tight and the layout is collinear with the pose's mirror that far from the pose
        (:meth:`mirror_pose`); converged otherwise.
        """
        cfg = self.config
        if self._n_valid == 0:
            return Status.INITIALISING
        if self._consecutive_invalid >= cfg.lost_after_invalid:
            return Status.LOST
        cov, _, modes = self._set_evidence()
        derived = self._derived_of_memo()
        if derived is not None:
            return derived[2]
        return self._status_of(cov, modes)

    def _status_of(self, cov: FloatArray, modes: ModeSplit) -> Status:
        """The status of a valid, not lost matcher from its set's covariance and modes."""
        cfg = self.config
        if modes.ambiguous(
            cfg.ambiguous_min_weight, cfg.ambiguous_min_separation, self._converged_xy_std
        ):
            return Status.AMBIGUOUS
        tight = top_std(cov) < self._converged_xy_std
        if not tight or math.sqrt(cov[2, 2]) >= cfg.converged_theta_std_rad:
            return Status.INITIALISING
        if self._mirror_separation(cov) >= cfg.ambiguous_min_separation:
            return Status.AMBIGUOUS  # converged but for the heading the layout leaves open
        return Status.CONVERGED

    def mirror_pose(self, pose: Sequence[float] | FloatArray) -> FloatArray | None:
        """For a (nearly) collinear layout, the pose whose tags are the mirror image of
        ``pose``'s about the ray from the antenna through their centroid (every tag keeps
        its distance to the antenna, and nearly its angle off boresight), fitted as a rigid
        pose of the layout; None for a layout that determines its heading."""
        if not self._collinear:
            return None
        tags = self.tag_positions(pose)
        a = np.asarray(self.config.antenna_xy, dtype=float)
        ray = tags.mean(axis=0) - a
        norm = math.hypot(ray[0], ray[1])
        e = ray / norm if norm > 0.0 else np.array([1.0, 0.0])
        mirrored = a + (tags - a) @ (2.0 * np.outer(e, e) - np.eye(2))
        # rigid fit of the object-frame layout onto the mirrored tags (2-D Procrustes)
        local = np.asarray(self.config.tags_xy, dtype=float)
        lc, mc = local.mean(axis=0), mirrored.mean(axis=0)
        p, q = local - lc, mirrored - mc
        heading = math.atan2(
            float(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0])),
            float(np.sum(p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1])),
        )
        c, sn = math.cos(heading), math.sin(heading)
        origin = mc - np.array([c * lc[0] - sn * lc[1], sn * lc[0] + c * lc[1]])
        return np.array([origin[0], origin[1], float(wrap_angle(heading))])

    def _mirror_offset(self) -> FloatArray | None:
        """Mirror pose minus the current pose (x, y, wrapped heading), or None."""
        pose = self.current_pose()
        mirror = None if pose is None else self.mirror_pose(pose)
        if pose is None or mirror is None:
            return None
        delta = mirror - pose
        delta[2] = float(angle_diff(mirror[2], pose[2]))
        return delta

    def _mirror_separation(self, cov: FloatArray) -> float:
        """Ashman's D between the pose and its mirror, each spread like the set (0 without a
        mirror): ``D^2 = 2 delta^T (2 cov)^-1 delta``."""
        delta = self._mirror_offset()
        if delta is None:
            return 0.0
        return math.sqrt(max(float(delta @ np.linalg.solve(cov, delta)), 0.0))

    @property
    def last_valid(self) -> bool:
        """Whether the latest round matched a cell within C (eq. 19)."""
        return self._last_valid

    def current_pose(self) -> FloatArray | None:
        """The pose estimate (x, y, heading) without covariance; None before any match."""
        pose = self._pose_ref()
        return None if pose is None else pose.copy()

    def _pose_ref(self) -> FloatArray | None:
        """:meth:`current_pose` without the copy (the matcher's own array)."""
        if self._n_valid == 0:
            return None if math.isnan(self._best_pose[0]) else self._best_pose
        if self.config.temporal and self._n_filtered > 0:
            return self._filtered
        return self._pose

    def has_pose(self) -> bool:
        """Whether :meth:`current_pose` is not None (there was a match)."""
        return self._n_valid > 0 or not math.isnan(self._best_pose[0])

    def likelihood_sigma_db(self) -> float:
        """Per-tag reading std assumed by the posterior: shadowing (averaged) plus PQE."""
        cfg = self.config
        return math.sqrt(cfg.sigma_db**2 / cfg.averaging_window + cfg.delta_p_db**2 / 12.0)

    def _posterior_mean(self, reading: FloatArray) -> FloatArray:
        """``point="posterior"``: likelihood-weighted mean pose over the cells with E <= C.

        Averaged over a coarser map (``posterior_q_levels``, for speed) with weights
        ``exp(-E^2 / 2 s^2)``, ``s`` from :meth:`likelihood_sigma_db`: the mean minimises the
        expected squared error where the validity set is broad (ambiguous bearings) instead
        of picking its best cell. Falls back to the best cell if no coarse cell is valid.
        """
        pm = self._post_map
        assert pm is not None
        cells = pm.cells_within(reading, self._c)
        if cells.size == 0:
            return self._pose
        e2 = squared_match_error(pm.powers[:, cells], reading)
        s = max(self.likelihood_sigma_db(), 1e-6)
        if self.config.phase == "off":
            w = np.exp(-(e2 - e2.min()) / (2.0 * s * s))
        else:
            log_w = self.phase_log_weights(cells, pm) - e2 / (2.0 * s * s)
            w = np.exp(log_w - log_w.max())
        ox, oy, c, sn = self._origins_antenna_frame(cells, pm)
        wsum = float(np.sum(w))
        # elementwise sums, not BLAS dot products (threaded BLAS stalls on a busy machine)
        heading = math.atan2(float(np.sum(w * sn)), float(np.sum(w * c)))
        pose = self._to_world(
            np.array([np.sum(w * ox) / wsum]),
            np.array([np.sum(w * oy) / wsum]),
            np.array([heading]),
        )
        return pose[0]

    def _valid_set_cov(self) -> tuple[FloatArray, int]:
        """Covariance of the poses of the cells with E <= C for the last valid reading and
        the number of search-table cells within C (see :meth:`_set_evidence`)."""
        cov, n, _ = self._set_evidence()
        return cov, n

    def _set_evidence(self) -> tuple[FloatArray, int, ModeSplit]:
        """The validity set of the last valid reading: its covariance, size and modes.

        Evaluated on the coarser table of ``cov_q_levels`` (the set's spread, not its
        resolution, is what it measures; the search table is used when fewer than
        ``_COV_MIN_CELLS`` coarse cells qualify), plus the search table's quantisation
        variance, and recomputed every ``cov_refresh_valid`` valid rounds (the first time
        sooner by ``seed mod cov_refresh_valid`` with ``cov_refresh_stagger``), or sooner
        when the latest valid cell is not within C of the reading the set was computed for
        (the set no longer describes the published match: the pose jumped out of it). The
        size is the number of search-table cells within C (estimated from the coarse count);
        the modes are the set's connected parts on that table (:meth:`_set_modes`).
        """
        memo = self._cov_memo
        if self._memo_current():
            assert memo is not None
            return memo[1], memo[2], memo[3]
        if memo is not None and memo[4].tolist() == self._valid_reading.tolist():
            cov, n, modes = memo[1], memo[2], memo[3]  # the same reading: the same set
        else:
            found = self._evidence_compiled() if self._kern is not None else None
            cov, n, modes = found if found is not None else self._evidence_reference()
        done_at = self._n_valid
        if memo is None and self.config.cov_refresh_stagger:  # the first: next one sooner
            done_at -= self.seed % self.config.cov_refresh_valid
        self._cov_memo = (done_at, cov, n, modes, self._valid_reading.copy())
        self._memo_checked, self._checked_at = self._cov_memo, self._n_rounds
        return cov, n, modes

    def _memo_current(self) -> bool:
        """Whether the memoised set still stands for this round (see :meth:`_set_evidence`);
        the answer is kept for the round (status and estimate ask it again)."""
        memo = self._cov_memo
        if memo is None:
            return False
        if memo is self._memo_checked and self._checked_at == self._n_rounds:
            return True  # checked (or computed) this round already (status, estimate)
        if self._stale_at == self._n_rounds:
            return False
        if self._n_valid - memo[0] < self.config.cov_refresh_valid and self._cell_within_c(
            self._last_valid_cell, memo[4]
        ):
            self._memo_checked, self._checked_at = memo, self._n_rounds
            return True
        self._stale_at = self._n_rounds
        return False

    def _kernel_due(self) -> PowerMap | None:
        """The coarse table whose compiled pass :meth:`_set_evidence` would run for this
        round (None if it would not: no valid match, a memo that stands or the same reading,
        no compiled kernel or no coarser table)."""
        pm = self._cov_map
        if self._kern is None or self._n_valid == 0 or pm is self._map:
            return None
        if pm.n_cells > _ORIGIN_CACHE_MAX_CELLS or self._memo_current():
            return None
        memo = self._cov_memo
        if memo is not None and memo[4].tolist() == self._valid_reading.tolist():
            return None  # (np.array_equal: a valid reading holds no NaN)
        return pm

    @staticmethod
    def prepare_evidence(matchers: Sequence[MapMatcher]) -> None:
        """Run the compiled coarse-table pass of every matcher whose next estimate needs one,
        one call per shared table (:func:`kernels_map_match.set_evidence_many`, without the
        GIL); each result is used by that matcher's :meth:`estimate` in this round (the
        same result as its own call)."""
        due: dict[int, tuple[PowerMap, list[MapMatcher]]] = {}
        for m in matchers:
            pm = m._kernel_due()
            if pm is not None:
                due.setdefault(id(pm), (pm, []))[1].append(m)
        for pm, ms in due.values():
            g = pm.geometry
            kern = ms[0]._kern
            assert kern is not None
            readings = np.array([m._valid_reading for m in ms])
            c2 = np.array([m._c * m._c for m in ms])
            frames = [pm.origin_frames(m.config.tags_xy[0]) for m in ms]
            if any(f is not frames[0] for f in frames):  # pivots differ: one call each
                for m in ms:
                    m._pending = None
                continue
            out = kern.set_evidence_many(
                pm.powers, readings, c2, frames[0], g.n_d, g.n_phi, g.n_theta, pm.block_bounds
            )
            evidence = _evidence_many(ms, out, pm)
            for m, row, ev in zip(ms, out, evidence, strict=True):
                m._pending = (m._n_rounds, row, ev)

    def _derived_of_memo(self) -> tuple[object, FloatArray, Status] | None:
        """The published covariance and status derived from the current memo, kept while it
        stands (for a layout without a mirror pose and without the temporal average, they
        depend on nothing else); None where they are computed each time."""
        cfg = self.config
        if self._collinear or cfg.temporal:
            return None
        memo = self._cov_memo
        if self._derived is not None and self._derived[0] is memo:
            return self._derived
        assert memo is not None
        cov = memo[1]
        if cfg.cov_of == "estimate":
            if cfg.point != "posterior":
                cov = 2.0 * cov
            cov = cov + self._model_var
        self._derived = (memo, cov, self._status_of(memo[1], memo[3]))
        return self._derived

    def _evidence_reference(self) -> tuple[FloatArray, int, ModeSplit]:
        """The validity set's covariance, size and modes by k-d search, labelling and NumPy
        moments (see :meth:`_set_evidence`)."""
        pm = self._cov_map
        cells = pm.cells_within(self._valid_reading, self._c, exact=False)
        if pm is not self._map and cells.size < _COV_MIN_CELLS:
            pm = self._map
            cells = pm.cells_within(self._valid_reading, self._c, exact=False)
        cells.sort()  # the moments' sums in cell order, not the k-d tree's
        n = round(cells.size * self._map.n_cells / pm.n_cells)
        modes = self._set_modes(cells, pm)
        grid_var = self._grid_var
        if cells.size > self.config.cov_max_cells:
            cells = cells[:: math.ceil(cells.size / self.config.cov_max_cells)]
        if cells.size >= 2:
            rot = self._rot
            cov = rot @ self._set_cov_antenna_frame(cells, pm) @ rot.T + grid_var
        else:
            cov = grid_var
        return cov, n, modes

    def _evidence_compiled(self) -> tuple[FloatArray, int, ModeSplit] | None:
        """:meth:`_evidence_reference` compiled (:mod:`rfidloc.core.kernels_map_match`): one
        pass over the covariance table, or the kernel on the search table's set (k-d search)
        when fewer than ``_COV_MIN_CELLS`` coarse cells qualify; None where the reference
        must run: no coarser table, or a set above ``cov_max_cells`` (thinned in order)."""
        pm = self._cov_map
        if pm is self._map or pm.n_cells > _ORIGIN_CACHE_MAX_CELLS:
            return None
        assert self._kern is not None
        g = pm.geometry
        pending, self._pending = self._pending, None
        if pending is not None and pending[0] == self._n_rounds:
            if pending[2] is not None:  # prepare_evidence's, for this round's reading
                return pending[2]
            out = pending[1]
        else:
            out = self._kern.set_evidence(
                pm.powers,
                self._valid_reading,
                self._c * self._c,
                pm.origin_frames(self.config.tags_xy[0]),
                g.n_d,
                g.n_phi,
                g.n_theta,
                pm.block_bounds,
            )
        size = int(out[kernels_map_match.N_CELLS])
        if size < _COV_MIN_CELLS:  # the search table's set, as the reference falls back to
            pm = self._map
            g = pm.geometry
            cells = pm.cells_within(self._valid_reading, self._c, exact=False)
            cells.sort()
            size = cells.size
            if size <= self.config.cov_max_cells:
                if pm.n_cells > _ORIGIN_CACHE_MAX_CELLS:
                    sel = _with_heading(self._origins_antenna_frame(cells, pm))
                else:
                    sel = pm.origin_frames(self.config.tags_xy[0])[:, cells]
                out = self._kern.set_evidence_cells(
                    cells, np.ascontiguousarray(sel), pm.n_cells, g.n_d, g.n_phi, g.n_theta
                )
        if size > self.config.cov_max_cells:
            return None
        return self._evidence_of(out, pm)

    def _evidence_of(self, out: FloatArray, pm: PowerMap) -> tuple[FloatArray, int, ModeSplit]:
        """Covariance (world frame, plus the search table's grid variance), size on the
        search table and modes from a kernel's result on table ``pm``."""
        km = kernels_map_match
        size = int(out[km.N_CELLS])
        n = round(size * self._map.n_cells / pm.n_cells)
        if size < 2:
            return self._grid_var.copy(), n, ModeSplit(0.0, 0.0)
        set_cov = out[km.COV : km.COV + 9].reshape(3, 3)
        cov = self._rot @ set_cov @ self._rot.T + self._grid_var
        if out[km.N_PARTS] < 2:
            return cov, n, ModeSplit(0.0, 0.0)
        m1, s1 = out[km.MEAN_1 : km.MEAN_1 + 3], out[km.COV_1 : km.COV_1 + 9].reshape(3, 3)
        m2, s2 = out[km.MEAN_2 : km.MEAN_2 + 3], out[km.COV_2 : km.COV_2 + 9].reshape(3, 3)
        share = float(out[km.SIZE_2]) / size
        return cov, n, _mode_split(m1, s1, m2, s2, share, pm.geometry, pm.grid_var)

    def _evidence_rows_of(self, out: FloatArray) -> bool:
        """Whether :meth:`_evidence_compiled` takes the covariance table's own result
        ``out`` as it is (:meth:`_evidence_of` on that table): enough cells within C, and
        not so many that the reference must run."""
        return _COV_MIN_CELLS <= out[kernels_map_match.N_CELLS] <= self.config.cov_max_cells

    def _cell_within_c(self, k: int, reading: FloatArray) -> bool:
        """Whether search-table cell ``k`` passes eq. 19 (E <= C) for ``reading`` (True for
        no cell: a matcher restored from a snapshot that did not keep it)."""
        if k < 0:
            return True
        col = self._map.powers[:, k].tolist()
        r = reading.tolist()
        d = col[0] - r[0]
        e2 = d * d
        for j in range(1, len(col)):  # squared_match_error's sum, in its order
            d = col[j] - r[j]
            e2 += d * d
        return e2 <= self._c * self._c

    def _set_moments(self, cells: IntArray, pm: PowerMap) -> tuple[FloatArray, FloatArray]:
        """Unweighted mean and covariance of the origin poses of ``cells`` in the antenna
        frame (circular mean heading, wrapped deviations, as ``particles.weighted_pose_stats``)."""
        if pm.n_cells > _ORIGIN_CACHE_MAX_CELLS:  # e.g. the search table's fallback: no cache
            sel = _with_heading(self._origins_antenna_frame(cells, pm))
        else:
            sel = pm.origin_frames(self.config.tags_xy[0])[:, cells]
        n = sel.shape[1]
        mean = np.array(
            [
                np.sum(sel[0]) / n,
                np.sum(sel[1]) / n,
                math.atan2(float(np.sum(sel[4])), float(np.sum(sel[3]))),
            ]
        )
        dev = np.empty((3, n))
        dev[0] = sel[0] - mean[0]
        dev[1] = sel[1] - mean[1]
        dev[2] = angle_diff(sel[2], mean[2])
        return mean, (dev @ dev.T) / n

    def _set_cov_antenna_frame(self, cells: IntArray, pm: PowerMap) -> FloatArray:
        """Unweighted covariance of the origin poses of ``cells`` in the antenna frame."""
        return self._set_moments(cells, pm)[1]

    def _set_modes(self, cells: IntArray, pm: PowerMap) -> ModeSplit:
        """The set's two largest connected parts on ``pm``'s grid and how far apart they are.

        Cells are connected when they touch in (d, phi, theta) index space (26-neighbours,
        theta wrapping round); a part's share is its number of cells over the set's (the
        cells are counted alike, as in the covariance). Separation is Ashman's D of the two
        largest parts in pose space, ``D^2 = 2 delta^T (S_1 + S_2 + 2 G)^-1 delta`` with
        ``G`` ``pm``'s own quantisation variance (steps^2 / 12).
        """
        g = pm.geometry
        if cells.size < 2:
            return ModeSplit(0.0, 0.0)
        idx = np.unravel_index(cells, (g.n_d, g.n_phi, g.n_theta))
        occ = np.zeros((g.n_d, g.n_phi, g.n_theta + 1), dtype=bool)
        occ[idx] = True
        occ[:, :, -1] = occ[:, :, 0]  # theta wraps: the first slice again after the last
        labels, n = ndimage.label(occ, structure=np.ones((3, 3, 3), dtype=bool))
        if n > 1:  # a part touching the seam appears twice: join its two labels
            seam = np.stack([labels[:, :, 0].ravel(), labels[:, :, -1].ravel()])
            seam = seam[:, seam[0] > 0]
            graph = coo_array((np.ones(seam.shape[1]), (seam[0], seam[1])), shape=(n + 1,) * 2)
            _, join = connected_components(graph, directed=False)
            labels = join[labels]
        part = labels[idx]
        _, part, size = np.unique(part, return_inverse=True, return_counts=True)
        if size.size < 2:
            return ModeSplit(0.0, 0.0)
        order = np.argsort(size, kind="stable")
        first, second = int(order[-1]), int(order[-2])
        moments = []
        for k in (first, second):
            sel = cells[part == k]
            if sel.size > self.config.cov_max_cells:
                sel = sel[:: math.ceil(sel.size / self.config.cov_max_cells)]
            moments.append(self._set_moments(sel, pm))
        (m1, s1), (m2, s2) = moments
        return _mode_split(m1, s1, m2, s2, float(size[second]) / cells.size, g)

    def estimate(self) -> Estimate:
        """Current pose, covariance and match quality."""
        cfg = self.config
        pose = self._pose_ref()
        n_cells = 0
        modes, mirror, set_cov = ModeSplit(0.0, 0.0), None, None
        status: Status | None = None
        if pose is None:
            pose = np.array([cfg.antenna_xy[0], cfg.antenna_xy[1], 0.0])
            cov = np.diag([cfg.d_max_m**2, cfg.d_max_m**2, np.pi**2 / 3.0])
        elif self._n_valid == 0:
            cov = np.diag([cfg.d_max_m**2, cfg.d_max_m**2, np.pi**2 / 3.0])
        elif (derived := self._derived_after_evidence()) is not None:
            cov, n_cells, modes, status = derived
        else:
            cov, n_cells, modes = self._set_evidence()
            set_cov = cov
            if cfg.cov_of == "estimate" and cfg.point != "posterior":
                cov = 2.0 * cov  # Cov(cell - truth) for two independent draws from the set
            if cfg.temporal and self._n_filtered > 0:
                n = self._n_filtered
                a = cfg.temporal_alpha_min
                cov = cov * (1.0 / n if 1.0 / n >= a else a / (2.0 - a))
            mirror = self._mirror_offset()
            if cfg.cov_of == "estimate":
                xy2, th2 = cfg.model_xy_error_m**2, cfg.model_theta_error_rad**2
                cov = cov + np.diag([xy2, xy2, th2])
                if mirror is not None:
                    # the truth is the pose or its mirror, evenly: E[err err^T] gains half
                    # of delta delta^T (for a heading pi apart, pi^2 / 2 on var theta)
                    cov = cov + 0.5 * np.outer(mirror, mirror)
        quality = {
            "match_error_db": float(self._last_error),
            "threshold_db": float(self._c),
            "last_valid": float(self._last_valid),
            "n_rounds": float(self._n_rounds),
            "n_valid": float(self._n_valid),
            "n_invalid": float(self._n_invalid),
            "n_incomplete": float(self._n_incomplete),
            "consecutive_invalid": float(self._consecutive_invalid),
            "n_cells_within_c": float(n_cells),
            "heading_ambiguous": float(self._collinear),
        }
        if self._n_valid > 0:
            quality["second_mode_share"] = modes.second_weight
            quality["mode_separation"] = modes.separation
            if mirror is not None:
                assert set_cov is not None
                quality["mirror_heading_rad"] = float(wrap_angle(pose[2] + mirror[2]))
                quality["mirror_separation"] = self._mirror_separation(set_cov)
        if status is None:
            status = self.status
        elif self._consecutive_invalid >= cfg.lost_after_invalid:
            status = Status.LOST
        x, y, theta = pose.tolist()
        return Estimate(
            x=x,
            y=y,
            theta=theta,
            cov=np.array(cov, dtype=float),
            status=status,
            t=self._t,
            quality=quality,
        )

    def _derived_after_evidence(self) -> tuple[FloatArray, int, ModeSplit, Status] | None:
        """:meth:`estimate`'s covariance, set size, modes and status (of a matcher not lost)
        from the memo's derived values (:meth:`_derived_of_memo`), or None where estimate
        derives them itself."""
        if self._collinear or self.config.temporal:
            return None
        _, n, modes = self._set_evidence()
        derived = self._derived_of_memo()
        assert derived is not None
        return derived[1], n, modes, derived[2]

    # ------------------------------------------------------------------ persistence
    def snapshot(self) -> dict[str, Any]:
        """JSON-serialisable state; :meth:`restore` continues bit-exactly."""
        return {
            "kind": "map_match",
            "config": self.config.model_dump(mode="json"),
            "seed": self.seed,
            "window": encode_array(self._window),
            "ptr": self._ptr,
            "counters": [
                self._n_rounds,
                self._n_valid,
                self._n_invalid,
                self._n_incomplete,
                self._consecutive_invalid,
                self._n_filtered,
                self._start_cell,
                self._last_cell,
            ],
            "last_error": encode_array(np.array([self._last_error])),
            "last_valid": self._last_valid,
            "last_valid_cell": self._last_valid_cell,
            "last_reading": encode_array(self._last_reading),
            "valid_reading": encode_array(self._valid_reading),
            "pose": encode_array(self._pose),
            "best_pose": encode_array(self._best_pose),
            "filtered": encode_array(self._filtered),
            "phase": [
                encode_array(self._phasor.real),
                encode_array(self._phasor.imag),
                self._n_phase.tolist(),
            ],
            "t": self._t,
            "cov_memo": None
            if self._cov_memo is None
            else [
                self._cov_memo[0],
                encode_array(self._cov_memo[1]),
                self._cov_memo[2],
                [
                    self._cov_memo[3].second_weight,
                    self._cov_memo[3].separation,
                    self._cov_memo[3].spread,
                ],
                encode_array(self._cov_memo[4]),
            ],
        }

    @classmethod
    def restore(
        cls,
        snap: dict[str, Any],
        cache: PowerMapCache | None = None,
        config: MapMatchConfig | None = None,
    ) -> Self:
        """Rebuild a matcher from :meth:`snapshot` (table from ``cache``, else rebuilt;
        ``config``: the snapshot's own, already built, e.g. a sub-object's)."""
        cfg = config if config is not None else MapMatchConfig.model_validate(snap["config"])
        obj = cls(cfg, snap["seed"], cache)
        obj._window = decode_array(snap["window"])
        obj._ptr = int(snap["ptr"])
        (
            obj._n_rounds,
            obj._n_valid,
            obj._n_invalid,
            obj._n_incomplete,
            obj._consecutive_invalid,
            obj._n_filtered,
            obj._start_cell,
            obj._last_cell,
        ) = (int(v) for v in snap["counters"])
        obj._last_error = float(decode_array(snap["last_error"])[0])
        obj._last_valid = bool(snap["last_valid"])
        obj._last_valid_cell = int(snap.get("last_valid_cell", -1))
        obj._last_reading = decode_array(snap["last_reading"])
        obj._valid_reading = decode_array(snap["valid_reading"])
        obj._pose = decode_array(snap["pose"])
        obj._best_pose = decode_array(snap["best_pose"])
        obj._filtered = decode_array(snap["filtered"])
        if "phase" in snap:
            re_, im_, n_ = snap["phase"]
            obj._phasor = decode_array(re_) + 1j * decode_array(im_)
            obj._n_phase = np.asarray(n_, dtype=np.int64)
        obj._t = snap["t"]
        memo = snap.get("cov_memo")
        if memo is not None and len(memo) == 5:  # older snapshots: recomputed when next due
            modes = ModeSplit(*(float(v) for v in memo[3]))
            cov, reading = decode_array(memo[1]), decode_array(memo[4])
            obj._cov_memo = (int(memo[0]), cov, int(memo[2]), modes, reading)
        return obj


def match_until_valid(
    power_map: PowerMap,
    draw: Callable[[NDArray[np.bool_]], FloatArray],
    n: int,
    threshold: float,
    max_rounds: int = 20,
) -> tuple[IntArray, FloatArray, IntArray]:
    """Remark 3 in batch: redraw readings for invalid matches until valid (or max_rounds).

    ``draw(mask)`` returns fresh readings (mask.sum(), M) for the objects in ``mask``. Returns
    the final cell, E and the number of rounds used per object (the last match is kept when
    no round is valid).
    """
    ks = np.zeros(n, np.int64)
    es = np.full(n, np.inf)
    rounds = np.zeros(n, np.int64)
    todo = np.ones(n, bool)
    for _ in range(max_rounds):
        if not todo.any():
            break
        k, e = power_map.match_batch(draw(todo))
        ks[todo], es[todo] = k, e
        rounds[todo] += 1
        todo[todo] = e > threshold
    return ks, es, rounds
