"""A tag's planar position from the mean RSSI of several fixed antennas (grid likelihood).

**Model.** Antenna ``a`` of reader ``r`` at ``(x_a, y_a)`` with boresight ``beta_a`` reads a
tag at ``p = (x, y)`` with the reader's calibrated RSSI model
(:class:`rfidloc.core.pathloss.RssiModel`, Saab & Msheik eq. 3 with offsets):

    (1)  mu_a(p) = P_r(d0) - 10 q log10(d_a / d0) - L_D(phi_a) + g_a + tau_t,

``d_a = |p - (x_a, y_a)|`` (the floor-plane distance, as ``rfidloc calibrate`` measures it),
``phi_a`` the angle off ``beta_a``; a read on channel ``f`` adds ``c_f``, which is removed
from each read before averaging (``r - c_f``). A tag with its own angle loss ``L_t(phi_a)``
or gain pattern ``L_tag`` (``TagPattern``: a dipole, a function of the direction from ``p``
to the antenna, counted twice in the backscatter link) has them subtracted from (1).

**Observation.** In one observation antenna ``a`` gives ``n_a`` reads of mean ``m_a``. The
model's ``sigma_r`` is the held-out spread of one read about (1) at a new position; it is
split into a part shared by every read of one position (multipath, pattern error: it does not
average out) and the spread of reads within a position, ``s_w^2`` (pooled over the
observation's antennas, :func:`within_variance`):

    (2)  v_a = sigma_sys^2 + s_w^2 / n_a,   sigma_sys^2 = max(sigma_r^2 - s_w^2, sigma_min^2),

so the mean of many reads is never trusted beyond what a new position's model error allows
(dividing ``sigma_r^2`` by ``n_a`` would make the covariance far too small).

With ``random_effects`` the shared part is a random effect of each antenna, ``b_a ~ N(0,
sigma_a^2)``, constant over one position's reads and independent between antennas and
positions (the residual decorrelates within a fraction of a metre), with ``sigma_a`` fitted
per antenna from calibration residuals at held-out positions (:func:`fit_random_effects`,
the one-way random-effects ANOVA estimator, Searle, Casella & McCulloch 1992, eq. 3.13):

    (2r) v_a = max(sigma_a^2, sigma_min^2) + s_w^2 / n_a,
         sigma_a^2 = mean_j (rbar_aj^2 - s_aj^2 / n_aj)   over calibration positions j,

``rbar_aj`` the mean held-out residual of antenna ``a`` at position ``j``, ``s_aj^2 / n_aj``
its sampling variance. An antenna whose model fits worse (another antenna type, a worse
polarisation match) then weighs less than one that fits well, instead of every antenna of a
reader sharing the reader's ``sigma_r``. Without fitted ``sigma_a`` it is eq. 2.

With ``residual_field`` an antenna that has a residual field
(:class:`rfidloc.core.residual_field.ResidualField`: a Gaussian process of the calibrated
model's mean residuals at the surveyed points; Ferris, Haehnel & Fox 2006) has its
prediction at ``p`` added to eq. 1, and the position-specific part of eq. 2 scaled by the
share of the residual's variance the field leaves there:

    (1f) mu_a(p) + m_a(p),
    (2f) v_a(p) = max(sigma_sys^2 rho_a(p), sigma_min^2) + s_w^2 / n_a,
         rho_a(p) = (n_a^2 + v_a^GP(p)) / (n_a^2 + s_a^2),

(``m_a``, ``v_a^GP``, ``s_a^2``, ``n_a^2``: the field's eq. 2 and eq. 1), so far from the
survey it is eq. 2, and eq. 3 then varies ``v_a`` with ``p`` (its ``-1/2 sum_a log v_a(p)``
kept).

**Likelihood** (Gaussian in dB, uniform prior over the bounds):

    (3)  log L(p) = -1/2 sum_a (m_a - mu_a(p) - c)^2 / v_a
                    + sum_{a unread} log Phi((T - mu_a(p)) / sigma_r)

with ``c = 0`` (faithful) or, with ``profile_offset``, ``c`` profiled out: the
``1/v_a``-weighted mean of ``m_a - mu_a(p)`` (an uncalibrated tag's unknown sensitivity, or
an unknown transmit power). The censored term is used only when the config gives a read
threshold ``T``: antennas that should read the tag but did not.

With ``student_nu`` = ``nu`` the read antennas' term of (3) is Student's t instead (a
robust likelihood for the position-specific error, whose tails are heavier than Gaussian:
one antenna in a multipath fade should not pull the pose; Lange, Little & Taylor 1989,
eq. 1, whose default ``nu = 4`` the variant uses), scaled so its variance is still ``v_a``:

    (3t) -(nu + 1)/2 sum_a log(1 + r_a^2 / (nu s_a^2)),   s_a^2 = v_a (nu - 2) / nu,

``r_a = m_a - mu_a(p) - c`` (with ``profile_offset``, ``c`` stays the weighted mean above).

**Search.** (3) on a grid of ``grid_step_m`` over ``bounds``; then over the main mode's window
(mean +- 4 std) on the coarse cells divided five times finer each way (the cells whose
centres lie in the window; eq. 1 there is kept, :class:`FineGrid`, and shared by the
localisers of one config, :class:`GridTables`); with ``kernel: numba`` each grid's eq. 3,
normalisation and moments are one compiled pass. The estimate is the posterior mean; its
covariance the posterior's (plus the cell's ``step^2 / 12``).

**Status.** ``initialising`` with reads from fewer than ``min_antennas`` antennas;
``ambiguous`` when the 99 % highest-density cells split into modes of which a second holds
``ambiguous_min_weight`` and lies ``ambiguous_min_separation`` (Ashman's D) from the main one
(:func:`rfidloc.core.particles.mode_split`); ``converged`` when unimodal and the posterior's
largest std is below ``converged_xy_std_m``; else ``initialising``.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.special import log_ndtr

from rfidloc.core import kernels
from rfidloc.core.particles import (
    AmbiguousMinSeparation,
    AmbiguousMinWeight,
    mode_split,
    top_std,
)
from rfidloc.core.pathloss import (
    RssiModel,
    TabulatedLoss,
    TagPattern,
    polar_from_antenna,
    tag_bearing_rad,
)
from rfidloc.core.residual_field import ResidualField
from rfidloc.core.types import Estimate, Status

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_HPD_MASS = 0.99
"""Share of the posterior whose cells are tested for separate modes."""
_REFINE_FACTOR = 5
_DEFAULT_MODEL = RssiModel()
"""The model of a reader without one (frozen: one instance serves every call)."""
_REFINE_HALF_WIDTH_STD = 4.0
_EDGE_TOL = 1e-6
"""Cells from a rounding point within which the compiled coarse moments (equal to the array
code's to the last bits) hand the window to the array code's (:meth:`FineGrid.near_edge`)."""
_FINE_CACHE_BYTES = 256 * 2**20
"""Largest :class:`FineGrid` kept (larger: eq. 1 recomputed for each window)."""
_SHARED_TABLE_BYTES = 64 * 2**20
"""Fine tables a :class:`GridTables` keeps for later localisers (beyond: the least recently
asked for is dropped; at least one is kept)."""


class FixedAntenna(BaseModel):
    """One fixed antenna as the localiser sees it (world frame)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    reader: str
    port: int = Field(ge=1)
    x: float
    y: float
    boresight_rad: float = 0.0
    gain_offset_db: float = Field(0.0, allow_inf_nan=False, description="g_a of eq. 1")
    residual_field: ResidualField | None = Field(
        None, description="the calibration's residual field (eq. 1f; used with residual_field)"
    )


class FixedTagConfig(BaseModel):
    """Validated configuration of a :class:`FixedTagLocaliser` (module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    antennas: tuple[FixedAntenna, ...] = Field(min_length=1)
    models: dict[str, RssiModel] = Field(
        default_factory=dict, description="reader -> RSSI model (missing: RssiModel())"
    )
    tag_offset_db: float = Field(0.0, allow_inf_nan=False, description="tau_t of eq. 1")
    tag_angle_loss: TabulatedLoss | None = Field(
        None, description="the tag's own angle loss beyond L_D (Site.tag_angle_loss_db)"
    )
    tag_pattern: TagPattern | None = Field(
        None, description="the tag's own gain pattern, counted twice (Site.tag_patterns)"
    )
    bounds: tuple[float, float, float, float] = Field(
        description="x_min, y_min, x_max, y_max of the search, m"
    )
    grid_step_m: float = Field(0.05, gt=0.0)
    profile_offset: bool = Field(False, description="profile out a common offset c (eq. 3)")
    student_nu: float | None = Field(
        None, gt=2.0, description="Student's t degrees of freedom of eq. 3t (None: Gaussian)"
    )
    random_effects: bool = Field(
        False, description="eq. 2r: per-antenna random-effect stds antenna_sigma_sys_db"
    )
    antenna_sigma_sys_db: tuple[float, ...] | None = Field(
        None,
        description="sigma_a of eq. 2r, one per antenna in order (fit_random_effects); used "
        "with random_effects",
    )
    residual_field: bool = Field(
        False, description="eqs. 1f and 2f: the antennas' residual fields, where they have one"
    )
    sigma_min_db: float = Field(
        0.5,
        ge=0.0,
        description="floor of sigma_sys in eq. 2: half the 1 dB RSSI step readers report in",
    )
    read_threshold_dbm: float | None = Field(
        None, description="T of eq. 3: unread antennas are censored below it (None: ignored)"
    )
    min_antennas: int = Field(3, ge=1, description="antennas with reads needed for a pose")
    period_s: float = Field(10.0, gt=0.0, description="the feeder's observation period")
    converged_xy_std_m: float | None = Field(
        None,
        gt=0.0,
        description="converged only below this largest posterior std; None: 1/8 of the "
        "bounds' smaller side",
    )
    ambiguous_min_weight: AmbiguousMinWeight = 0.05
    ambiguous_min_separation: AmbiguousMinSeparation = 2.0
    max_cells: int = Field(4_000_000, ge=1, description="refuse larger grids")
    kernel: Literal["numpy", "numba"] = Field(
        "numba",
        description="how eq. 3, its normalisation and moments are summed on the coarse grid "
        "and the refinement: numpy, the reference array operations; numba, one compiled loop "
        "over the cells of each (rfidloc.core.kernels.rssi_grid_posterior and "
        "rssi_grid_moments; equal to the last bits, the same poses)",
    )

    @model_validator(mode="after")
    def _check(self) -> Self:
        x0, y0, x1, y1 = self.bounds
        if not (x1 > x0 and y1 > y0):
            raise ValueError("bounds: need x_max > x_min and y_max > y_min")
        if self.n_cells > self.max_cells:
            raise ValueError(f"grid_step_m: {self.n_cells:,} cells exceed max_cells")
        keys = [(a.reader, a.port) for a in self.antennas]
        if len(set(keys)) != len(keys):
            raise ValueError("antennas: an antenna is listed twice")
        sig = self.antenna_sigma_sys_db
        if sig is not None and (
            len(sig) != len(self.antennas) or not all(math.isfinite(v) and v >= 0 for v in sig)
        ):
            raise ValueError("antenna_sigma_sys_db: one finite std >= 0 per antenna")
        return self

    @model_validator(mode="after")
    def _check_kernel(self) -> Self:
        if self.kernel == "numba" and not kernels.numba_available():
            raise ValueError(kernels.NEEDS_NUMBA)
        return self

    @property
    def shape(self) -> tuple[int, int]:
        """Grid cells along x and y."""
        x0, y0, x1, y1 = self.bounds
        return (
            max(1, math.ceil((x1 - x0) / self.grid_step_m - 1e-9)),
            max(1, math.ceil((y1 - y0) / self.grid_step_m - 1e-9)),
        )

    @property
    def n_cells(self) -> int:
        """Cells of the coarse grid."""
        nx, ny = self.shape
        return nx * ny

    @property
    def converged_std_m(self) -> float:
        """The converged threshold (``converged_xy_std_m`` or its default)."""
        if self.converged_xy_std_m is not None:
            return self.converged_xy_std_m
        x0, y0, x1, y1 = self.bounds
        return min(x1 - x0, y1 - y0) / 8.0

    def model(self, reader: str) -> RssiModel:
        """The RSSI model of ``reader``."""
        return self.models.get(reader) or _DEFAULT_MODEL

    def calibrated(self) -> bool:
        """Whether every antenna's reader has a model of its own. Without one, eq. 2's
        ``sigma_r`` (the default model's 1 dB) says nothing of the real model error, which is
        10 dB and more for an uncalibrated reader, so the posterior's spread is no evidence:
        such a pose is never ``converged``."""
        return all(a.reader in self.models for a in self.antennas)

    def index(self, reader: str, port: int) -> int | None:
        """Index of an antenna in :attr:`antennas`, or None."""
        for i, a in enumerate(self.antennas):
            if a.reader == reader and a.port == port:
                return i
        return None


@dataclass(frozen=True)
class Observation:
    """Per antenna (index in the config): reads ``n``, their mean ``m`` (channel offsets
    removed) and the pooled within-antenna variance ``s_w^2`` of eq. 2."""

    n: IntArray
    mean_dbm: FloatArray
    within_var_db2: float

    @property
    def read(self) -> NDArray[np.bool_]:
        """Antennas with at least one read."""
        return self.n > 0


def within_variance(antenna: IntArray, rssi: FloatArray) -> float | None:
    """Pooled variance of reads about their antenna's mean (None: no antenna read twice)."""
    if rssi.size == 0:
        return None
    counts = np.bincount(antenna)
    sums = np.bincount(antenna, rssi)
    means = np.divide(sums, counts, out=np.zeros_like(sums), where=counts > 0)
    dof = int(np.sum(np.maximum(counts - 1, 0)))
    if dof == 0:
        return None
    return float(np.sum((rssi - means[antenna]) ** 2) / dof)


def observe(
    config: FixedTagConfig,
    antenna: ArrayLike,
    rssi_dbm: ArrayLike,
    channel_mhz: ArrayLike | None = None,
) -> Observation:
    """Reads (antenna index, RSSI, channel or NaN) as one observation: each read's channel
    offset ``c_f`` removed, then the per-antenna means and the pooled within variance."""
    ant = np.asarray(antenna, dtype=np.int64).reshape(-1)
    r = np.asarray(rssi_dbm, dtype=float).reshape(-1)
    if channel_mhz is not None:
        f = np.asarray(channel_mhz, dtype=float).reshape(-1)
        corr = np.zeros_like(r)
        for reader in dict.fromkeys(a.reader for a in config.antennas):  # one call per reader
            own = np.array([a.reader == reader for a in config.antennas])
            m = own[ant]
            if m.any():
                corr[m] = config.model(reader).channel_offset_db(f[m])
        r = r - corr
    k = len(config.antennas)
    n = np.bincount(ant, minlength=k)[:k].astype(np.int64)
    sums = np.bincount(ant, r, minlength=k)[:k]
    mean = np.divide(sums, n, out=np.full(k, np.nan), where=n > 0)
    w = within_variance(ant, r)
    if w is None:  # one read per antenna: the within spread is the model's
        w = min(config.model(a.reader).sigma_db for a in config.antennas) ** 2
    return Observation(n, mean, w)


@dataclass(frozen=True)
class Posterior:
    """The grid posterior of one observation."""

    xy: FloatArray  # cells, (n, 2)
    weight: FloatArray  # normalised
    step: float


def _fields(config: FixedTagConfig) -> list[ResidualField | None]:
    """Per antenna, the residual field eqs. 1f and 2f use (None: none, or not asked for)."""
    return [a.residual_field if config.residual_field else None for a in config.antennas]


def field_ratio(config: FixedTagConfig, xy: FloatArray) -> FloatArray | None:
    """Eq. 2f's variance ratio at each point for each antenna, (n_points, n_antennas) (1
    for an antenna without a field); None when no antenna uses one."""
    fields = _fields(config)
    if not any(f is not None for f in fields):
        return None
    out = np.ones((xy.shape[0], len(fields)))
    for i, f in enumerate(fields):
        if f is not None:
            out[:, i] = f.variance_ratio(xy)
    return out


def _model_means(config: FixedTagConfig, xy: FloatArray) -> FloatArray:
    """Eq. 1 (eq. 1f with residual fields) at each point for each antenna, (n_points,
    n_antennas)."""
    out = np.empty((xy.shape[0], len(config.antennas)))
    for i, (a, field) in enumerate(zip(config.antennas, _fields(config), strict=True)):
        d, phi = polar_from_antenna(xy, (a.x, a.y), a.boresight_rad)
        tag = np.full(phi.shape, config.tag_offset_db)
        if config.tag_angle_loss is not None:
            tag -= config.tag_angle_loss.loss_db(phi)
        if config.tag_pattern is not None:
            tag -= config.tag_pattern.loss_db(tag_bearing_rad(xy, (a.x, a.y)))
        out[:, i] = config.model(a.reader).mean_rss_dbm(
            d, phi, antenna_offset_db=a.gain_offset_db, tag_offset_db=tag
        )
        if field is not None:
            out[:, i] += field.mean(xy)
    return out


def variances(
    config: FixedTagConfig, obs: Observation, ratio: FloatArray | None = None
) -> FloatArray:
    """Eq. 2 per antenna (inf where unread); with eq. 2f's ``ratio`` (:func:`field_ratio`)
    per point and antenna, (n_points, n_antennas)."""
    if config.random_effects and config.antenna_sigma_sys_db is not None:
        return random_effect_variances(config, obs, ratio)
    sigma = np.array([config.model(a.reader).sigma_db for a in config.antennas])
    sys2 = np.maximum(sigma**2 - obs.within_var_db2, config.sigma_min_db**2)
    n = np.maximum(obs.n, 1)
    if ratio is not None:
        sys2 = np.maximum(sys2 * ratio, config.sigma_min_db**2)
    return np.where(obs.read, sys2 + obs.within_var_db2 / n, np.inf)


def random_effect_variances(
    config: FixedTagConfig, obs: Observation, ratio: FloatArray | None = None
) -> FloatArray:
    """Eq. 2r per antenna (inf where unread); ``ratio`` as in :func:`variances`."""
    assert config.antenna_sigma_sys_db is not None
    sys2 = np.maximum(np.asarray(config.antenna_sigma_sys_db) ** 2, config.sigma_min_db**2)
    n = np.maximum(obs.n, 1)
    if ratio is not None:
        sys2 = np.maximum(sys2 * ratio, config.sigma_min_db**2)
    return np.where(obs.read, sys2 + obs.within_var_db2 / n, np.inf)


def fit_random_effects(
    antenna: ArrayLike, position: ArrayLike, residual_db: ArrayLike, n_antennas: int
) -> tuple[FloatArray, IntArray]:
    """``sigma_a`` of eq. 2r and the positions it rests on, per antenna ``0..n_antennas-1``,
    from held-out residuals (read minus the model's prediction for a position the fit did
    not see), one per read; positions with fewer than two reads of an antenna are skipped and
    an antenna without any gets NaN."""
    ant = np.asarray(antenna, dtype=np.int64).reshape(-1)
    pos = np.asarray(position, dtype=np.int64).reshape(-1)
    res = np.asarray(residual_db, dtype=float).reshape(-1)
    sigma = np.full(n_antennas, np.nan)
    count = np.zeros(n_antennas, np.int64)
    for a in range(n_antennas):
        terms = []
        for j in np.unique(pos[ant == a]):
            r = res[(ant == a) & (pos == j)]
            if r.size >= 2:
                terms.append(r.mean() ** 2 - r.var(ddof=1) / r.size)
        if terms:
            sigma[a] = math.sqrt(max(float(np.mean(terms)), 0.0))
            count[a] = len(terms)
    return sigma, count


def log_likelihood(
    config: FixedTagConfig,
    obs: Observation,
    xy: FloatArray,
    means: FloatArray | None = None,
    ratio: FloatArray | None = None,
) -> FloatArray:
    """Eq. 3 at each point (up to a constant); ``means``: eq. 1 at ``xy`` if known already,
    ``ratio``: eq. 2f's :func:`field_ratio` there if known already."""
    mu = _model_means(config, xy) if means is None else means
    ratio = field_ratio(config, xy) if ratio is None else ratio
    v = variances(config, obs, ratio)
    read = obs.read
    out = np.zeros(xy.shape[0])
    if ratio is not None and read.any():  # eq. 3 with eq. 2f's variance at each point
        resid = obs.mean_dbm[read][None, :] - mu[:, read]
        vr = v[:, read]
        wr = 1.0 / vr
        if config.profile_offset:
            resid = resid - ((resid * wr).sum(axis=1) / wr.sum(axis=1))[:, None]
        nu = config.student_nu
        if nu is None:
            out -= 0.5 * (resid**2 * wr).sum(axis=1)
        else:
            out -= 0.5 * (nu + 1.0) * np.log1p(resid**2 * (wr / (nu - 2.0))).sum(axis=1)
        out -= 0.5 * np.log(vr).sum(axis=1)
    elif read.any():
        resid = obs.mean_dbm[read][None, :] - mu[:, read]
        w = 1.0 / v[read]
        if config.profile_offset:
            c = (resid @ w) / np.sum(w)
            resid = resid - c[:, None]
        nu = config.student_nu
        if nu is None:
            out -= 0.5 * (resid**2) @ w
        else:  # eq. 3t: 1 / (nu s_a^2) = w_a / (nu - 2)
            out -= 0.5 * (nu + 1.0) * np.log1p(resid**2 * (w / (nu - 2.0))).sum(axis=1)
    if config.read_threshold_dbm is not None and (~read).any():
        sigma = np.array([config.model(a.reader).sigma_db for a in config.antennas])[~read]
        z = (config.read_threshold_dbm - mu[:, ~read]) / np.maximum(sigma, 1e-6)
        out += log_ndtr(z).sum(axis=1)
    return out


def _grid(bounds: Sequence[float], step: float) -> tuple[FloatArray, float]:
    x0, y0, x1, y1 = bounds
    nx = max(1, math.ceil((x1 - x0) / step - 1e-9))
    ny = max(1, math.ceil((y1 - y0) / step - 1e-9))
    sx, sy = (x1 - x0) / nx, (y1 - y0) / ny
    gx = x0 + (np.arange(nx) + 0.5) * sx
    gy = y0 + (np.arange(ny) + 0.5) * sy
    xx, yy = np.meshgrid(gx, gy, indexing="ij")
    return np.column_stack([xx.ravel(), yy.ravel()]), max(sx, sy)


@dataclass(frozen=True)
class CoarseGrid:
    """The config's coarse grid: cells (n, 2), cell size, eq. 1 there (n, n_antennas) and
    eq. 2f's :func:`field_ratio` (None: no residual field used)."""

    xy: FloatArray
    cell: float
    means: FloatArray
    ratio: FloatArray | None = None


def coarse_grid(config: FixedTagConfig) -> CoarseGrid:
    """The coarse grid, eq. 1 and eq. 2f's ratio on it: the same for every observation, so
    a localiser makes it once."""
    xy, cell = _grid(config.bounds, config.grid_step_m)
    return CoarseGrid(xy, cell, _model_means(config, xy), field_ratio(config, xy))


def coarse_means(config: FixedTagConfig) -> FloatArray:
    """Eq. 1 on the config's coarse grid, (n_cells, n_antennas)."""
    return coarse_grid(config).means


class FineGrid:
    """The refinement's cells: each coarse cell divided ``_REFINE_FACTOR`` times each way,
    with eq. 1 (and eq. 2f's ratio, with residual fields) at their centres, computed a
    coarse cell at a time when a window first reaches it and kept (the same for every
    observation of a config; thread-safe, so the localisers of one config can share it)."""

    def __init__(self, config: FixedTagConfig) -> None:
        x0, y0, x1, y1 = config.bounds
        nx, ny = config.shape
        f = _REFINE_FACTOR
        self.origin = (x0, y0)
        self.step_xy = ((x1 - x0) / (nx * f), (y1 - y0) / (ny * f))
        self.step = max(self.step_xy)
        self.shape = (nx * f, ny * f)
        k = len(config.antennas)
        keep = nx * ny * f * f * k * 8 <= _FINE_CACHE_BYTES
        self._means = np.empty((k, nx * f, ny * f)) if keep else None  # antenna-major
        fields = any(a is not None for a in _fields(config))
        self._ratio = np.empty((k, nx * f, ny * f)) if keep and fields else None
        self._done = np.zeros((nx, ny), bool)
        self._fill = threading.Lock()  # one writer at a time; cells done are never rewritten

    @property
    def nbytes(self) -> int:
        """Bytes of eq. 1 (and eq. 2f's ratio) kept."""
        kept = (a for a in (self._means, self._ratio) if a is not None)
        return sum(a.nbytes for a in kept)

    def window(self, bounds: Sequence[float]) -> tuple[int, int, int, int]:
        """Index ranges ``i0, i1, j0, j1`` of the cells whose centres lie in ``bounds`` (at
        least the cell nearest its centre)."""
        out = []
        for lo, hi, o, s, n in zip(
            bounds[:2], bounds[2:], self.origin, self.step_xy, self.shape, strict=True
        ):
            a = max(0, math.ceil((lo - o) / s - 0.5))
            b = min(n, math.floor((hi - o) / s - 0.5) + 1)
            if b <= a:
                a = min(max(math.floor((0.5 * (lo + hi) - o) / s), 0), n - 1)
                b = a + 1
            out += [a, b]
        return out[0], out[1], out[2], out[3]

    def near_edge(self, bounds: Sequence[float], tol: float = _EDGE_TOL) -> bool:
        """Whether an edge of ``bounds`` lies within ``tol`` cells of where :meth:`window`
        rounds (a cell centre), so that a rounding of ``bounds`` could change its cells (a
        coarse posterior on one cell puts the edges on fine cells' centres exactly)."""
        for lo, hi, o, s in zip(bounds[:2], bounds[2:], self.origin, self.step_xy, strict=True):
            for v in ((lo - o) / s - 0.5, (hi - o) / s - 0.5, (0.5 * (lo + hi) - o) / s):
                if abs(v - round(v)) < tol:
                    return True
        return False

    def centres(self, i0: int, i1: int, j0: int, j1: int) -> FloatArray:
        """Cell centres of a block, (n, 2), x-major (as :func:`_grid`)."""
        (x0, y0), (sx, sy) = self.origin, self.step_xy
        gx = x0 + (np.arange(i0, i1) + 0.5) * sx
        gy = y0 + (np.arange(j0, j1) + 0.5) * sy
        xx, yy = np.meshgrid(gx, gy, indexing="ij")
        return np.column_stack([xx.ravel(), yy.ravel()])

    def means(
        self, config: FixedTagConfig, i0: int, i1: int, j0: int, j1: int
    ) -> tuple[FloatArray, tuple[int, int]]:
        """Eq. 1 on a block of cells: an array (n_antennas, ., .) holding it and the block's
        first cell there (all of this grid's cells when kept, else the block alone)."""
        if self._means is None:
            mu = _model_means(config, self.centres(i0, i1, j0, j1))
            return np.ascontiguousarray(mu.T).reshape(-1, i1 - i0, j1 - j0), (0, 0)
        f = _REFINE_FACTOR
        with self._fill:
            self._fill_cells(config, i0 // f, (i1 - 1) // f + 1, j0 // f, (j1 - 1) // f + 1)
        return self._means, (i0, j0)

    def ratio(
        self, config: FixedTagConfig, i0: int, i1: int, j0: int, j1: int
    ) -> FloatArray | None:
        """Eq. 2f's :func:`field_ratio` on a block of cells (n, n_antennas), x-major, kept
        with eq. 1 (:meth:`means` fills it first); None without residual fields."""
        if self._ratio is None:
            return field_ratio(config, self.centres(i0, i1, j0, j1))
        block = self._ratio[:, i0:i1, j0:j1]
        return np.ascontiguousarray(block.reshape(block.shape[0], -1).T)

    def _fill_cells(self, config: FixedTagConfig, c0: int, c1: int, d0: int, d1: int) -> None:
        """Eq. 1 on the fine cells of the coarse cells ``[c0, c1) x [d0, d1)`` not done yet."""
        assert self._means is not None
        f = _REFINE_FACTOR
        ci, cj = np.nonzero(~self._done[c0:c1, d0:d1])
        if ci.size:
            ci, cj = ci + c0, cj + d0
            sub = np.arange(f)
            ii, jj = np.broadcast_arrays(
                f * ci[:, None, None] + sub[None, :, None], f * cj[:, None, None] + sub
            )
            (x0, y0), (sx, sy) = self.origin, self.step_xy
            xy = np.column_stack([x0 + (ii.ravel() + 0.5) * sx, y0 + (jj.ravel() + 0.5) * sy])
            self._means[:, ii.ravel(), jj.ravel()] = _model_means(config, xy).T
            if self._ratio is not None:
                ratio = field_ratio(config, xy)
                assert ratio is not None
                self._ratio[:, ii.ravel(), jj.ravel()] = ratio.T
            self._done[ci, cj] = True


class GridTables:
    """The coarse grid and the :class:`FineGrid` of each config, shared by the localisers of
    equal configs (eq. 1 depends on the config alone), the least recently asked for dropped
    when the fine tables exceed ``max_bytes`` (a localiser keeps the tables it was given)."""

    def __init__(self, max_bytes: int = _SHARED_TABLE_BYTES) -> None:
        self.max_bytes = max_bytes
        self._tables: OrderedDict[str, tuple[CoarseGrid, FineGrid]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, config: FixedTagConfig) -> tuple[CoarseGrid, FineGrid]:
        """``config``'s coarse grid (with eq. 1) and fine grid, made on first use."""
        key = config.model_dump_json()
        with self._lock:
            found = self._tables.get(key)
            if found is not None:
                self._tables.move_to_end(key)
                return found
            made = coarse_grid(config), FineGrid(config)
            self._tables[key] = made
            while len(self._tables) > 1 and self._bytes() > self.max_bytes:
                self._tables.popitem(last=False)
            return made

    def _bytes(self) -> int:
        return sum(fine.nbytes for _, fine in self._tables.values())

    def __len__(self) -> int:
        return len(self._tables)


def refine(
    config: FixedTagConfig,
    obs: Observation,
    window: Sequence[float],
    fine: FineGrid | None = None,
    kern: Any = None,
    w_read: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Posterior mean and covariance (the cell's ``step^2 / 12`` added) over the cells of
    ``fine`` (made here if not given) in ``window``; ``kern``: the compiled kernels (eq. 3's
    censored term is summed by the array code); ``w_read``: eq. 2's ``1 / v_a`` of the read
    antennas if known already."""
    fine = fine or FineGrid(config)
    i0, i1, j0, j1 = fine.window(window)
    mu, (a, b) = fine.means(config, i0, i1, j0, j1)
    ni, nj = i1 - i0, j1 - j0
    field = any(f is not None for f in _fields(config))
    if kern is None or not _compiled_terms(config, obs):
        xy = fine.centres(i0, i1, j0, j1)
        block = mu[:, a : a + ni, b : b + nj].reshape(mu.shape[0], -1).T
        ratio = fine.ratio(config, i0, i1, j0, j1) if field else None
        ll = log_likelihood(config, obs, xy, block, ratio)
        w = np.exp(ll - ll.max())
        return moments(Posterior(xy, w / w.sum(), fine.step))
    read = np.flatnonzero(obs.read)
    cells = np.array([a, a + ni, b, b + nj, i0 - a, j0 - b], dtype=np.int64)
    nu = config.student_nu or 0.0
    w = 1.0 / variances(config, obs)[read] if w_read is None else w_read
    mx, my, cxx, cxy, cyy = kern.rssi_grid_moments(
        mu,
        read,
        obs.mean_dbm[read],
        w,
        nu,
        config.profile_offset,
        cells,
        np.array([*fine.origin, *fine.step_xy]),
    )
    cell = fine.step**2 / 12.0
    return np.array([mx, my]), np.array([[cxx + cell, cxy], [cxy, cyy + cell]])


def _window(
    config: FixedTagConfig, mean: FloatArray, cov: FloatArray, step: float
) -> tuple[float, float, float, float]:
    """The refinement's window: the coarse mean +- 4 std (at least 2 cells), in the bounds."""
    half = np.maximum(_REFINE_HALF_WIDTH_STD * np.sqrt(np.diag(cov)), 2 * step)
    x0, y0, x1, y1 = config.bounds
    return (
        max(x0, mean[0] - half[0]),
        max(y0, mean[1] - half[1]),
        min(x1, mean[0] + half[0]),
        min(y1, mean[1] + half[1]),
    )


def _compiled_terms(config: FixedTagConfig, obs: Observation) -> bool:
    """Whether the compiled kernels sum eq. 3 here: some antenna read, no censored term (summed
    by the array code) and no residual field (eq. 2f varies by cell)."""
    censored = config.read_threshold_dbm is not None and not obs.read.all()
    field = any(f is not None for f in _fields(config))
    return bool(obs.read.any()) and not censored and not field


def _coarse_compiled(
    config: FixedTagConfig, obs: Observation, coarse: CoarseGrid, kern: Any, w_read: FloatArray
) -> tuple[Posterior, NDArray[np.bool_], FloatArray, FloatArray]:
    """:func:`posterior`, :func:`moments` and :func:`hpd_mask` on the coarse grid in one
    compiled pass (:func:`rfidloc.core.kernels.rssi_grid_posterior`; equal to the last bits);
    ``w_read``: eq. 2's ``1 / v_a`` of the read antennas."""
    read = np.flatnonzero(obs.read)
    weight, hpd, (mx, my, cxx, cxy, cyy) = kern.rssi_grid_posterior(
        coarse.means,
        read,
        obs.mean_dbm[read],
        w_read,
        config.student_nu or 0.0,
        config.profile_offset,
        coarse.xy,
        _HPD_MASS,
    )
    cell = coarse.cell**2 / 12.0
    mean, cov = np.array([mx, my]), np.array([[cxx + cell, cxy], [cxy, cyy + cell]])
    return Posterior(coarse.xy, weight, coarse.cell), hpd, mean, cov


def posterior(
    config: FixedTagConfig,
    obs: Observation,
    bounds: Sequence[float] | None = None,
    step: float | None = None,
    means: FloatArray | None = None,
    coarse: CoarseGrid | None = None,
) -> Posterior:
    """Eq. 3 normalised over a grid (the config's, or ``bounds`` at ``step``); ``means``:
    eq. 1 on that grid if known already (:func:`coarse_means`); ``coarse``: the config's
    grid with its eq. 1 (:func:`coarse_grid`), used when no ``bounds`` are given."""
    ratio = None
    if coarse is not None and bounds is None and step is None:
        xy, cell, means, ratio = coarse.xy, coarse.cell, coarse.means, coarse.ratio
    else:
        xy, cell = _grid(bounds or config.bounds, step or config.grid_step_m)
    ll = log_likelihood(config, obs, xy, means, ratio)
    w = np.exp(ll - ll.max())
    return Posterior(xy, w / w.sum(), cell)


def moments(post: Posterior) -> tuple[FloatArray, FloatArray]:
    """Posterior mean (2,) and covariance (2, 2), the cell's ``step^2 / 12`` added."""
    mean = post.weight @ post.xy
    dev = post.xy - mean
    cov = (dev * post.weight[:, None]).T @ dev + np.eye(2) * post.step**2 / 12.0
    return mean, cov


def hpd_mask(weight: FloatArray, mass: float = _HPD_MASS) -> NDArray[np.bool_]:
    """The highest-weight cells holding ``mass`` of the posterior."""
    order = np.argsort(weight)[::-1]
    keep = np.searchsorted(np.cumsum(weight[order]), mass) + 1
    mask = np.zeros(weight.shape, bool)
    mask[order[:keep]] = True
    return mask


def localise(
    config: FixedTagConfig,
    obs: Observation,
    coarse: FloatArray | CoarseGrid | None = None,
    fine: FineGrid | None = None,
) -> Estimate:
    """One observation's estimate: coarse grid, refined window, status (module docstring);
    ``coarse``: :func:`coarse_grid` (or :func:`coarse_means`) of ``config`` if known
    already; ``fine``: the config's :class:`FineGrid` if kept."""
    n_read = int(np.sum(obs.read))
    kern = kernels.compiled() if config.kernel == "numba" else None
    kept = coarse if isinstance(coarse, CoarseGrid) else None
    fused = kern is not None and kept is not None and _compiled_terms(config, obs)
    if fused and kept is not None:
        w_read = 1.0 / variances(config, obs)[obs.read]
        grid, hpd, mean, cov = _coarse_compiled(config, obs, kept, kern, w_read)
    else:
        w_read = None
        if isinstance(coarse, CoarseGrid):
            grid = posterior(config, obs, coarse=coarse)
        else:
            grid = posterior(config, obs, means=coarse)
        mean, cov = moments(grid)
        hpd = hpd_mask(grid.weight)
    split = mode_split(grid.xy[hpd], grid.weight[hpd], grid.step, kern)
    ambiguous = split.ambiguous(
        config.ambiguous_min_weight, config.ambiguous_min_separation, config.converged_std_m
    )
    if not ambiguous:  # refine the one mode on a finer grid
        fine = fine or FineGrid(config)
        window = _window(config, mean, cov, grid.step)
        if fused and fine.near_edge(window):  # rounding could move an edge: numpy's moments
            window = _window(config, *moments(posterior(config, obs, coarse=kept)), grid.step)
        mean, cov = refine(config, obs, window, fine, kern, w_read)
    spread = top_std(cov)
    if n_read < config.min_antennas:
        status = Status.INITIALISING
    elif ambiguous:
        status = Status.AMBIGUOUS
    elif spread < config.converged_std_m and config.calibrated():
        status = Status.CONVERGED
    else:
        status = Status.INITIALISING
    full = np.zeros((3, 3))
    full[:2, :2] = cov
    return Estimate(
        x=float(mean[0]),
        y=float(mean[1]),
        theta=None,
        cov=full,
        status=status,
        quality={
            "antennas_read": float(n_read),
            "reads": float(np.sum(obs.n)),
            "spread_std_m": spread,
            "second_mode_weight": split.second_weight,
            "within_std_db": math.sqrt(obs.within_var_db2),
        },
    )


def _warm(kern: Any) -> None:
    """Call the compiled kernels :func:`localise` uses once, with its argument types."""
    one = np.zeros((1, 1, 1))
    ints = np.zeros(1, np.int64)
    block = np.array([0, 1, 0, 1, 0, 0], np.int64)
    kern.rssi_grid_moments(one, ints, np.zeros(1), np.ones(1), 0.0, False, block, np.ones(4))
    kern.mode_split_stats(np.zeros((1, 2)), np.ones(1), 1.0)
    xy = np.zeros((1, 2))
    kern.rssi_grid_posterior(one[0], ints, np.zeros(1), np.ones(1), 0.0, False, xy, 1.0)


class FixedTagLocaliser:
    """The latest observation's estimate of one tag (stateless between observations);
    ``tables``: shared grid tables (:class:`GridTables`), else the localiser's own."""

    def __init__(
        self, config: FixedTagConfig, seed: int = 0, tables: GridTables | None = None
    ) -> None:
        self.config = config
        self.seed = seed  # the grid search draws nothing: kept for the estimator interface
        self._estimate: Estimate | None = None
        self._t: float | None = None
        self._tables = tables
        self._coarse: CoarseGrid | None = None  # coarse_grid(config), on first use
        self._fine: FineGrid | None = None  # FineGrid(config), on first use
        if config.kernel == "numba":  # compiled (or loaded) now, not in the first update
            _warm(kernels.compiled())

    def update(
        self,
        antenna: ArrayLike,
        rssi_dbm: ArrayLike,
        channel_mhz: ArrayLike | None = None,
        *,
        t: float | None = None,
    ) -> Estimate:
        """Localise from one observation's reads (antenna indices into the config)."""
        if self._coarse is None:
            self._coarse, self._fine = (
                self._tables.get(self.config)
                if self._tables is not None
                else (coarse_grid(self.config), FineGrid(self.config))
            )
        obs = observe(self.config, antenna, rssi_dbm, channel_mhz)
        est = localise(self.config, obs, self._coarse, self._fine)
        self._estimate = Estimate(**{**est.__dict__, "t": t})
        self._t = t
        return self._estimate

    def current(self) -> Estimate | None:
        """The latest estimate, or None before the first observation."""
        return self._estimate

    def estimate(self) -> Estimate:
        """The latest estimate (before any: the bounds' centre, uniform spread)."""
        if self._estimate is not None:
            return self._estimate
        x0, y0, x1, y1 = self.config.bounds
        cov = np.diag([(x1 - x0) ** 2 / 12.0, (y1 - y0) ** 2 / 12.0, 0.0])
        return Estimate(0.5 * (x0 + x1), 0.5 * (y0 + y1), None, cov, Status.INITIALISING)

    @property
    def status(self) -> Status:
        """The latest estimate's status."""
        return self.estimate().status

    def snapshot(self) -> dict[str, Any]:
        """JSON-safe state."""
        e = self._estimate
        return {
            "config": self.config.model_dump(mode="json"),
            "seed": self.seed,
            "estimate": None
            if e is None
            else {
                "x": e.x,
                "y": e.y,
                "cov": np.asarray(e.cov).tolist(),
                "status": e.status.value,
                "t": e.t,
                "quality": e.quality,
            },
        }

    @classmethod
    def restore(cls, snap: Mapping[str, Any], tables: GridTables | None = None) -> Self:
        """The localiser a :meth:`snapshot` describes (``tables`` as for the constructor)."""
        out = cls(FixedTagConfig.model_validate(snap["config"]), int(snap["seed"]), tables)
        e = snap["estimate"]
        if e is not None:
            cov = np.array(e["cov"], dtype=float)
            out._estimate = Estimate(
                e["x"], e["y"], None, cov, Status(e["status"]), t=e["t"], quality=e["quality"]
            )
            out._t = e["t"]
        return out
