"""UHF tag range/bearing particle filter (Deyle, Kemp & Reynolds).

The state is the tag's position (x, y) in the robot frame. Each particle is a hypothesis of
that position; the robot's odometry moves all of them (eq. 1's motion model), and every
sweep of read attempts over antennas x power levels weighs them with eq. 2: a factor
``p_hit`` (1.0) when the particle's predicted power-up (eqs. 3-5, :mod:`rfidloc.core.rf`)
agrees with the read/no-read outcome and ``p_miss`` (0.6) when it does not. Weights are
kept as logarithms; resampling is low-variance (Thrun et al. Table 4.4), as in the paper.

Faithful defaults: 1000 particles, uniform over a 20 m x 20 m square centred on the robot,
weighted-mean point estimate. Named options: ``point_estimate="best_cluster"`` (AMCL's
mean of the heaviest cluster) and a KLD-adaptive particle count (``particles.min_particles <
particles.max_particles``; the "kld" variant of :mod:`rfidloc.estimation.uhf_tag_pf`).
The sweep likelihood (eqs. 2-5) runs compiled by default (``kernel="auto"``: numba for patch
antenna patterns, :func:`rfidloc.core.kernels.uhf_disagreements`), with the same
disagreement counts as the NumPy code (``kernel="numpy"``, the reference); without phase,
KLD, recovery or ESS-triggered resampling the whole sweep update (eq. 2, normalisation,
resampling with the generator's offset, status statistics) is one compiled call
(:func:`rfidloc.core.kernels.uhf_update`), the same particles as the NumPy filter's; so is
the estimate's weighted mean, covariance and ESS (:func:`rfidloc.core.kernels.uhf_estimate_stats`,
equal to the NumPy reference to rounding: its sums run in order, NumPy's pairwise).

Phase (``phase="difference"``, the "phase" variant; not in the paper, which uses read/no-read
only). A reader reports each read's round-trip phase ``phi = (4 pi d / lambda + phi_0) mod
2 pi`` (Nikitin et al., IEEE RFID 2010, eq. 1), with an unknown constant offset ``phi_0`` per
antenna and channel. Between two looks at the tag on the same antenna and channel the offset
cancels; the odometry since the first look moves that antenna's earlier position into the
current robot frame (``a_prev``), so a particle at ``x`` predicts::

    mu(x) = 4 pi (|x - a_now| - |x - a_prev|) / lambda                          (P1)

(distances in 3-D, with the tag and antenna heights). The observed difference ``dphi =
phi_now - phi_prev`` (each the circular mean of that antenna's reads in its sweep) is scored
with a von Mises density robustified by a uniform outlier share ``eps``::

    p(dphi | x) = eps / (2 pi) + (1 - eps) exp(kappa cos(dphi - mu(x))) / (2 pi I_0(kappa))
    1 / kappa = 2 sigma_phi^2 + sigma_mp^2 + (4 pi sigma_d / lambda)^2          (P2)

(the von Mises concentration from the variance of the wrapped difference: reader phase noise
on both looks, the multipath phase error, which this model treats as noise, and the odometry
error of the antenna displacement, ``sigma_d = phase_odometry_std_abs_m +
phase_odometry_std_frac * travelled``). The looks of several antennas in one sweep share that
odometry error, so their log-likelihoods are averaged, not summed (one look per sweep). The
phase factor multiplies eq. 2's weights; the status and lost monitors keep eq. 2 alone.

A particle stands for its share of the cloud, a cell of area ``A / N``; over it ``mu``
varies, with gradient ``g(x) = 4 pi (u_now - u_prev) / lambda`` (``u`` the unit vectors from
the two antenna positions to ``x``, in the plane). With ``phase_particle_spacing`` that
variation, uniform over a square cell, widens P2 per particle (the "phase+smoothed"
variant)::

    1 / kappa(x) = 1 / kappa + |g(x)|^2 h^2 / 12,   h^2 = 12 sqrt(det cov_xy) / N       (P3)

(``12 sqrt(det cov_xy)`` is the area of a uniform square of that covariance). Early on, with
1000 particles over 20 m x 20 m, a 0.2 m step's stripes are narrower than the particle
spacing and P3 flattens them; as the cloud contracts the full concentration returns.

Aperture (``phase="aperture"``): each antenna and channel keeps a window of its last
``phase_window_looks`` looks ``phi_k`` at positions ``a_k`` (odometry, as in P1); with
residuals ``r_k(x) = phi_k - 4 pi |x - a_k| / lambda`` and per-look concentrations ``kappa_k``
(reader noise, half the multipath variance, the odometry error of look ``k``), the unknown
offset, uniform, marginalises exactly out of a von Mises product, and the newest look given
the earlier ones scores::

    log p(phi_n | phi_1..n-1, x) = log I_0(|S_n|) - log I_0(|S_n-1|) - log 2 pi I_0(kappa_n),
    S_m = sum_{k <= m} kappa_k exp(j r_k(x))                                          (P4)

(robustified like P2): the window's whole baseline, not one step, measures the range.
"""

from __future__ import annotations

import math
from typing import Any, Literal, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import special

from rfidloc.core import kernels, rf
from rfidloc.core.antenna import AntennaPattern, PatchPattern, maxrad_mp8906ptnf
from rfidloc.core.particles import (
    AmbiguousMinSeparation,
    AmbiguousMinWeight,
    ModeSplit,
    ParticleFilterConfig,
    RecentMean,
    RecoveryMonitor,
    best_cluster_mask,
    effective_sample_size,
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
#: One look of P1/P4: phase, the antenna's position then in today's robot frame (x, y), travel
Look = tuple[float, float, float, float]

#: Antenna height above the floor used by the default mounting (not given in the paper; the
#: array of Fig. 1 sits on the robot's mast at about waist height).
DEFAULT_ANTENNA_HEIGHT_M = 1.0


_INTP = np.dtype(np.intp)
_F64 = np.dtype(np.float64)
_BOOL = np.dtype(np.bool_)


def _plain_sweep(
    antenna: Any, tx_power_dbm: Any, read: Any
) -> tuple[NDArray[np.intp], FloatArray, NDArray[np.bool_]] | None:
    """The sweep as it is when it already has the kernel's layout (contiguous 1-D intp,
    float64 and bool arrays of one length), else None (converted and checked in NumPy)."""
    arrs = (antenna, tx_power_dbm, read)
    if not all(type(a) is np.ndarray and a.ndim == 1 and a.flags.c_contiguous for a in arrs):
        return None
    if antenna.dtype is not _INTP or tx_power_dbm.dtype is not _F64 or read.dtype is not _BOOL:
        return None
    if not antenna.shape == tx_power_dbm.shape == read.shape:
        return None
    return antenna, tx_power_dbm, read


def _log_i0(z: ArrayLike) -> FloatArray:
    """log I_0(z), without overflow."""
    a = np.asarray(z, dtype=float)
    return np.log(special.i0e(a)) + a


class AntennaMount(BaseModel):
    """One reader antenna on the robot: boresight azimuth (robot frame), position, pattern."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    azimuth_rad: float = Field(ge=-2.0 * math.pi, le=2.0 * math.pi)
    height_m: float = Field(DEFAULT_ANTENNA_HEIGHT_M, gt=0.0)
    x_m: float = 0.0
    y_m: float = 0.0
    pattern: AntennaPattern = Field(default_factory=maxrad_mp8906ptnf)


def paper_antennas(
    height_m: float = DEFAULT_ANTENNA_HEIGHT_M, pattern: AntennaPattern | None = None
) -> tuple[AntennaMount, ...]:
    """The paper's array: 6 MP8906PTNF patches at 60 degree spacing, boresight 0 = forward."""
    pat = pattern if pattern is not None else maxrad_mp8906ptnf()
    return tuple(
        AntennaMount(azimuth_rad=float(a), height_m=height_m, pattern=pat)
        for a in rf.antenna_azimuths_rad(rf.N_ANTENNAS)
    )


def _faithful_particles() -> ParticleFilterConfig:
    return ParticleFilterConfig(min_particles=1000, max_particles=1000)


class UhfTagFilterConfig(BaseModel):
    """Settings of :class:`UhfTagFilter`; defaults follow the paper.

    Motion noise: each particle draws its own copy of the odometry step with Gaussian noise
    of std ``motion_trans_std_abs_m + motion_trans_std_frac * |d|`` on each of dx and dy and
    ``motion_rot_std_abs_rad + motion_rot_std_frac * |dtheta|`` on dtheta (the paper only
    says "Gaussian error profiles"; these values are ours).

    ``propagation`` defaults to "multipath" (direct + ground + ceiling bounce): the paper's
    main result (abstract, Table I right column) uses it, and its Fig. 8 shows it is needed
    beyond 4 m; "los" is the paper's left column.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    particles: ParticleFilterConfig = Field(default_factory=_faithful_particles)
    init_size_m: float = Field(
        20.0, gt=0.0, description="side of the initial square (diameter of the disc), m"
    )
    init_shape: Literal["square", "disc", "polar"] = Field(
        "square",
        description="square: particles start uniform over a square centred on the robot (the "
        "paper); disc: uniform over a disc (no corners beyond the read range, as the square "
        "has); polar: over the same disc uniform in range and bearing, the coordinates an "
        "all-round array measures (a uniform disc puts most of its mass at the far edge)",
    )
    motion_trans_std_frac: float = Field(0.1, ge=0.0)
    motion_trans_std_abs_m: float = Field(0.02, ge=0.0)
    motion_rot_std_frac: float = Field(0.1, ge=0.0)
    motion_rot_std_abs_rad: float = Field(0.02, ge=0.0)
    p_hit: float = Field(1.0, gt=0.0, le=1.0, description="eq. 2 factor when model agrees")
    p_miss: float = Field(0.6, gt=0.0, le=1.0, description="eq. 2 factor when it disagrees")
    propagation: rf.PropagationModel = "multipath"
    antennas: tuple[AntennaMount, ...] = Field(default_factory=paper_antennas, min_length=1)
    tag_height_m: float = Field(1.0, ge=0.0)
    ceiling_height_m: float = Field(2.85, gt=0.0)
    tag_threshold_dbm: float = rf.TAG_THRESHOLD_DBM
    tag_gain_dbi: float = rf.TAG_GAIN_DBI
    cable_loss_db: float = Field(rf.CABLE_LOSS_DB, le=0.0)
    frequency_hz: float = Field(rf.FREQUENCY_HZ, gt=0.0)
    reflection_loss_db: float = Field(0.0, ge=0.0, description="loss per bounce, dB")
    resample_min_ess_fraction: float = Field(
        1.0,
        gt=0.0,
        le=1.0,
        description="resample only when ESS / N falls below this; 1.0 (the paper) resamples "
        "after every sweep",
    )
    point_estimate: Literal["mean", "best_cluster"] = "mean"
    cluster_cell_m: float = Field(
        0.5,
        gt=0.0,
        description="cell of the grid whose 8-connected occupied cells are AMCL's clusters "
        "(best_cluster, and the modes of the ambiguity test), m",
    )
    converged_std_m: float = Field(
        1.0, gt=0.0, description="converged when sqrt(largest eigenvalue of cov_xy) is below"
    )
    ambiguous_min_weight: AmbiguousMinWeight = 0.05
    ambiguous_min_separation: AmbiguousMinSeparation = 2.0
    lost_alpha_slow: float = Field(
        0.001,
        gt=0.0,
        le=1.0,
        description="weight of the long-run mean, since the last convergence, of how well the "
        "belief's best particle explains each sweep (log eq. 2; AMCL's recovery_alpha_slow)",
    )
    lost_alpha_fast: float = Field(
        0.1,
        gt=0.0,
        le=1.0,
        description="weight of its recent mean (AMCL's recovery_alpha_fast: about ten sweeps); "
        "both are cumulative means until they span 1 / alpha sweeps",
    )
    lost_likelihood_ratio: float = Field(
        0.5,
        gt=0.0,
        lt=1.0,
        description="lost (after a convergence) when the recent mean likelihood falls below "
        "this share of the long-run one (geometric means): augmented MCL would then replace "
        "at least half the particles (1 - w_fast / w_slow >= 0.5), the HF filter's "
        "lost_reinit_fraction",
    )
    cov_of: Literal["estimate", "particles"] = Field(
        "estimate",
        description="published covariance. 'particles': the particle set's; 'estimate': the "
        "covariance of the estimate's error, the particles' plus the model's own error, "
        "which repeated sweeps do not average out (tag sensitivity, antenna patterns, "
        "multipath): model_range_error_frac along the range, model_bearing_error_rad across",
    )
    model_range_error_frac: float = Field(
        0.199,
        ge=0.0,
        description="std of the model's relative range error: Table I's mean relative range "
        "error (15.9 %, multipath, all ranges) as a Gaussian std (x sqrt(pi / 2))",
    )
    model_bearing_error_rad: float = Field(
        0.134,
        ge=0.0,
        description="std of the model's bearing error: Table I's mean bearing error "
        "(6.11 deg) as a Gaussian std (x sqrt(pi / 2))",
    )
    lost_disagreement_fraction: float = Field(
        0.25,
        gt=0.0,
        le=1.0,
        description="a sweep is bad when even the best particle "
        "disagrees with more than this share of its attempts",
    )
    lost_after_sweeps: int = Field(3, ge=1, description="consecutive bad sweeps before lost")
    sensitivity_std_db: float = Field(
        0.0,
        ge=0.0,
        description="0: every particle assumes the nominal tag threshold (the paper); above "
        "0: each particle also carries its own offset of the tag's power-up threshold, drawn "
        "from N(0, this) (dB): tag-to-tag sensitivity and orientation, unknown per tag, "
        "become a nuisance of the state instead of a range bias of eq. 2 (Sens)",
    )
    sensitivity_walk_db: float = Field(
        0.3,
        ge=0.0,
        description="with sensitivity_std_db, the offset's random walk per metre travelled "
        "(dB / sqrt(m)): the tag's gain toward the robot changes with the aspect",
    )
    kernel: Literal["auto", "numpy", "numba"] = Field(
        "auto",
        description="numpy: the reference sweep likelihood and estimate; numba: the same "
        "compiled (the same disagreement counts, the estimate's moments to rounding; patch "
        "patterns only); auto: numba unless an antenna has a tabulated pattern",
    )
    phase: Literal["off", "difference", "aperture"] = Field(
        "off",
        description="off: read/no-read only (the paper); difference: also weigh particles by "
        "the phase difference between successive looks on one antenna and channel (P1-P2); "
        "aperture: by each look given the window of earlier ones, the offset marginalised (P4)",
    )
    phase_window_looks: int = Field(
        8, ge=2, description="aperture: looks kept per antenna and channel, the newest included"
    )
    phase_noise_std_rad: float = Field(
        0.1, gt=0.0, description="reader phase noise per look, rad (sigma_phi of P2)"
    )
    phase_multipath_std_rad: float = Field(
        0.3,
        ge=0.0,
        description="std of the change of the multipath phase error between two looks, rad "
        "(sigma_mp of P2): floor and ceiling bounces some 5 dB below the direct path move "
        "the phase of the sum by up to about 0.5 rad, slowly along a drive",
    )
    phase_odometry_std_frac: float = Field(
        0.05,
        ge=0.0,
        description="odometry error of the antenna displacement between two looks, as a "
        "share of the distance travelled (typical wheel odometry over a short drive)",
    )
    phase_odometry_std_abs_m: float = Field(
        0.005, ge=0.0, description="its constant part, m (P2's sigma_d)"
    )
    phase_outlier_share: float = Field(
        0.1, gt=0.0, lt=1.0, description="eps of P2: share of looks the model cannot explain"
    )
    phase_read_weight: float = Field(
        1.0,
        gt=0.0,
        le=1.0,
        description="with phase on, eq. 2's log-likelihood is multiplied by this (a tempered "
        "likelihood, Thrun et al. Sec. 6.3.4: eq. 2 treats 9 x 6 attempts as independent, "
        "but the model's errors (tag sensitivity, pattern, multipath) are shared by all of "
        "them, so it is overconfident where the phase is not)",
    )
    phase_when: Literal["always", "converged"] = Field(
        "converged",
        description="converged: phase weighs particles only once the read/no-read cloud has "
        "converged (a phase difference is periodic in position, so over the 20 m start "
        "square it favours stripes everywhere); always: from the first sweep",
    )
    phase_particle_spacing: bool = Field(
        False,
        description="add to P2's variance how much mu varies across one particle's share of "
        "the cloud (P3): the phase then weighs a sparse cloud gently and sharpens as it "
        "contracts, instead of picking stripes between particles",
    )
    phase_max_travel_m: float = Field(
        2.0,
        gt=0.0,
        description="a look older than this much travel is forgotten (its odometry error "
        "makes the difference uninformative)",
    )

    @model_validator(mode="after")
    def _check_geometry(self) -> UhfTagFilterConfig:
        if self.tag_height_m >= self.ceiling_height_m:
            raise ValueError(
                f"tag_height_m ({self.tag_height_m}) must be below ceiling_height_m "
                f"({self.ceiling_height_m})"
            )
        for i, a in enumerate(self.antennas):
            if a.height_m >= self.ceiling_height_m:
                raise ValueError(
                    f"antennas[{i}].height_m ({a.height_m}) must be below ceiling_height_m "
                    f"({self.ceiling_height_m})"
                )
        if self.kernel == "numba":
            if not kernels.numba_available():
                raise ValueError(kernels.NEEDS_NUMBA)
            for i, a in enumerate(self.antennas):
                if not isinstance(a.pattern, PatchPattern):
                    raise ValueError(
                        f'antennas[{i}].pattern: kernel="numba" supports the patch pattern '
                        f'only, not {a.pattern.kind!r}; use kernel="numpy"'
                    )
        return self

    @property
    def compiled(self) -> bool:
        """Whether the sweep likelihood runs compiled (``kernel``, "auto" resolved)."""
        if self.kernel != "auto":
            return self.kernel == "numba"
        patch = all(isinstance(a.pattern, PatchPattern) for a in self.antennas)
        return patch and kernels.numba_available()


class UhfTagFilter:
    """Particle filter over one tag's (x, y) in the robot frame (Deyle et al., eqs. 1-5)."""

    def __init__(self, config: UhfTagFilterConfig, seed: int) -> None:
        self.config = config
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        n = config.particles.max_particles
        self._xy = self._uniform_particles(n)
        self._off = self._prior_offsets(n)
        self._log_w = np.zeros(n)
        self._n_observations = 0
        self._since_update_d = 0.0
        self._since_update_a = 0.0
        self._bad_sweeps = 0
        self._best_disagreement = math.nan
        self._t: float | None = None
        self._monitor = RecoveryMonitor(
            config.particles.recovery_alpha_slow, config.particles.recovery_alpha_fast
        )
        self._status = Status.INITIALISING
        self._fixed = False  # converged since the start or the last loss
        # log p(z | best particle) per sweep: long-run and recent means since convergence
        self._lik = (RecentMean(config.lost_alpha_slow), RecentMean(config.lost_alpha_fast))
        self._modes = ModeSplit(0.0, 0.0)
        # (antenna, channel MHz) -> (phase, that antenna's position then in today's robot
        # frame, distance travelled since): the previous look of P1
        # (oldest first; "difference" keeps the latest only, "aperture" a window)
        self._looks: dict[tuple[int, float], list[Look]] = {}
        self._groups = self._antenna_groups()
        self._kern = kernels.compiled() if config.compiled else None
        self._log_hit = math.log(config.p_hit)
        self._log_miss = math.log(config.p_miss)
        if self._kern is not None:
            self._kernel_model = self._kernel_arrays()
            self._no_offset = np.zeros(0)
            self._packed_model = kernels.uhf_pack_model(
                self._kernel_model, self._log_hit, self._log_miss, config.cluster_cell_m
            )
        # the whole update in one compiled call (uhf_update) where nothing else is needed
        self._fused = (
            self._kern is not None
            and not config.particles.adaptive
            and not config.particles.recovery
            and config.resample_min_ess_fraction >= 1.0
        )
        self._workspace: tuple[Any, ...] | None = None  # its buffers, made on first use

    # -- model -------------------------------------------------------------------------
    def _uniform_particles(self, n: int) -> FloatArray:
        half = 0.5 * self.config.init_size_m
        if self.config.init_shape == "square":
            return self._rng.uniform(-half, half, size=(n, 2))
        u = self._rng.random((n, 2))
        r = half * (np.sqrt(u[:, 0]) if self.config.init_shape == "disc" else u[:, 0])
        a = 2.0 * math.pi * u[:, 1]
        return np.column_stack([r * np.cos(a), r * np.sin(a)])

    def _prior_offsets(self, n: int) -> FloatArray:
        """Threshold offsets (dB) of new particles (Sens): zeros unless sensitivity_std_db."""
        std = self.config.sensitivity_std_db
        return self._rng.normal(0.0, std, n) if std > 0.0 else np.zeros(n)

    def _antenna_groups(self) -> list[tuple[list[int], AntennaMount]]:
        """Antennas sharing position, height and pattern: their paths are computed at once."""
        groups: list[tuple[list[int], AntennaMount]] = []
        for i, m in enumerate(self.config.antennas):
            for members, rep in groups:
                if (rep.x_m, rep.y_m, rep.height_m) == (m.x_m, m.y_m, m.height_m) and (
                    rep.pattern == m.pattern
                ):
                    members.append(i)
                    break
            else:
                groups.append(([i], m))
        return groups

    def _kernel_arrays(self) -> tuple[Any, ...]:
        """The model as arrays for :func:`rfidloc.core.kernels.uhf_disagreements`, from the
        same definitions the NumPy path uses (image heights as in :func:`rf.image_paths`)."""
        cfg = self.config
        group = np.empty(len(cfg.antennas), dtype=np.intp)
        for g, (members, _) in enumerate(self._groups):
            group[members] = g
        mount = np.array([(m.x_m, m.y_m, m.height_m) for _, m in self._groups], dtype=float)
        bore = np.array([a.azimuth_rad for a in cfg.antennas], dtype=float)
        patch = np.array(
            [
                (p.boresight_gain_dbi, p.hpbw_h_deg, p.hpbw_v_deg, p.front_back_db)
                for p in (a.pattern for a in cfg.antennas)
                if isinstance(p, PatchPattern)
            ],
            dtype=float,
        ).reshape(-1, 4)
        # antennas of one group with the same vertical beamwidth share elevation factors
        classes = sorted({(int(group[a]), float(patch[a, 2])) for a in range(group.size)})
        elev_class = np.array(
            [classes.index((int(group[a]), float(patch[a, 2]))) for a in range(group.size)],
            dtype=np.intp,
        )
        class_group = np.array([g for g, _ in classes], dtype=np.intp)
        class_vbw = np.array([v for _, v in classes], dtype=float)
        h = cfg.tag_height_m
        image_z = [h] if cfg.propagation == "los" else [h, -h, 2.0 * cfg.ceiling_height_m - h]
        bounces = [0.0, 1.0, 1.0][: len(image_z)]
        base = cfg.tag_threshold_dbm - cfg.cable_loss_db - cfg.tag_gain_dbi
        return (
            group, mount, bore, patch, elev_class, class_group, class_vbw,
            np.array(image_z), np.array(bounces),
            cfg.reflection_loss_db, cfg.frequency_hz, rf.SPEED_OF_LIGHT_M_S,
            rf.MIN_PATH_LENGTH_M, base,
        )  # fmt: skip

    def required_tx_dbm(self, xy: ArrayLike, antennas: ArrayLike | None = None) -> FloatArray:
        """Smallest reader power (dBm) that powers the tag up at each position, per antenna.

        Eq. 4 solved for P_rdr: ``P_th - CL - G_tag - channel_gain``. Shape (N, A) for the
        requested antenna indices (all by default).
        """
        cfg = self.config
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        out = np.empty((pts.shape[0], len(cfg.antennas)))
        base = cfg.tag_threshold_dbm - cfg.cable_loss_db - cfg.tag_gain_dbi
        wanted = None if antennas is None else {int(a) for a in np.asarray(antennas).ravel()}
        for members, mount in self._groups:
            if wanted is not None and wanted.isdisjoint(members):
                continue
            bores = np.array([cfg.antennas[i].azimuth_rad for i in members])[:, None]
            paths = rf.image_paths(
                (pts[:, 0] - mount.x_m)[None, :],
                (pts[:, 1] - mount.y_m)[None, :],
                antenna_height_m=mount.height_m,
                tag_height_m=cfg.tag_height_m,
                ceiling_height_m=cfg.ceiling_height_m,
                boresight_azimuth_rad=bores,
                model=cfg.propagation,
            )
            gain = rf.channel_gain_db(
                paths,
                mount.pattern,
                frequency_hz=cfg.frequency_hz,
                reflection_loss_db=cfg.reflection_loss_db,
            )
            out[:, members] = (base - gain).T
        if antennas is None:
            return out
        return out[:, np.asarray(antennas, dtype=np.intp).ravel()]

    def sweep_disagreements(
        self,
        xy: ArrayLike,
        antenna: ArrayLike,
        tx_power_dbm: ArrayLike,
        read: ArrayLike,
        threshold_offset_db: ArrayLike | None = None,
    ) -> NDArray[np.int64]:
        """Per position, how many attempts the model's power-up prediction gets wrong;
        ``threshold_offset_db`` (per position) raises the tag's threshold (Sens)."""
        return self._disagreements(xy, *self._checked_sweep(antenna, tx_power_dbm, read),
                                   threshold_offset_db)  # fmt: skip

    def _disagreements(
        self,
        xy: ArrayLike,
        ant: NDArray[np.intp],
        tx: FloatArray,
        rd: NDArray[np.bool_],
        threshold_offset_db: ArrayLike | None = None,
    ) -> NDArray[np.int64]:
        """:meth:`sweep_disagreements` of a checked sweep."""
        if self._kern is not None:
            pts = np.ascontiguousarray(np.asarray(xy, dtype=float).reshape(-1, 2))
            off = (
                self._no_offset
                if threshold_offset_db is None
                else np.ascontiguousarray(np.asarray(threshold_offset_db, dtype=float).ravel())
            )
            return self._kern.uhf_disagreements_serial(pts, *self._kernel_model, ant, tx, rd, off)
        used, col = np.unique(ant, return_inverse=True)
        required = self.required_tx_dbm(xy, used)
        if threshold_offset_db is not None:
            required = required + np.asarray(threshold_offset_db, dtype=float).reshape(-1, 1)
        powered = required[:, col] <= tx[None, :]
        return np.count_nonzero(powered != rd[None, :], axis=1)

    def sweep_log_likelihood(
        self, xy: ArrayLike, antenna: ArrayLike, tx_power_dbm: ArrayLike, read: ArrayLike
    ) -> FloatArray:
        """log p(z_t | x) of eq. 2: the sum over attempts of log p_hit or log p_miss."""
        wrong = self.sweep_disagreements(xy, antenna, tx_power_dbm, read)
        n = np.asarray(antenna).size
        return (n - wrong) * math.log(self.config.p_hit) + wrong * math.log(self.config.p_miss)

    def _checked_sweep(
        self, antenna: ArrayLike, tx_power_dbm: ArrayLike, read: ArrayLike
    ) -> tuple[NDArray[np.intp], FloatArray, NDArray[np.bool_]]:
        """The sweep as :meth:`_check_sweep` returns it: as it is when it already has the
        kernel's layout and passes the compiled check (no NumPy temporaries), else from
        :meth:`_check_sweep` (which raises its errors)."""
        if self._kern is not None:
            arrays = _plain_sweep(antenna, tx_power_dbm, read)
            if arrays is not None and self._kern.uhf_sweep_ok(
                arrays[0], arrays[1], len(self.config.antennas)
            ):
                return arrays
        return self._check_sweep(antenna, tx_power_dbm, read)

    def _check_sweep(
        self, antenna: ArrayLike, tx_power_dbm: ArrayLike, read: ArrayLike
    ) -> tuple[NDArray[np.intp], FloatArray, NDArray[np.bool_]]:
        ant = np.asarray(antenna).ravel()
        tx = np.asarray(tx_power_dbm, dtype=float).ravel()
        rd = np.asarray(read).ravel()
        if not (ant.shape == tx.shape == rd.shape):
            raise ValueError(
                f"antenna, tx_power_dbm and read differ in length: {ant.size}, {tx.size}, {rd.size}"
            )
        if ant.size and (
            not np.issubdtype(ant.dtype, np.integer)
            or ant.min() < 0
            or ant.max() >= len(self.config.antennas)
        ):
            raise ValueError(
                f"antenna indices must be integers in [0, {len(self.config.antennas)})"
            )
        if not np.all(np.isfinite(tx)):
            raise ValueError("tx_power_dbm must be finite")
        return ant.astype(np.intp), tx, rd.astype(bool)

    # -- updates -----------------------------------------------------------------------
    def update_motion(self, dx: float, dy: float, dtheta: float, t: float | None = None) -> None:
        """The robot moved by (dx, dy, dtheta) in its previous frame: move every tag
        hypothesis by the inverse motion, each with its own noisy copy of the step. ``t``:
        the time the moved state (the new robot frame) refers to, the estimate's stamp."""
        if t is not None:
            self._t = t
        cfg = self.config
        n = self._xy.shape[0]
        d = math.hypot(dx, dy)
        s_t = cfg.motion_trans_std_abs_m + cfg.motion_trans_std_frac * d
        s_r = cfg.motion_rot_std_abs_rad + cfg.motion_rot_std_frac * abs(dtheta)
        noise = self._rng.standard_normal((n, 3))
        if self._kern is not None:  # one compiled pass, the same bits
            moved_xy = np.empty((n, 2))
            self._kern.uhf_motion(
                self._xy, noise, float(dx), float(dy), float(dtheta), s_t, s_r, moved_xy
            )
            self._xy = moved_xy
        else:
            ndx = dx + s_t * noise[:, 0]
            ndy = dy + s_t * noise[:, 1]
            nth = dtheta + s_r * noise[:, 2]
            px = self._xy[:, 0] - ndx
            py = self._xy[:, 1] - ndy
            c, s = np.cos(nth), np.sin(nth)
            self._xy = np.column_stack([c * px + s * py, -s * px + c * py])
        if cfg.sensitivity_std_db > 0.0 and d > 0.0:
            self._off = self._off + self._rng.normal(0.0, cfg.sensitivity_walk_db * d**0.5, n)
        if self._looks:
            c0, s0 = math.cos(dtheta), math.sin(dtheta)
            moved: dict[tuple[int, float], list[Look]] = {}
            for key, hist in self._looks.items():
                kept = [
                    (phi, c0 * (ax - dx) + s0 * (ay - dy), -s0 * (ax - dx) + c0 * (ay - dy), tr + d)
                    for phi, ax, ay, tr in hist
                    if tr + d <= cfg.phase_max_travel_m
                ]
                if kept:
                    moved[key] = kept
            self._looks = moved
        self._since_update_d += d
        self._since_update_a += abs(dtheta)

    def update_observation(
        self,
        antenna: ArrayLike,
        tx_power_dbm: ArrayLike,
        read: ArrayLike,
        t: float | None = None,
        *,
        phase_rad: ArrayLike | None = None,
        channel_mhz: ArrayLike | float | None = None,
    ) -> None:
        """Fold in one sweep of read attempts (eq. 2), then resample every
        ``resample_interval`` sweeps (low-variance, or KLD-adaptive when configured) when
        the effective sample size is below ``resample_min_ess_fraction`` of N.

        Skipped (only the stamp is kept) until the robot has moved ``update_min_d`` or
        turned ``update_min_a`` since the last applied sweep, as in AMCL.

        ``phase_rad`` (per attempt, NaN where the tag was not read or no phase was reported)
        and ``channel_mhz`` (per attempt or one value; default ``frequency_hz``) are used
        only with ``phase="difference"`` (P1-P2).
        """
        if self._fused and (self.config.phase == "off" or phase_rad is None):
            arrays = _plain_sweep(antenna, tx_power_dbm, read)
            if arrays is not None and self._update_fused(*arrays, t):
                return
        ant, tx, rd = self._checked_sweep(antenna, tx_power_dbm, read)
        self._t = t
        pf = self.config.particles
        moved = self._since_update_d >= pf.update_min_d or self._since_update_a >= pf.update_min_a
        if ant.size == 0 or (self._n_observations > 0 and not moved):
            return
        self._since_update_d = 0.0
        self._since_update_a = 0.0
        off = self._off if self.config.sensitivity_std_db > 0.0 else None
        wrong = self._disagreements(self._xy, ant, tx, rd, off)
        log_lik = (ant.size - wrong) * math.log(self.config.p_hit) + wrong * math.log(
            self.config.p_miss
        )
        self._best_disagreement = float(wrong.min()) / ant.size
        if self._best_disagreement > self.config.lost_disagreement_fraction:
            self._bad_sweeps += 1
        else:
            self._bad_sweeps = 0
        inject = (
            self._monitor.update(float(normalise_log_weights(self._log_w) @ np.exp(log_lik)))
            if pf.recovery
            else 0.0
        )
        if self._fixed or self._status is Status.LOST:
            for mean in self._lik:
                mean.update(float(log_lik.max()))
        if self.config.phase != "off" and phase_rad is not None:
            ph = self.phase_log_likelihood(ant, phase_rad, channel_mhz)
            if self.config.phase_when == "always" or self._fixed:
                self._log_w = self._log_w + self.config.phase_read_weight * log_lik + ph
            else:
                self._log_w = self._log_w + log_lik
        else:
            self._log_w = self._log_w + log_lik
        self._n_observations += 1
        if self._n_observations % pf.resample_interval == 0 and self._resampling_due():
            self._resample(inject)
        self._update_status()

    def _update_fused(
        self, ant: NDArray[np.intp], tx: FloatArray, rd: NDArray[np.bool_], t: float | None
    ) -> bool:
        """:meth:`update_observation` of an unchecked sweep as one compiled call
        (:func:`rfidloc.core.kernels.uhf_update`: the same counts, weights, resampling
        indices and status statistics, to rounding); False when the sweep is not applied
        (empty, or not moved), so the general path checks and skips it."""
        cfg = self.config
        pf = cfg.particles
        moved = self._since_update_d >= pf.update_min_d or self._since_update_a >= pf.update_min_a
        if ant.size == 0 or (self._n_observations > 0 and not moved):
            return False
        n = self._xy.shape[0]
        ws = self._workspace
        if ws is None or ws[0].shape[0] != n:
            rows = kernels.uhf_work_rows(self._kernel_model[7].size, self._kernel_model[6].size,
                                         len(cfg.antennas))  # fmt: skip
            ws = self._workspace = (
                np.empty((n, 2)), np.empty(n), np.empty(n), np.empty((rows, kernels.UHF_BLOCK)),
                np.empty(kernels.UHF_BLOCK, dtype=np.int64), np.empty(6),
            )  # fmt: skip
        xy_out, off_out, w, work, wrong, out = ws
        resample = (self._n_observations + 1) % pf.resample_interval == 0
        u0 = self._rng.random() if resample else 0.0
        assert self._kern is not None
        code = self._kern.uhf_update(
            self._xy, self._off, self._log_w, xy_out, off_out, w, work, wrong,
            *self._packed_model, ant, tx, rd,
            self._off if cfg.sensitivity_std_db > 0.0 else self._no_offset, resample, u0, out,
        )  # fmt: skip
        if code:
            if resample:  # the sweep is refused: the draw is taken back (PCG64)
                bits: Any = self._rng.bit_generator
                bits.advance(2**128 - 1)
            self._check_sweep(ant, tx, rd)  # raises the error
        self._t = t
        self._since_update_d = 0.0
        self._since_update_a = 0.0
        best, max_ll, spread, second, sep, mode_spread = out.tolist()
        self._best_disagreement = best / ant.size
        self._bad_sweeps = self._bad_sweeps + 1 if self._best_disagreement > (
            cfg.lost_disagreement_fraction) else 0  # fmt: skip
        if self._fixed or self._status is Status.LOST:
            for mean in self._lik:
                mean.update(max_ll)
        self._n_observations += 1
        if resample:
            self._workspace = (self._xy, self._off, *ws[2:])
            self._xy, self._off = xy_out, off_out
        self._modes = ModeSplit(second, sep, mode_spread)
        self._set_status(spread)
        return True

    def phase_log_likelihood(
        self,
        antenna: ArrayLike,
        phase_rad: ArrayLike,
        channel_mhz: ArrayLike | float | None = None,
        *,
        xy: ArrayLike | None = None,
        remember: bool = True,
    ) -> FloatArray:
        """log p(dphi | x) of P2 for every particle (or the positions ``xy``, (N, 2)),
        averaged over the antennas and channels with an earlier look; zeros when none has
        one. With ``remember`` the sweep's looks replace the earlier ones."""
        cfg = self.config
        pts = self._xy if xy is None else np.asarray(xy, dtype=float).reshape(-1, 2)
        ant = np.asarray(antenna, dtype=np.intp).ravel()
        phi = np.asarray(phase_rad, dtype=float).ravel()
        if phi.shape != ant.shape:
            raise ValueError(f"phase_rad has {phi.size} entries for {ant.size} attempts")
        default_mhz = cfg.frequency_hz / 1e6
        if channel_mhz is None:
            chan = np.full(ant.size, default_mhz)
        else:
            chan = np.broadcast_to(np.asarray(channel_mhz, dtype=float), ant.shape)
            chan = np.where(np.isfinite(chan), chan, default_mhz)
        ok = np.isfinite(phi)
        aperture = cfg.phase == "aperture"
        h2 = self._particle_cell_m2() if cfg.phase_particle_spacing else 0.0
        total = np.zeros(pts.shape[0])
        count = 0
        looks: dict[tuple[int, float], list[Look]] = {}
        eps = cfg.phase_outlier_share
        for a in np.unique(ant[ok]):
            mount = cfg.antennas[int(a)]
            dz2 = (cfg.tag_height_m - mount.height_m) ** 2
            for ch in np.unique(chan[ok & (ant == a)]):
                sel = ok & (ant == a) & (chan == ch)
                now = float(np.angle(np.mean(np.exp(1j * phi[sel]))))
                key = (int(a), float(ch))
                hist = self._looks.get(key, [])
                new = (now, mount.x_m, mount.y_m, 0.0)
                looks[key] = [*hist, new][-cfg.phase_window_looks :] if aperture else [new]
                if not hist:
                    continue
                lam = rf.SPEED_OF_LIGHT_M_S / (float(ch) * 1e6)
                if aperture:
                    ll = self._aperture_log_likelihood(pts, [*hist, new], dz2, lam, h2)
                    total += np.log(eps / (2.0 * math.pi) + (1.0 - eps) * np.exp(ll))
                    count += 1
                    continue
                before, px, py, travelled = hist[-1]
                nx, ny = pts[:, 0] - mount.x_m, pts[:, 1] - mount.y_m
                qx, qy = pts[:, 0] - px, pts[:, 1] - py
                d_now = np.sqrt(nx**2 + ny**2 + dz2)
                d_prev = np.sqrt(qx**2 + qy**2 + dz2)
                mu = 4.0 * math.pi * (d_now - d_prev) / lam
                s_d = cfg.phase_odometry_std_abs_m + cfg.phase_odometry_std_frac * travelled
                var = np.full(pts.shape[0], 2.0 * cfg.phase_noise_std_rad**2)
                var += cfg.phase_multipath_std_rad**2 + (4.0 * math.pi * s_d / lam) ** 2
                if h2 > 0.0:  # P3
                    g2 = (nx / d_now - qx / d_prev) ** 2 + (ny / d_now - qy / d_prev) ** 2
                    var += (4.0 * math.pi / lam) ** 2 * g2 * h2 / 12.0
                kappa = np.minimum(1.0 / var, 500.0)
                log_norm = -np.log(2.0 * math.pi * special.i0e(kappa))  # kappa - log 2 pi I0
                vm = np.exp(kappa * (np.cos(now - before - mu) - 1.0) + log_norm)
                total += np.log(eps / (2.0 * math.pi) + (1.0 - eps) * vm)
                count += 1
        if remember:
            self._looks.update(looks)
        return total / count if count else total

    def _aperture_log_likelihood(
        self, pts: FloatArray, window: list[Look], dz2: float, lam: float, h2: float
    ) -> FloatArray:
        """log p(phi_n | phi_1..n-1, x) of P4 for the window's last look, per position."""
        cfg = self.config
        k = 4.0 * math.pi / lam
        _, ax, ay, _ = window[-1]
        nx, ny = pts[:, 0] - ax, pts[:, 1] - ay
        d_now = np.sqrt(nx**2 + ny**2 + dz2)
        base = cfg.phase_noise_std_rad**2 + 0.5 * cfg.phase_multipath_std_rad**2
        s_prev = np.zeros(pts.shape[0], dtype=complex)
        for phi, px, py, tr in window[:-1]:
            qx, qy = pts[:, 0] - px, pts[:, 1] - py
            d_k = np.sqrt(qx**2 + qy**2 + dz2)
            s_d = cfg.phase_odometry_std_abs_m + cfg.phase_odometry_std_frac * tr
            var = np.full(pts.shape[0], base + (k * s_d) ** 2)
            if h2 > 0.0:  # P3 against the newest look
                g2 = (nx / d_now - qx / d_k) ** 2 + (ny / d_now - qy / d_k) ** 2
                var += k**2 * g2 * h2 / 12.0
            s_prev += np.minimum(1.0 / var, 500.0) * np.exp(1j * (phi - k * d_k))
        kappa_n = min(1.0 / (base + (k * cfg.phase_odometry_std_abs_m) ** 2), 500.0)
        s_all = s_prev + kappa_n * np.exp(1j * (window[-1][0] - k * d_now))
        return (
            _log_i0(np.abs(s_all))
            - _log_i0(np.abs(s_prev))
            - math.log(2.0 * math.pi)
            - float(_log_i0(np.array(kappa_n)))
        )

    def _particle_cell_m2(self) -> float:
        """``h^2`` of P3: the area of a uniform square with the cloud's covariance, per
        particle."""
        w = normalise_log_weights(self._log_w)
        _, cov = weighted_pose_stats(self._xy, None, w)
        det = float(np.linalg.det(cov[:2, :2]))
        return 12.0 * math.sqrt(max(det, 0.0)) / self._xy.shape[0]

    def _resampling_due(self) -> bool:
        frac = self.config.resample_min_ess_fraction
        if frac >= 1.0:
            return True
        w = normalise_log_weights(self._log_w)
        return effective_sample_size(w) < frac * w.size

    def _resample(self, inject_fraction: float) -> None:
        w = normalise_log_weights(self._log_w)
        pf = self.config.particles
        if pf.adaptive:
            idx = kld_resample(self._rng, w, self._xy, None, pf)
        else:
            idx = (
                low_variance_resample(self._rng, w, self._xy.shape[0])
                if self._kern is None
                else self._kern.low_variance_index(w, self._rng.random(), self._xy.shape[0])
            )
        xy, off = self._xy[idx], self._off[idx]
        n_new = round(inject_fraction * xy.shape[0])
        if n_new > 0:
            new = self._rng.choice(xy.shape[0], n_new, replace=False)
            xy[new] = self._uniform_particles(n_new)
            off[new] = self._prior_offsets(n_new)
        self._xy, self._off = xy, off
        self._log_w = np.zeros(xy.shape[0])

    # -- outputs -----------------------------------------------------------------------
    @property
    def n_particles(self) -> int:
        """Current particle count (varies only in the KLD variant)."""
        return int(self._xy.shape[0])

    def _spread_std_m(self, cov: FloatArray) -> float:
        return top_std(cov)

    def _update_status(self) -> None:
        """The status after an applied sweep, from the particles and the recent sweeps.

        Lost after ``lost_after_sweeps`` bad sweeps in a row, or, once converged, while even
        the belief's best particle explains the recent sweeps (:class:`RecentMean` of log
        eq. 2) ``lost_likelihood_ratio`` times less well than it did on average since the
        convergence: the reads no longer fit the belief; else
        ambiguous when a second cluster holds ``ambiguous_min_weight`` and lies
        ``ambiguous_min_separation`` (Ashman's D) from the main one, both tighter than
        ``converged_std_m`` (converged, but to more than one place); else converged while the
        cloud's largest positional std (sqrt of the top eigenvalue of cov_xy) is below
        ``converged_std_m``; initialising otherwise. The recent mean restarts at each
        convergence that follows a start or a loss.
        """
        w = normalise_log_weights(self._log_w)
        if self._kern is not None:
            cov = self._kern.xy_cov(self._xy, w)
        else:
            _, cov = weighted_pose_stats(self._xy, None, w)
        self._modes = mode_split(self._xy, w, self.config.cluster_cell_m, self._kern)
        self._set_status(self._spread_std_m(cov))

    def _set_status(self, spread_std_m: float) -> None:
        """:meth:`_update_status` from the cloud's spread and :attr:`_modes`."""
        cfg = self.config
        slow, fast = self._lik
        lik_lost = fast.spans and fast.mean - slow.mean < math.log(cfg.lost_likelihood_ratio)
        if self._bad_sweeps >= cfg.lost_after_sweeps or lik_lost:
            self._status, self._fixed = Status.LOST, False
        elif self._modes.ambiguous(
            cfg.ambiguous_min_weight, cfg.ambiguous_min_separation, cfg.converged_std_m
        ):
            self._status = Status.AMBIGUOUS
        elif spread_std_m < cfg.converged_std_m:
            if not self._fixed:
                self._lik = (RecentMean(cfg.lost_alpha_slow), RecentMean(cfg.lost_alpha_fast))
            self._status, self._fixed = Status.CONVERGED, True
        else:
            self._status = Status.INITIALISING

    @property
    def status(self) -> Status:
        """initialising / converged / ambiguous / lost after the latest applied sweep (see
        :meth:`_update_status`)."""
        return self._status

    def _model_cov(self, x: float, y: float) -> FloatArray:
        """The model's own error at (x, y) (``cov_of="estimate"``): std
        ``model_range_error_frac * r`` along the range (unit vector ``u``),
        ``model_bearing_error_rad * r`` across it (``v``): ``s_r^2 u u^T + s_b^2 v v^T``."""
        cfg = self.config
        r = math.hypot(x, y)
        ux, uy = (x / r, y / r) if r > 0.0 else (1.0, 0.0)
        sr2 = (cfg.model_range_error_frac * r) ** 2
        sb2 = (cfg.model_bearing_error_rad * r) ** 2
        c01 = sr2 * (ux * uy) + sb2 * -(uy * ux)
        return np.array(
            [[sr2 * (ux * ux) + sb2 * (uy * uy), c01, 0.0],
             [c01, sr2 * (uy * uy) + sb2 * (ux * ux), 0.0],
             [0.0, 0.0, 0.0]]
        )  # fmt: skip

    def estimate(self, point_estimate: Literal["mean", "best_cluster"] | None = None) -> Estimate:
        """Tag position in the robot frame with range and bearing; theta is None.

        Faithful: the weighted mean of all particles; ``best_cluster``: the weighted mean of
        AMCL's heaviest cluster (its covariance is reported then). ``point_estimate``
        overrides ``config.point_estimate`` for this call (to compare both on one run).
        With the compiled kernel the weights, mean, covariance and ESS are one call
        (:func:`rfidloc.core.kernels.uhf_estimate_stats`, equal to the NumPy reference to
        rounding); the best cluster's mean stays NumPy.
        """
        w: FloatArray | None = None
        if self._kern is not None:
            mx, my, cxx, cxy, cyy, ess = self._kern.uhf_estimate_stats(self._xy, self._log_w)
            cov = np.array([[cxx, cxy, 0.0], [cxy, cyy, 0.0], [0.0, 0.0, 0.0]])
            x, y = mx, my
        else:
            w = normalise_log_weights(self._log_w)
            mean, cov = weighted_pose_stats(self._xy, None, w)
            ess = effective_sample_size(w)
            x, y = float(mean[0]), float(mean[1])
        spread = self._spread_std_m(cov)
        if (point_estimate or self.config.point_estimate) == "best_cluster":
            w = normalise_log_weights(self._log_w) if w is None else w
            mask = best_cluster_mask(self._xy, w, self.config.cluster_cell_m)
            mean, cov = weighted_pose_stats(self._xy[mask], None, w[mask])
            x, y = float(mean[0]), float(mean[1])
        if self.config.cov_of == "estimate":
            cov = cov + self._model_cov(x, y)
        return Estimate(
            x=x,
            y=y,
            theta=None,
            cov=cov,
            status=self._status,
            range_m=math.hypot(x, y),
            bearing_rad=math.atan2(y, x),
            t=self._t,
            quality={
                "n_particles": float(self.n_particles),
                "ess": ess,
                "spread_std_m": spread,
                "best_disagreement": self._best_disagreement,
                "second_mode_weight": self._modes.second_weight,
                "mode_separation": self._modes.separation,
                "likelihood_ratio": math.exp(self._lik[1].mean - self._lik[0].mean)
                if self._lik[0].n
                else math.nan,
            },
        )

    def particles(self, max_n: int | None = None) -> tuple[FloatArray, None, FloatArray]:
        """Particle positions (N, 2), no heading, normalised weights (N,).

        With ``max_n`` smaller than N, an evenly strided subset (renormalised) is returned.
        """
        w = normalise_log_weights(self._log_w)
        xy = self._xy
        if max_n is not None and max_n < xy.shape[0]:
            idx = np.linspace(0, xy.shape[0] - 1, max(int(max_n), 1)).astype(np.intp)
            xy, w = xy[idx], w[idx] / np.sum(w[idx])
        return xy.copy(), None, w.copy()

    # -- persistence -------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """JSON-safe state; :meth:`restore` continues bit-exactly."""
        return {
            "kind": "uhf_tag_pf",
            "config": self.config.model_dump(mode="json"),
            "seed": self.seed,
            "xy": encode_array(self._xy),
            "log_w": encode_array(self._log_w),
            "threshold_offset_db": (
                encode_array(self._off) if self.config.sensitivity_std_db > 0.0 else None
            ),
            "rng": rng_state(self._rng),
            "n_observations": self._n_observations,
            "since_update_d": self._since_update_d,
            "since_update_a": self._since_update_a,
            "bad_sweeps": self._bad_sweeps,
            "best_disagreement": (
                None if math.isnan(self._best_disagreement) else self._best_disagreement
            ),
            "t": self._t,
            "w_slow": self._monitor.w_slow,
            "w_fast": self._monitor.w_fast,
            "status": str(self._status),
            "fixed": self._fixed,
            "likelihood": [[m.n, m.mean] for m in self._lik],
            "modes": [self._modes.second_weight, self._modes.separation, self._modes.spread],
            "phase_looks": [
                [a, ch, *look] for (a, ch), hist in self._looks.items() for look in hist
            ],
        }

    @classmethod
    def restore(cls, snap: dict[str, Any]) -> Self:
        """Rebuild a filter from :meth:`snapshot`."""
        obj = cls(UhfTagFilterConfig.model_validate(snap["config"]), snap["seed"])
        obj._xy = decode_array(snap["xy"])
        obj._log_w = decode_array(snap["log_w"])
        off = snap.get("threshold_offset_db")
        obj._off = decode_array(off) if off is not None else np.zeros(obj._xy.shape[0])
        obj._rng = rng_from_state(snap["rng"])
        obj._n_observations = int(snap["n_observations"])
        obj._since_update_d = float(snap["since_update_d"])
        obj._since_update_a = float(snap["since_update_a"])
        obj._bad_sweeps = int(snap["bad_sweeps"])
        bd = snap["best_disagreement"]
        obj._best_disagreement = math.nan if bd is None else float(bd)
        obj._t = snap["t"]
        obj._monitor.w_slow = float(snap["w_slow"])
        obj._monitor.w_fast = float(snap["w_fast"])
        if "status" in snap:  # snapshots written before statuses were kept: recomputed
            obj._status = Status(snap["status"])
            obj._fixed = bool(snap["fixed"])
            for m, (n, mean) in zip(obj._lik, snap["likelihood"], strict=True):
                m.n, m.mean = int(n), float(mean)
            obj._modes = ModeSplit(*(float(v) for v in snap["modes"]))
        elif obj._n_observations:
            obj._update_status()
        obj._looks = {}
        for a, ch, phi, x, y, tr in snap.get("phase_looks", []):
            look = (float(phi), float(x), float(y), float(tr))
            obj._looks.setdefault((int(a), float(ch)), []).append(look)
        return obj


def warm_kernels(config: UhfTagFilterConfig) -> None:
    """Call every compiled kernel a filter of ``config`` can call
    (``kernels.ESTIMATOR_KERNELS["uhf_tag_pf"]``) once on throwaway filters, with the live
    sweep's argument types, so each is compiled (or loaded from numba's cache) now and not
    inside a live sweep: the fused update and the general one (the path of a sweep with
    phases, or of a variant the fused one does not cover) with its resampling."""
    if not config.compiled:
        return
    sweep = (np.array([0, 0], dtype=np.intp), np.array([15.0, 30.0]), np.array([False, True]))
    for fused in (True, False):
        f = UhfTagFilter(config, seed=0)
        f._fused = f._fused and fused
        f.update_observation(*sweep)
        if not fused and not config.particles.adaptive:
            f._resample(0.0)
        f.update_motion(0.0, 0.0, 0.01)
        f.estimate()
