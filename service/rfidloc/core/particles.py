"""Particle-filter building blocks shared by the UHF tag filter and the HF MCL.

Parameter names follow Nav2 AMCL (``min_particles``, ``max_particles``, ``pf_err``, ``pf_z``,
``recovery_alpha_slow``/``recovery_alpha_fast``, ``update_min_d``/``update_min_a``,
``resample_interval``) with the same meaning. With ``min_particles == max_particles`` and both
recovery alphas at 0 the filter is a plain fixed-size particle filter, which is what the
papers describe; the adaptive parts are opt-in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import ndimage, stats

from rfidloc.core.angles import angle_diff, circular_mean

FloatArray = NDArray[np.float64]


class ParticleFilterConfig(BaseModel):
    """AMCL-style particle-filter parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    min_particles: int = Field(500, ge=1, le=1_000_000)
    max_particles: int = Field(500, ge=1, le=1_000_000)
    pf_err: float = Field(0.01, gt=0.0, lt=1.0, description="KLD bound on the error")
    pf_z: float = Field(0.99, gt=0.5, lt=1.0, description="KLD upper standard-normal quantile")
    kld_bin_xy: float = Field(0.5, gt=0.0, description="KLD histogram cell size, metres")
    kld_bin_theta: float = Field(math.radians(10.0), gt=0.0, description="KLD cell, radians")
    recovery_alpha_slow: float = Field(0.0, ge=0.0, le=1.0)
    recovery_alpha_fast: float = Field(0.0, ge=0.0, le=1.0)
    update_min_d: float = Field(0.0, ge=0.0, description="translation before an update, m")
    update_min_a: float = Field(0.0, ge=0.0, description="rotation before an update, rad")
    resample_interval: int = Field(1, ge=1)

    @model_validator(mode="after")
    def _check_range(self) -> ParticleFilterConfig:
        if self.min_particles > self.max_particles:
            raise ValueError(
                f"min_particles ({self.min_particles}) exceeds max_particles ({self.max_particles})"
            )
        if self.recovery_alpha_fast and self.recovery_alpha_slow >= self.recovery_alpha_fast:
            raise ValueError("recovery_alpha_slow must be smaller than recovery_alpha_fast")
        return self

    @property
    def adaptive(self) -> bool:
        """True when the KLD-adaptive particle count is enabled."""
        return self.min_particles < self.max_particles

    @property
    def recovery(self) -> bool:
        """True when random-particle injection (augmented MCL) is enabled."""
        return self.recovery_alpha_slow > 0.0 and self.recovery_alpha_fast > 0.0


def normalise_log_weights(log_w: FloatArray) -> FloatArray:
    """Normalised weights from log-weights, computed stably (max subtracted)."""
    m = np.max(log_w)
    if not np.isfinite(m):
        return np.full(log_w.shape, 1.0 / log_w.size)
    w = np.exp(log_w - m)
    return w / np.sum(w)


def effective_sample_size(w: FloatArray) -> float:
    """Kish effective sample size 1 / sum(w^2) of normalised weights."""
    return float(1.0 / np.sum(np.square(w)))


def low_variance_resample(rng: np.random.Generator, w: FloatArray, n: int) -> NDArray[np.intp]:
    """Low-variance (systematic) resampling, Thrun et al., Probabilistic Robotics, Table 4.4."""
    c = np.cumsum(w)
    c[-1] = 1.0
    u = (rng.random() + np.arange(n)) / n
    return np.searchsorted(c, u, side="left")


def kld_bound(k: NDArray[np.int64] | int, pf_err: float, pf_z: float) -> NDArray[np.float64]:
    """KLD-sampling bound on the particle count for k occupied bins (Fox 2003, eq. 7).

    pf_z is the upper quantile probability (AMCL's ``pf_z``, default 0.99). One bin needs one
    particle.
    """
    k = np.asarray(k, dtype=float)
    km1 = np.maximum(k - 1.0, 1.0)
    z = stats.norm.ppf(pf_z)
    a = 2.0 / (9.0 * km1)
    bound = km1 / (2.0 * pf_err) * (1.0 - a + np.sqrt(a) * z) ** 3
    return np.where(k > 1, np.ceil(bound), 1.0)


def kld_sample_count(k: int, pf_err: float, pf_z: float) -> int:
    """Integer KLD bound for k occupied bins (see :func:`kld_bound`)."""
    return int(kld_bound(k, pf_err, pf_z))


def bin_keys(
    xy: FloatArray, theta: FloatArray | None, cfg: ParticleFilterConfig
) -> NDArray[np.int64]:
    """Integer histogram cell of each particle (x, y[, theta]) as one int64 key."""
    ix = np.floor(xy[:, 0] / cfg.kld_bin_xy).astype(np.int64)
    iy = np.floor(xy[:, 1] / cfg.kld_bin_xy).astype(np.int64)
    key = ix * 1_000_003 + iy
    if theta is not None:
        it = np.floor((np.asarray(theta) + np.pi) / cfg.kld_bin_theta).astype(np.int64)
        key = key * 1_009 + it
    return key


def kld_resample(
    rng: np.random.Generator,
    w: FloatArray,
    xy: FloatArray,
    theta: FloatArray | None,
    cfg: ParticleFilterConfig,
) -> NDArray[np.intp]:
    """Resample to a KLD-adaptive count between min and max particles.

    Equivalent to AMCL's sequential draw: candidates are drawn from the weights up to
    ``max_particles`` in random order, and the sample stops at the first n that reaches the
    KLD bound for the bins occupied by its first n members.
    """
    idx = low_variance_resample(rng, w, cfg.max_particles)
    idx = rng.permutation(idx)
    keys = bin_keys(xy[idx], None if theta is None else theta[idx], cfg)
    _, first = np.unique(keys, return_index=True)
    new_bin = np.zeros(idx.size, dtype=bool)
    new_bin[first] = True
    bound = kld_bound(np.cumsum(new_bin), cfg.pf_err, cfg.pf_z)
    n_arr = np.arange(1, idx.size + 1)
    ok = (n_arr >= bound) & (n_arr >= cfg.min_particles)
    n = int(n_arr[np.argmax(ok)]) if ok.any() else idx.size
    return idx[:n]


@dataclass
class RecoveryMonitor:
    """Augmented-MCL injection rate from short- and long-term mean likelihood.

    Thrun et al., Probabilistic Robotics, Table 8.3; AMCL's ``recovery_alpha_slow/fast``.
    """

    alpha_slow: float
    alpha_fast: float
    w_slow: float = 0.0
    w_fast: float = 0.0

    def update(self, mean_likelihood: float) -> float:
        """Fold in the mean particle likelihood; return the share of particles to inject."""
        if self.alpha_slow <= 0.0 or self.alpha_fast <= 0.0:
            return 0.0
        if self.w_slow == 0.0:
            self.w_slow = self.w_fast = mean_likelihood
        else:
            self.w_slow += self.alpha_slow * (mean_likelihood - self.w_slow)
            self.w_fast += self.alpha_fast * (mean_likelihood - self.w_fast)
        if self.w_slow <= 0.0:
            return 0.0
        return max(0.0, 1.0 - self.w_fast / self.w_slow)


@dataclass
class RecentMean:
    """Mean of the recent values of a statistic, as AMCL's ``w_fast`` (Thrun et al., Table
    8.3): exponential with weight ``alpha``, cumulative (weight ``1/n``) until it spans
    ``1 / alpha`` updates, so that it never rests on its first value alone."""

    alpha: float
    n: int = 0
    mean: float = 0.0

    def update(self, value: float) -> None:
        """Fold in one update's value."""
        self.n += 1
        self.mean += max(1.0 / self.n, self.alpha) * (value - self.mean)

    @property
    def spans(self) -> bool:
        """Whether the mean already spans ``1 / alpha`` updates."""
        return self.n * self.alpha >= 1.0


def weighted_pose_stats(
    xy: FloatArray,
    theta: FloatArray | None,
    w: FloatArray,
    *,
    theta_cos_sin: tuple[FloatArray, FloatArray] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Weighted mean (x, y, theta) and 3x3 covariance of a particle set.

    Heading uses the circular mean; its variance and cross terms use wrapped deviations.
    Without heading the theta entries are 0 (mean) and the theta row/column of the
    covariance is 0. ``theta_cos_sin`` optionally passes cos and sin of theta already
    computed by the caller (the same numbers, computed once).
    """
    w = w / np.sum(w)
    mean_xy = w @ xy
    dev = np.zeros((xy.shape[0], 3))
    dev[:, :2] = xy - mean_xy
    mean_t = 0.0
    if theta is not None:
        mean_t = circular_mean(theta, w, cos_sin=theta_cos_sin)
        dev[:, 2] = angle_diff(theta, mean_t)
    cov = (dev * w[:, None]).T @ dev
    return np.array([mean_xy[0], mean_xy[1], mean_t]), cov


def cluster_labels(xy: FloatArray, cell: float) -> tuple[NDArray[np.int32], int]:
    """AMCL's spatial clusters: each particle's cluster label (1..n) and n.

    Particles are binned on an x-y grid of ``cell`` metres; 8-connected occupied cells form
    clusters. An absurdly spread set (more than 4 million cells) is one cluster.
    """
    ij = np.floor(xy / cell).astype(np.int64)
    lo = ij.min(axis=0)
    ij -= lo
    shape = ij.max(axis=0) + 1
    if shape[0] * shape[1] > 4_000_000:  # absurdly spread: fall back to the whole set
        return np.ones(xy.shape[0], dtype=np.int32), 1
    occ = np.zeros(shape, dtype=bool)
    occ[ij[:, 0], ij[:, 1]] = True
    labels, n = ndimage.label(occ, structure=np.ones((3, 3), dtype=bool))
    return labels[ij[:, 0], ij[:, 1]], int(n)


def best_cluster_mask(xy: FloatArray, w: FloatArray, cell: float) -> NDArray[np.bool_]:
    """Particles in the heaviest spatial cluster (AMCL's pose hypothesis, see
    :func:`cluster_labels`): the cluster with the largest total weight wins."""
    lab, n = cluster_labels(xy, cell)
    if n <= 1:
        return np.ones(xy.shape[0], dtype=bool)
    mass = np.bincount(lab, weights=w, minlength=n + 1)
    return lab == int(np.argmax(mass))


#: Share of the evidence (particle weight, or cells within C) a second mode must hold for
#: the estimate to be ambiguous: 0.05 is what a 95 % (2-sigma) region around it may leave out.
AmbiguousMinWeight = Annotated[
    float,
    Field(
        gt=0.0,
        le=0.5,
        description="ambiguous when a second mode holds at least this share of the evidence "
        "(particle weight, or cells within C); 0.05 is what a 95 % (2-sigma) region around "
        "the estimate may leave out",
    ),
]
#: Ashman's D from the main mode beyond which a second mode counts as separated.
AmbiguousMinSeparation = Annotated[
    float,
    Field(
        gt=0.0,
        description="... and lies at least this Ashman's D from the main mode; D > 2 is the "
        "usual test for a clean separation of two modes (Ashman, Bird & Zepf 1994)",
    ),
]


@dataclass(frozen=True)
class ModeSplit:
    """The heaviest two separated modes of a weighted particle set (:func:`mode_split`)."""

    #: Weight of the heaviest cluster that is not the main one (0 when there is none).
    second_weight: float
    #: Ashman's D between the main and that cluster (0 when there is none).
    separation: float
    #: The larger of the two clusters' positional spreads (sqrt of the top eigenvalue of
    #: each one's x-y covariance), m; 0 when there is no second cluster.
    spread: float = 0.0

    def ambiguous(self, min_weight: float, min_separation: float, max_spread: float) -> bool:
        """Whether the evidence has narrowed the pose to separate places it cannot tell
        apart: a second mode holds at least ``min_weight``, lies ``min_separation``
        (Ashman's D) or more from the main one, and both are tighter than ``max_spread``
        (each would be a converged estimate on its own)."""
        return (
            self.second_weight >= min_weight
            and self.separation >= min_separation
            and self.spread < max_spread
        )


def top_std(cov: FloatArray) -> float:
    """sqrt of the largest eigenvalue of the x-y block of ``cov`` (2x2 or 3x3)."""
    a, b, d = float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1])
    top = 0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)
    return math.sqrt(max(top, 0.0))


def mode_split(xy: FloatArray, w: FloatArray, cell: float, kern: Any = None) -> ModeSplit:
    """The main mode (heaviest cluster of :func:`cluster_labels`) against the next heaviest.

    Separation is Ashman's D along the line joining the two clusters' weighted means,
    ``D = sqrt(2) |mu_1 - mu_2| / sqrt(s_1^2 + s_2^2)``, each ``s_k^2`` the cluster's
    weighted variance along that line plus the grid's ``cell^2 / 12`` (a cluster of
    duplicates has no spread of its own). Two Gaussians of equal weight look bimodal only
    for D > 2 (Ashman, Bird & Zepf 1994), the usual test of a clean separation.

    ``kern``: the compiled kernels (:func:`rfidloc.core.kernels.compiled`), to compute the
    same split in one call (equal to rounding).
    """
    if kern is not None:
        return ModeSplit(*kern.mode_split_stats(xy, w / np.sum(w), float(cell)))
    lab, n = cluster_labels(xy, cell)
    if n <= 1:
        return ModeSplit(0.0, 0.0)
    w = w / np.sum(w)
    mass = np.bincount(lab, weights=w, minlength=n + 1)
    order = np.argsort(mass, kind="stable")  # ties: the higher label
    first, second = int(order[-1]), int(order[-2])
    if mass[second] <= 0.0:
        return ModeSplit(0.0, 0.0)
    stats = []
    for k in (first, second):
        sel = lab == k
        wk = w[sel] / mass[k]
        mu = wk @ xy[sel]
        dev = xy[sel] - mu
        stats.append((mu, (dev * wk[:, None]).T @ dev))
    (mu1, cov1), (mu2, cov2) = stats
    floor = cell * cell / 12.0
    spread = max(top_std(cov1 + floor * np.eye(2)), top_std(cov2 + floor * np.eye(2)))
    gap = mu2 - mu1
    dist = float(math.hypot(gap[0], gap[1]))
    if dist == 0.0:
        return ModeSplit(float(mass[second]), 0.0, spread)
    u = gap / dist
    s2 = float(u @ cov1 @ u) + float(u @ cov2 @ u) + 2.0 * floor
    return ModeSplit(float(mass[second]), math.sqrt(2.0) * dist / math.sqrt(s2), spread)
