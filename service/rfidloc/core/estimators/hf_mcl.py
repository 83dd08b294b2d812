"""Multi-reader HF-RFID Monte Carlo localisation (Mi & Takahashi, Sensors 2016).

Faithful default (Algorithm 1): 500 particles; eq. 1 motion with additive Gaussian noise;
belief update skipped when no reader detected a tag in the sampling period; likelihood the
product over detections of p(tag_j, r_i) at each particle's reader position (eq. 2), either
Gaussian or the combination model (eq. 6); pose estimate the weighted mean with the weights
before resampling (eq. 3); low-variance resampling; reinitialisation of particles whose
weight is below alpha by eq. 4.

alpha is compared with the raw likelihood w^m = p(z_t | x_t^m) of Algorithm 1 step 4 (the
paper's "weight" is that likelihood; both likelihood models peak at 1, so alpha is on the same
scale for both). Steps 11-13 run over the resampled set, so each resampled particle carries its
parent's likelihood and is reinitialised when that is below alpha.

Named improvements (all off by default; the named variants are the estimation layer's,
:mod:`rfidloc.estimation.hf_mcl`): negative information (``negative_information``),
augmented-MCL recovery (``filter.recovery_alpha_slow/fast``), KLD-adaptive particle count
(``filter.min_particles < filter.max_particles``) and the AMCL best-cluster estimate
(``estimate_type="best_cluster"``).

By default (``kernel="auto"``, numba installed) the step runs compiled
(:mod:`rfidloc.core.kernels`): the motion (eq. 1) is one call that also draws its Gaussian
noise, from a counter of its own seeded by the filter's seed (SplitMix64 + Box-Muller, kept
in snapshots); an observation with detections is one call for the likelihood (eqs. 2, 5/6),
weight normalisation, eq. 3 weighted mean and covariance, the modes, the low-variance
resampling and the list of particles eq. 4 reinitialises (placed with the filter's
generator, as the NumPy step). Runs are deterministic by seed and agree with
``kernel="numpy"`` in distribution (same accuracy), not draw by draw. KLD resampling and the
best-cluster estimate run the compiled pieces one by one; negative information and the
recovery injection are NumPy code shared with the reference.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import chain
from typing import Any, Literal, Self

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from rfidloc.core import kernels
from rfidloc.core.angles import wrap_angle
from rfidloc.core.hf import TagDiscIndex, cross_layout_8, horizontal_detection_radius
from rfidloc.core.particles import (
    AmbiguousMinSeparation,
    AmbiguousMinWeight,
    ModeSplit,
    ParticleFilterConfig,
    RecoveryMonitor,
    best_cluster_mask,
    kld_resample,
    low_variance_resample,
    mode_split,
    normalise_log_weights,
    top_std,
    weighted_pose_stats,
)
from rfidloc.core.types import (
    Estimate,
    Status,
    decode_array,
    encode_array,
    rng_from_state,
    rng_state,
)

FloatArray = NDArray[np.float64]

_EIGHT = cross_layout_8()
_ONE_MODE = ModeSplit(0.0, 0.0, 0.0)  # the modes when there is no second one
_NO_DETECTIONS = np.zeros((0, 2), dtype=np.intp)  # no reads this period (never written)


class HfMclConfig(BaseModel):
    """Settings of :class:`HfMcl`; defaults are the paper's 8-reader system (Section 5.4)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    filter: ParticleFilterConfig = Field(default_factory=ParticleFilterConfig)
    motion_sigma: tuple[float, float, float] = Field(
        (0.02, 0.02, 0.05),
        description="eq. 1 noise std (sigma_x m/s, sigma_y m/s, sigma_omega rad/s)",
    )
    update_period_s: float = Field(0.05, gt=0.0, description="sampling time Delta t of eq. 1")
    reader_positions_m: tuple[tuple[float, float], ...] = Field(
        tuple((float(x), float(y)) for x, y in _EIGHT.positions_xy),
        description="reader antennas (x, y) in the robot frame, metres",
    )
    reader_height_m: float = Field(_EIGHT.antenna_height_m, description="wz_r = h_a")
    detection_centre_depth_m: float = Field(_EIGHT.centre_depth_m, ge=0.0, description="h_c")
    detection_radius_m: float = Field(_EIGHT.radius_m, gt=0.0, description="R of eq. 5")
    tag_height_m: float = Field(0.0, description="wz_tag, the same for every tag")
    likelihood: Literal["gaussian", "combination"] = "combination"
    likelihood_sigma_m: float | None = Field(
        None, gt=0.0, description="sigma of the likelihood; None = horizontal detection radius"
    )
    likelihood_beta: float = Field(1.0, gt=0.0, description="beta of eq. 6")
    reinit: bool = True
    reinit_alpha: float = Field(0.01, gt=0.0, lt=1.0, description="alpha of Algorithm 1")
    initial_pose: tuple[float, float, float] | None = Field(
        None, description="known start (x, y, theta); None = uniform over the tag map"
    )
    initial_std: tuple[float, float, float] = Field(
        (0.01, 0.01, 0.05), description="spread around a known start (m, m, rad)"
    )
    estimate_type: Literal["weighted_mean", "best_cluster"] = "weighted_mean"
    cluster_cell_m: float = Field(
        0.02,
        gt=0.0,
        description="cell of the grid whose 8-connected occupied cells are AMCL's clusters "
        "(the best-cluster estimate, and the modes of the ambiguity test)",
    )
    negative_information: bool = False
    miss_probability: float = Field(
        0.05, gt=0.0, le=1.0, description="P(no read | tag inside the sphere), negative info"
    )
    recovery_injection: Literal["tags", "uniform"] = "tags"
    converged_xy_std_m: float = Field(
        0.03,
        gt=0.0,
        description="converged only while the particles' largest positional std is below",
    )
    converged_theta_std_rad: float = Field(
        0.1, gt=0.0, description="converged only while the particles' heading std is below"
    )
    converged_min_tags: int = Field(
        3, ge=1, description="distinct tags read since the last reset before converging"
    )
    lost_reinit_fraction: float = Field(
        0.5,
        gt=0.0,
        le=1.0,
        description="lost (after a fix) when an update reinitialises or injects at least this "
        "share of the particles: most of the belief no longer explains the reads",
    )
    ambiguous_min_weight: AmbiguousMinWeight = 0.05
    ambiguous_min_separation: AmbiguousMinSeparation = 2.0
    cov_of: Literal["estimate", "particles"] = Field(
        "estimate",
        description="published covariance. 'particles': the particle set's; 'estimate': the "
        "covariance of the estimate's error, the particles' plus the detection disc they do "
        "not carry (eq. 5: a detection puts the reader anywhere within r_h of its tag, "
        "variance r_h^2 / 4 per axis; eq. 4 places particles at the disc centre and the "
        "flat top of eq. 6 never spreads them), and for heading 2 (r_h / 2)^2 / b^2 with b "
        "the largest distance between two readers",
    )
    kernel: Literal["auto", "numpy", "numba"] = Field(
        "auto",
        description="numpy: the reference step; numba: the same step compiled (its own "
        "motion-noise draws: equal accuracy, not the same draws as numpy); auto: numba when "
        "installed",
    )

    @field_validator("motion_sigma", "initial_std")
    @classmethod
    def _non_negative(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(s < 0.0 or not math.isfinite(s) for s in v):
            raise ValueError("standard deviations must be finite and non-negative")
        return v

    @field_validator("reader_positions_m")
    @classmethod
    def _some_readers(cls, v: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
        if not v:
            raise ValueError("at least one reader is needed")
        return v

    @model_validator(mode="after")
    def _sphere_meets_floor(self) -> HfMclConfig:
        if self.horizontal_radius_m <= 0.0:
            raise ValueError(
                "detection_radius_m is too small: the detection sphere (eq. 5) does not reach "
                "the tag plane"
            )
        if self.kernel == "numba" and not kernels.numba_available():
            raise ValueError(kernels.NEEDS_NUMBA)
        return self

    @property
    def compiled(self) -> bool:
        """Whether the step runs compiled (``kernel``, "auto" resolved)."""
        return self.kernel == "numba" or (self.kernel == "auto" and kernels.numba_available())

    @property
    def horizontal_radius_m(self) -> float:
        """Radius of the detection disc in the tag plane (eq. 5)."""
        return horizontal_detection_radius(
            self.reader_height_m,
            self.detection_centre_depth_m,
            self.detection_radius_m,
            self.tag_height_m,
        )

    @property
    def sigma_m(self) -> float:
        """Likelihood sigma: configured, else the horizontal detection radius."""
        return self.likelihood_sigma_m or self.horizontal_radius_m


def _detections_array(
    detections: Sequence[tuple[int, int]] | NDArray[np.intp],
) -> NDArray[np.intp]:
    """(D, 2) reader and tag indices: the pairs in one pass (``numpy.fromiter``), anything
    that is not a sequence of pairs as ``numpy.asarray`` reads it; a (D, 2) C-contiguous
    ``intp`` array as it is."""
    if not len(detections):
        return _NO_DETECTIONS
    if (
        isinstance(detections, np.ndarray)
        and detections.dtype == np.intp
        and detections.ndim == 2
        and detections.shape[1] == 2
        and detections.flags.c_contiguous
    ):
        return detections
    try:
        flat = np.fromiter(chain.from_iterable(detections), np.intp)
    except TypeError:
        flat = np.asarray(list(detections), dtype=np.intp)
    return flat.reshape(-1, 2)


def log_likelihood(
    d2: FloatArray, model: Literal["gaussian", "combination"], sigma: float, beta: float
) -> FloatArray:
    """log p(tag_j, r_i) from the squared horizontal reader-tag distance d2.

    Gaussian: the peak-1 kernel exp(-d^2 / 2 sigma^2). Combination (eq. 6): 1 inside sigma,
    beta exp(-d^2 / 2 sigma^2) outside.
    """
    g = -0.5 * d2 / (sigma * sigma)
    if model == "gaussian":
        return g
    return np.where(d2 < sigma * sigma, 0.0, math.log(beta) + g)


def _detection_disc_cov(readers: FloatArray, r_h: float) -> FloatArray:
    """What one update's detections leave open (``cov_of="estimate"``): the reader anywhere
    in its eq. 5 disc, variance r_h^2 / 4 per axis, and a heading variance of
    2 (r_h / 2)^2 / b^2 from two readers b apart (the layout's largest separation; none for
    one reader)."""
    d = readers[:, None, :] - readers[None, :, :]
    b = float(np.sqrt(np.max(np.sum(d * d, axis=2))))
    var_xy = r_h * r_h / 4.0
    return np.diag([var_xy, var_xy, 2.0 * var_xy / (b * b) if b > 0.0 else 0.0])


class HfMcl:
    """Monte Carlo localisation of a robot carrying HF readers over a floor-tag map."""

    def __init__(self, config: HfMclConfig, tag_map_xy: NDArray[Any], seed: int) -> None:
        tags = np.asarray(tag_map_xy, dtype=float)
        if tags.ndim != 2 or tags.shape[1] != 2 or tags.shape[0] == 0:
            raise ValueError(f"tag_map_xy must have shape (K, 2) with K > 0, got {tags.shape}")
        self.config = config
        self._tags = tags
        self._setup()
        self._rng = np.random.default_rng(seed)
        # the compiled motion's own counter of normal draws (kernels.std_normals)
        self._draws = np.random.SeedSequence([seed, 1]).generate_state(1, np.uint64)
        n = config.filter.max_particles
        if config.initial_pose is None:
            lo, hi = tags.min(axis=0), tags.max(axis=0)
            self._xy = self._rng.uniform(lo, hi, size=(n, 2))
            self._theta = self._rng.uniform(-np.pi, np.pi, size=n)
        else:
            x0, y0, t0 = config.initial_pose
            sx, sy, st = config.initial_std
            self._xy = np.column_stack([self._rng.normal(x0, sx, n), self._rng.normal(y0, sy, n)])
            self._theta = np.asarray(wrap_angle(self._rng.normal(t0, st, n)))
        self._w = np.full(n, 1.0 / n)
        self._trig: tuple[FloatArray, FloatArray] | None = None  # cos, sin of self._theta
        self._uniform = True  # weights known uniform: skip log(w) in the next update
        self._status = Status.INITIALISING
        self._fixed = False  # converged by spread since the start or the last loss
        self._lost = False
        self._modes = ModeSplit(0.0, 0.0)
        self._t: float | None = None
        self._cached: tuple[FloatArray, FloatArray] | None = None
        self._recovery = RecoveryMonitor(
            config.filter.recovery_alpha_slow, config.filter.recovery_alpha_fast
        )
        self._updates = 0
        self._moved_d = 0.0
        self._moved_a = 0.0
        self._quality: dict[str, float] = {}
        self._tags_since_reset: set[int] = set()

    def _setup(self) -> None:
        cfg = self.config
        self._readers = np.asarray(cfg.reader_positions_m, dtype=float)
        self._sigma = cfg.sigma_m
        self._r_h = cfg.horizontal_radius_m
        self._disc_index = TagDiscIndex(self._tags, self._r_h) if cfg.negative_information else None
        self._log_alpha = math.log(cfg.reinit_alpha)
        self._lo = self._tags.min(axis=0)
        self._hi = self._tags.max(axis=0)
        self._kern = kernels.compiled() if cfg.compiled else None
        self._motion_sigma = np.asarray(cfg.motion_sigma)
        self._sigma_dt = np.asarray(cfg.motion_sigma, dtype=float) * cfg.update_period_s
        self._no_extra = np.zeros(0)
        self._disc_cov = _detection_disc_cov(self._readers, self._r_h)
        self._noise = np.empty((3, 0))
        # the whole observation update in one compiled call (mcl_update) where the variant
        # needs nothing else; its buffers are made on first use
        self._fused = (
            self._kern is not None
            and not cfg.filter.adaptive
            and cfg.estimate_type == "weighted_mean"
        )
        self._workspace: tuple[Any, ...] | None = None
        self._log_beta = math.log(cfg.likelihood_beta)
        pf = cfg.filter
        # what the fused step reads of the configuration, once per filter
        self._resample_every = pf.resample_interval
        self._min_move = (pf.update_min_d, pf.update_min_a)
        self._recovering = pf.recovery
        # the status thresholds (_after_update, _update_status)
        self._limits = (
            cfg.lost_reinit_fraction, cfg.converged_min_tags, cfg.converged_xy_std_m,
            cfg.converged_theta_std_rad, cfg.ambiguous_min_weight, cfg.ambiguous_min_separation,
        )  # fmt: skip
        self._model = kernels.mcl_pack_model(
            self._readers, cfg.likelihood == "combination", self._sigma, self._log_beta,
            self._log_alpha, cfg.cluster_cell_m,
        )  # fmt: skip
        self._published: tuple[Any, ...] = (None,)  # estimate()'s, for the _cached it is of

    # ------------------------------------------------------------------ motion (eq. 1)
    def update_motion(
        self, dx: float, dy: float, dtheta: float, dt: float | None = None, t: float | None = None
    ) -> None:
        """Eq. 1: move every particle by the odometry (robot frame at the previous pose).

        The displacement is rotated by each particle's heading; the noise is
        N(0, sigma) * dt with dt the sampling period (``update_period_s`` unless given).
        ``t``: the time the moved state refers to (the estimate's stamp from then on).
        """
        if t is not None:
            self._t = t
        th = self._theta
        c, s = self._trig if self._trig is not None else self._cos_sin()
        if self._noise.shape[1] != th.size:
            self._noise = np.empty((3, th.size))
        if self._kern is not None:  # the noise drawn in the kernel from its own counter
            sigma_dt = self._sigma_dt if dt is None else self._motion_sigma * dt
            self._kern.mcl_motion_drawn(
                self._xy, th, c, s, dx, dy, dtheta, self._draws, self._noise, sigma_dt
            )
        else:
            step = self.config.update_period_s if dt is None else dt
            sx, sy, sw = self.config.motion_sigma
            noise = self._rng.standard_normal(out=self._noise)
            self._xy[:, 0] += c * dx - s * dy + (sx * step) * noise[0]
            self._xy[:, 1] += s * dx + c * dy + (sy * step) * noise[1]
            th += dtheta + np.pi
            th += (sw * step) * noise[2]
            np.remainder(th, 2.0 * np.pi, out=th)
            th -= np.pi
            self._trig = None
        self._moved_d += math.hypot(dx, dy)
        self._moved_a += abs(dtheta)
        self._cached = None

    # ------------------------------------------------------------- observation (eq. 6)
    def _cos_sin(self) -> tuple[FloatArray, FloatArray]:
        """cos and sin of every particle's heading, computed once per heading change.

        The numba kernel keeps them up to date itself (its own sincos; recomputed here the same
        way after a restore or a NumPy placement, so snapshots continue bit-exactly)."""
        if self._trig is None:
            if self._kern is not None:
                self._trig = self._kern.cos_sin(self._theta)
            else:
                self._trig = (np.cos(self._theta), np.sin(self._theta))
        return self._trig

    def _reader_world(self, readers: NDArray[np.intp]) -> tuple[FloatArray, FloatArray]:
        """World x and y (D, N) of the given readers at every particle (eq. 2).

        Laid out reader-major so every elementwise pass runs over the N particles
        contiguously (a (N, D) layout loops D-long rows, several times slower).
        """
        c, s = self._cos_sin()
        rx = self._readers[readers, 0][:, None]
        ry = self._readers[readers, 1][:, None]
        return c * rx - s * ry + self._xy[:, 0], s * rx + c * ry + self._xy[:, 1]

    def _detection_log_lik(self, readers: NDArray[np.intp], tags: NDArray[np.intp]) -> FloatArray:
        """log prod_detections p(tag_j, r_i) per particle."""
        wx, wy = self._reader_world(readers)
        d2 = (wx - self._tags[tags, 0][:, None]) ** 2 + (wy - self._tags[tags, 1][:, None]) ** 2
        ll = log_likelihood(d2, self.config.likelihood, self._sigma, self.config.likelihood_beta)
        # Summed per particle over a contiguous (N, D) copy: the same summation order as
        # before the reader-major layout, so results stay bit-identical.
        return np.ascontiguousarray(ll.T).sum(axis=1)

    def _negative_log_lik(self, silent: NDArray[np.intp]) -> FloatArray:
        """log P(no read) per particle: miss_probability for every silent reader whose
        detection disc would contain a map tag at that particle."""
        if silent.size == 0:
            return np.zeros(self._theta.size)
        wx, wy = self._reader_world(silent)
        assert self._disc_index is not None
        pts = np.column_stack([wx.ravel(), wy.ravel()])
        seen = self._disc_index.any_within(pts).reshape(wx.shape)
        return seen.sum(axis=0) * math.log(self.config.miss_probability)

    def _place_over_tags(
        self, which: NDArray[np.intp], readers: NDArray[np.intp], tags: NDArray[np.intp]
    ) -> None:
        """Eq. 4: put the particles ``which`` so a detecting reader is just above its tag,
        heading uniform in [-pi, pi); each particle picks one of the detections at random."""
        k = which.size
        if k == 0:
            return
        pick = self._rng.integers(0, readers.size, size=k)
        theta = self._rng.uniform(-np.pi, np.pi, size=k)
        if self._kern is not None:  # in place, with the kernels' own cos/sin
            self._kern.place_over_tags(
                which, pick, theta, self._readers, self._tags, readers, tags,
                self._xy, self._theta, *self._cos_sin(),
            )  # fmt: skip
            return
        c, s = np.cos(theta), np.sin(theta)
        rx, ry = self._readers[readers[pick], 0], self._readers[readers[pick], 1]
        tag = self._tags[tags[pick]]
        self._xy[which, 0] = tag[:, 0] - (c * rx - s * ry)
        self._xy[which, 1] = tag[:, 1] - (s * rx + c * ry)
        self._theta[which] = theta
        if self._trig is not None:
            self._trig[0][which] = c
            self._trig[1][which] = s

    def _place_uniform(self, which: NDArray[np.intp]) -> None:
        self._xy[which] = self._rng.uniform(self._lo, self._hi, size=(which.size, 2))
        self._theta[which] = self._rng.uniform(-np.pi, np.pi, size=which.size)
        self._trig = None

    def update_observation(
        self, detections: Sequence[tuple[int, int]] | NDArray[np.intp], t: float | None = None
    ) -> None:
        """One sampling period's reads: (reader index, tag index) pairs (Algorithm 1, 4-13).

        Readers not listed detected nothing. Without any detection the belief update is
        skipped (Section 3) unless negative information is enabled.
        """
        cfg = self.config
        det = _detections_array(detections)
        if self._fused and det.shape[0] and self._update_fused(det, t):
            return
        if t is not None:
            self._t = t
        if det.size and (
            det.min() < 0
            or det[:, 0].max() >= self._readers.shape[0]
            or det[:, 1].max() >= self._tags.shape[0]
        ):
            raise ValueError("detection reader or tag index out of range")
        if det.shape[0] == 0 and not cfg.negative_information:
            return
        if (
            self._moved_d < cfg.filter.update_min_d
            and self._moved_a < cfg.filter.update_min_a
            and self._updates > 0
        ):
            return
        self._moved_d = self._moved_a = 0.0
        readers, tags = det[:, 0], det[:, 1]
        n = self._theta.size

        log_neg = None
        if cfg.negative_information:
            silent = np.setdiff1d(np.arange(self._readers.shape[0]), readers)
            log_neg = self._negative_log_lik(silent)
        if self._kern is not None:
            c, s = self._cos_sin()
            det_r, det_t = np.ascontiguousarray(det.T)  # one compiled layout for the kernel
            log_pos, self._w, max_pos, max_lik = self._kern.mcl_observe(
                self._xy, self._theta, c, s, self._w, self._uniform, self._readers,
                self._tags, det_r, det_t, cfg.likelihood == "combination", self._sigma,
                math.log(cfg.likelihood_beta), self._no_extra if log_neg is None else log_neg,
            )  # fmt: skip
        else:
            log_pos = self._detection_log_lik(readers, tags) if det.shape[0] else np.zeros(n)
            log_lik = log_pos if log_neg is None else log_pos + log_neg
            log_w = log_lik if self._uniform else np.log(self._w) + log_lik
            self._w = normalise_log_weights(log_w)
            max_lik = float(np.max(log_lik))
            max_pos = max_lik if log_neg is None else float(np.max(log_pos))
        self._uniform = False
        # Eq. 3 with the weights before resampling; the modes of the same weighted set.
        self._cached = self._pose_stats(self._w)
        self._modes = mode_split(self._xy, self._w, cfg.cluster_cell_m, self._kern)
        # The recovery monitor tracks how well the reads are explained (eq. 6 part only).
        inject = (
            self._recovery.update(float(np.mean(np.exp(log_pos))))
            if cfg.filter.recovery and det.shape[0]
            else 0.0
        )
        self._updates += 1

        reinit_frac = 0.0
        if self._updates % cfg.filter.resample_interval == 0:
            if self._kern is not None and not cfg.filter.adaptive:
                self._xy, self._theta, c, s, parent_log_pos = self._kern.low_variance_gather(
                    self._w, self._rng.random(), self._xy, self._theta, *self._cos_sin(), log_pos
                )
                self._trig = (c, s)
            else:
                if cfg.filter.adaptive:
                    idx = kld_resample(self._rng, self._w, self._xy, self._theta, cfg.filter)
                else:
                    idx = low_variance_resample(self._rng, self._w, n)
                self._xy = self._xy[idx]
                self._theta = self._theta[idx]
                if self._trig is not None:
                    self._trig = (self._trig[0][idx], self._trig[1][idx])
                parent_log_pos = log_pos[idx]
            m = self._theta.size
            self._w = np.full(m, 1.0 / m)
            self._uniform = True
            if cfg.reinit and det.shape[0]:
                low = np.flatnonzero(parent_log_pos < self._log_alpha)
                self._place_over_tags(low, readers, tags)
                reinit_frac = low.size / m
            n_inject = round(inject * m)
            if n_inject:
                which = self._rng.choice(m, size=n_inject, replace=False)
                if cfg.recovery_injection == "tags" and det.shape[0]:
                    self._place_over_tags(which, readers, tags)
                else:
                    self._place_uniform(which)
        self._after_update(det, max_pos, max_lik, reinit_frac, inject)

    def _after_update(
        self,
        det: NDArray[np.intp],
        max_pos: float,
        max_lik: float,
        reinit_frac: float,
        inject: float,
        stds: tuple[float, float] | None = None,
    ) -> None:
        """The distinct tags since the last reset, the quality fields and the status
        (``stds``: the positional and heading std of the covariance, when known)."""
        frac, min_tags = self._limits[:2]
        collapsed = bool(det.shape[0]) and max_pos < self._log_alpha
        seen = self._tags_since_reset
        if collapsed or reinit_frac >= frac or inject >= frac:
            seen.clear()
        if len(seen) < min_tags:
            for j in det[:, 1].tolist():
                if len(seen) >= min_tags:
                    break
                seen.add(int(j))
        self._quality = {
            "n_detections": float(det.shape[0]),
            "reinit_fraction": reinit_frac,
            "inject_fraction": inject,
            "max_log_likelihood": max_lik,
            "n_particles": float(self._theta.size),
            "second_mode_weight": self._modes.second_weight,
            "mode_separation": self._modes.separation,
        }
        self._update_status(reinit_frac, inject, collapsed, stds)

    def _update_fused(self, det: NDArray[np.intp], t: float | None) -> bool:
        """:meth:`update_observation` with detections as one compiled call
        (:func:`rfidloc.core.kernels.mcl_update`, the model packed once per filter, the work
        arrays kept) plus eq. 4's placements (the generator's draws in the NumPy step's
        order). False when the update is skipped (not moved), so the general path checks and
        skips it."""
        if (
            self._updates
            and self._moved_d < self._min_move[0]
            and self._moved_a < self._min_move[1]
        ):
            return False
        n = self._theta.size
        ws = self._workspace
        if ws is None or ws[0].shape[0] != n:
            ws = self._workspace = (
                np.empty((n, 2)), np.empty(n), np.empty(n), np.empty(n),
                np.empty(2 * n + kernels.MCL_OUT), np.empty(n, dtype=np.intp),
            )  # fmt: skip
        xy2, th2, c2, s2, work, low = ws
        cfg = self.config
        log_neg = None
        if cfg.negative_information:
            silent = np.setdiff1d(np.arange(self._readers.shape[0]), det[:, 0])
            log_neg = self._negative_log_lik(silent)
        resample = (self._updates + 1) % self._resample_every == 0
        u0 = self._rng.random() if resample else 0.0
        c, s = self._trig if self._trig is not None else self._cos_sin()
        assert self._kern is not None
        code, mean, cov = self._kern.mcl_update(
            self._xy, self._theta, c, s, self._w, self._uniform, self._model, self._tags, det,
            self._no_extra if log_neg is None else log_neg, resample, u0, self._recovering,
            work, xy2, th2, c2, s2, low,
        )  # fmt: skip
        if code:
            if resample:  # refused: the draw is taken back (PCG64)
                bits: Any = self._rng.bit_generator
                bits.advance(2**128 - 1)
            raise ValueError("detection reader or tag index out of range")
        if t is not None:
            self._t = t
        self._moved_d = self._moved_a = 0.0
        self._uniform = False
        max_pos, max_lik, mean_lik, second, sep, spread, n_low, xy_std, th_std = work[
            2 * n :
        ].tolist()
        self._cached = (mean, cov)
        self._modes = ModeSplit(second, sep, spread) if second or sep or spread else _ONE_MODE
        inject = self._recovery.update(mean_lik) if self._recovering else 0.0
        self._updates += 1
        reinit_frac = 0.0
        if resample:
            self._workspace = (self._xy, self._theta, c, s, work, low)
            self._xy, self._theta, self._trig = xy2, th2, (c2, s2)
            self._uniform = True
            if cfg.reinit:
                if n_low:
                    self._place_over_tags(low[: int(n_low)], det[:, 0], det[:, 1])
                reinit_frac = n_low / n
            n_inject = round(inject * n)
            if n_inject:
                which = self._rng.choice(n, size=n_inject, replace=False)
                if cfg.recovery_injection == "tags":
                    self._place_over_tags(which, det[:, 0], det[:, 1])
                else:
                    self._place_uniform(which)
        self._after_update(det, max_pos, max_lik, reinit_frac, inject, (xy_std, th_std))
        return True

    # ------------------------------------------------------------------ estimate (eq. 3)
    def _pose_stats(self, w: FloatArray) -> tuple[FloatArray, FloatArray]:
        if self.config.estimate_type == "best_cluster":
            mask = best_cluster_mask(self._xy, w, self.config.cluster_cell_m)
            c, s = self._cos_sin()
            return weighted_pose_stats(
                self._xy[mask], self._theta[mask], w[mask], theta_cos_sin=(c[mask], s[mask])
            )
        if self._kern is not None:
            return self._kern.pose_stats(self._xy, self._theta, *self._cos_sin(), w)
        return weighted_pose_stats(self._xy, self._theta, w, theta_cos_sin=self._cos_sin())

    def _stats(self) -> tuple[FloatArray, FloatArray]:
        if self._cached is None:
            self._cached = self._pose_stats(self._w)
        return self._cached

    def _update_status(
        self,
        reinit_frac: float,
        inject: float,
        collapsed: bool,
        stds: tuple[float, float] | None = None,
    ) -> None:
        """The status from this update's evidence (the particle set before resampling).

        Tight: the particles' xy std (largest eigenvalue) and heading std are below the
        configured thresholds and at least ``converged_min_tags`` distinct tags were read
        since the last reset (start, or an update that reinitialised/injected most particles;
        a cloud collapsed onto one tag's ring is not a fix). Bad: most particles were
        reinitialised or injected, or every particle's likelihood fell below alpha.

        The filter gains a fix when it is tight and not bad; lost when an update is bad
        after a fix (kept until the next fix). Published: lost; else ambiguous when a
        second mode holds ``ambiguous_min_weight`` and lies ``ambiguous_min_separation``
        (Ashman's D) from the main one, both modes spread less than ``converged_xy_std_m``
        (converged, but to more than one place); else converged while tight and not bad; else
        initialising (not yet, or no longer, tight).
        """
        if stds is None:
            _, cov = self._stats()
            xy_std = top_std(cov)  # sqrt of the largest eigenvalue of cov_xy
            th_std = math.sqrt(max(float(cov[2, 2]), 0.0))
        else:
            xy_std, th_std = stds
        frac, min_tags, max_xy_std, max_th_std, amb_weight, amb_sep = self._limits
        tight = (
            xy_std < max_xy_std and th_std < max_th_std and len(self._tags_since_reset) >= min_tags
        )
        bad = collapsed or reinit_frac >= frac or inject >= frac
        if self._fixed and bad:
            self._fixed, self._lost = False, True
        elif tight and not bad and not self._fixed:
            self._fixed, self._lost = True, False
            # Restart the recovery averages at the fix: seeded with the tiny likelihoods
            # of the unknown start, w_slow would take ~1/alpha_slow updates to catch up and
            # suppress recovery until then.
            pf = self.config.filter
            self._recovery = RecoveryMonitor(pf.recovery_alpha_slow, pf.recovery_alpha_fast)
        if self._lost:
            self._status = Status.LOST
        elif self._modes.ambiguous(amb_weight, amb_sep, max_xy_std):
            self._status = Status.AMBIGUOUS
        elif tight and not bad:
            self._status = Status.CONVERGED
        else:
            self._status = Status.INITIALISING

    def estimate(self) -> Estimate:
        """Weighted mean pose (eq. 3) or the best cluster's mean, with its covariance
        (``cov_of``: the particles', or that plus the detection disc's)."""
        stats = self._stats()
        if self._published[0] is not stats:  # once per state: the mean as floats, the cov
            mean, cov = stats
            pub = cov + self._disc_cov if self.config.cov_of == "estimate" else cov
            self._published = (stats, *mean.tolist(), pub)
        _, x, y, theta, cov = self._published
        return Estimate(
            x=x,
            y=y,
            theta=theta,
            cov=cov.copy(),
            status=self._status,
            t=self._t,
            quality=dict(self._quality),
        )

    @property
    def status(self) -> Status:
        """initialising / converged / ambiguous / lost (see :meth:`_update_status`)."""
        return self._status

    def particles(
        self, max_n: int | None = None
    ) -> tuple[FloatArray, FloatArray | None, FloatArray]:
        """(xy (N, 2), theta (N,), w (N,)); evenly strided subset when ``max_n`` is given."""
        xy, th, w = self._xy, self._theta, self._w
        if max_n is not None and max_n < th.size:
            idx = np.linspace(0, th.size - 1, max_n).round().astype(np.intp)
            xy, th, w = xy[idx], th[idx], w[idx] / np.sum(w[idx])
        return xy.copy(), th.copy(), w.copy()

    # ------------------------------------------------------------- snapshot / restore
    def snapshot(self) -> dict[str, Any]:
        """JSON-serialisable state; :meth:`restore` continues bit-exactly."""
        return {
            "kind": "hf_mcl",
            "config": self.config.model_dump(mode="json"),
            "tags": encode_array(self._tags),
            "xy": encode_array(self._xy),
            "theta": encode_array(self._theta),
            "w": encode_array(self._w),
            "uniform": self._uniform,
            "rng": rng_state(self._rng),
            "motion_draws": str(int(self._draws[0])),
            "status": str(self._status),
            "fix": [self._fixed, self._lost],
            "modes": [self._modes.second_weight, self._modes.separation, self._modes.spread],
            "t": self._t,
            "cached": None
            if self._cached is None
            else [encode_array(self._cached[0]), encode_array(self._cached[1])],
            "recovery": [self._recovery.w_slow, self._recovery.w_fast],
            "updates": self._updates,
            "moved": [self._moved_d, self._moved_a],
            "quality": dict(self._quality),
            "tags_since_reset": sorted(self._tags_since_reset),
        }

    @classmethod
    def restore(cls, snap: dict[str, Any]) -> Self:
        """Rebuild an estimator from :meth:`snapshot`."""
        self = cls.__new__(cls)
        self.config = HfMclConfig.model_validate(snap["config"])
        self._tags = decode_array(snap["tags"])
        self._setup()
        self._xy = decode_array(snap["xy"])
        self._theta = decode_array(snap["theta"])
        self._trig = None
        self._w = decode_array(snap["w"])
        self._uniform = bool(snap["uniform"])
        self._rng = rng_from_state(snap["rng"])
        # snapshots written before the compiled motion drew its own normals: a counter from
        # the generator's state
        draws = snap.get("motion_draws", snap["rng"]["state"]["state"])
        self._draws = np.array([int(draws) % 2**64], dtype=np.uint64)
        self._status = Status(snap["status"])
        # snapshots written before ``fix``/``modes`` existed: the former statuses
        fix = snap.get("fix", [self._status is Status.CONVERGED, self._status is Status.LOST])
        self._fixed, self._lost = bool(fix[0]), bool(fix[1])
        self._modes = ModeSplit(*(float(v) for v in snap.get("modes", [0.0, 0.0, 0.0])))
        self._t = snap["t"]
        cached = snap["cached"]
        self._cached = (
            None if cached is None else (decode_array(cached[0]), decode_array(cached[1]))
        )
        self._recovery = RecoveryMonitor(
            self.config.filter.recovery_alpha_slow,
            self.config.filter.recovery_alpha_fast,
            float(snap["recovery"][0]),
            float(snap["recovery"][1]),
        )
        self._updates = int(snap["updates"])
        self._moved_d, self._moved_a = (float(v) for v in snap["moved"])
        self._quality = {k: float(v) for k, v in snap["quality"].items()}
        self._tags_since_reset = {int(j) for j in snap["tags_since_reset"]}
        return self


def warm_kernels(config: HfMclConfig, tags_xy: NDArray[Any]) -> None:
    """Call every compiled kernel a filter of ``config`` can call
    (``kernels.ESTIMATOR_KERNELS["hf_mcl"]``) once on throwaway filters, with the live step's
    argument types, so each is compiled (or loaded from numba's cache) now and not inside a
    live step: the fused update and the general one (the fused filter's path for an empty
    period with negative information), resampling, eq. 4's placement over one detection and
    over several (a one-row ``det[:, 0]`` is contiguous, a longer one strided: two compiled
    layouts) and the estimate."""
    if not config.compiled:
        return
    det = np.array([[0, 0], [0, min(1, len(tags_xy) - 1)]], dtype=np.intp)
    pf = config.filter.model_copy(update={"resample_interval": 1})
    cfg = config.model_copy(update={"filter": pf})  # resampled at the first update
    for fused in (True, False):
        f = HfMcl(cfg, tags_xy, 0)
        f._fused = f._fused and fused
        f.update_motion(0.01, 0.0, 0.001)
        f.update_observation(det, t=0.0)
        for rows in (det, det[:1]):
            f._place_over_tags(np.arange(rows.shape[0], dtype=np.intp), rows[:, 0], rows[:, 1])
        f.update_motion(0.01, 0.0, 0.001)
        f.estimate()
