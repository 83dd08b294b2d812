"""Phase-based localisation of a tag from an antenna moving along a known path.

The antenna (on a robot with odometry, or a carriage on a known track) reads the tag at many
positions ``a_m`` (its *apertures*, dead-reckoned from odometry). The reader reports the
backscatter phase of every read, which follows the round-trip model (Nikitin et al., "Phase
based spatial identification of UHF RFID tags", IEEE RFID 2010, eq. 1; Miesen et al.,
"Holographic localization of passive UHF RFID transponders", IEEE RFID 2011, eq. 3)::

    phi = (4 pi d / lambda_ch + c_ch) mod 2 pi + n,    d = |p - a_m|             (1)

with ``p`` the tag position, ``lambda_ch`` the carrier wavelength of the read's channel,
``c_ch`` an offset per tag, antenna port and channel (reader, cable, antenna and tag
response), and ``n`` von Mises noise of concentration ``kappa``. The log-likelihood of the
reads is (von Mises)::

    l(p, c) = kappa sum_ch sum_k cos(phi_k - 4 pi d_k / lambda_ch - c_ch)         (2)

Unknown offsets are profiled out (maximised over ``c_ch`` in closed form), which gives the
coherent (holographic) sum of Miesen et al. eq. 6, one per channel, summed over channels::

    l(p) = kappa sum_ch |H_ch(p)|,  H_ch(p) = sum_m w_m u_ch,m exp(-j 4 pi d_m / lambda_ch) (3)

A calibrated offset table (a reader's ``phase_offsets_rad``, fitted per antenna port and
channel by ``rfidloc calibrate``) leaves one unknown constant per tag and antenna, ``c_ch =
o_ch + c_tag`` (tags differ: their chips and antennas add their own phase), so the channels
with a calibrated ``o_ch`` add coherently before the one constant is profiled out::

    l(p) = kappa |sum_ch exp(-j o_ch) H_ch(p)|  (+ eq. 3's terms of the other channels) (4)

**Sufficient statistics, bounded memory.** All reads at one aperture share ``d_m``, so only
the phasor sum ``Z_ch,m = sum exp(j phi_k)`` of each (aperture, channel) is kept, never the
reads; ``u_ch,m = Z_ch,m / |Z_ch,m|`` is its direction. At most ``max_apertures`` apertures
are kept (the oldest is dropped). **Observation unit.** What limits the fit on real
recordings is not the read noise (a few hundredths of a radian) but the model's mismatch
(multipath, coupling, antenna and tag phase patterns), which all reads at one aperture and
all channels of a few MHz share. So one aperture is one observation: ``w_m`` splits weight 1
over the channels read there, and ``kappa`` is fitted at run time from the residuals at the
peak: the mean resultant length ``R = sum_ch |H_ch(p_hat)| / M`` gives ``kappa = A1^-1(R)``
(Best & Fisher's approximation, Mardia & Jupp 2000, sec. 5.3.1, eq. 5.3.7), scaled by the
effective share of independent apertures of an AR(1) residual sequence, ``(1 - rho) /
(1 + rho)`` with ``rho`` the lag-1 autocorrelation of the per-aperture residual phases.

**Search.** ``l(p)`` is evaluated on a grid of step ``lambda / 8`` over the half-plane in
front of the antenna (the side its boresight faces, averaged over the apertures, from
``min_range_m`` to ``max_range_m`` off the aperture line and ``max_range_m`` beyond its
ends): a straight path cannot tell a tag from its mirror image about the path, so the side
behind the antenna is ruled out by assumption. The best cell is refined on a grid 8 times
finer. The posterior ``exp(l(p) - l(p_hat))`` (uniform prior over the search region) on a
local grid around the peak gives the covariance (its second moment about ``p_hat``); on
the search grid, the posterior mass farther than 3 standard deviations from the peak (the
covariance widened by the grid step) says whether a second peak competes.

**Model-error floor.** The fit absorbs a mismatch smooth along the path into its position
and offsets, so the residuals it leaves (and ``kappa``) understate it, and no amount of
apertures averages it down. As fixed_tag's ``sigma_sys``, a floor ``sigma_sys = 4 pi
model_error_m / lambda`` (the path-length tolerance of the model: the phase centres of the
reader's and tag's antennas) is added to the phase error of the track as a whole: a
mismatch of rms ``sigma_sys`` shaped like the fit's own gradient (the worst case) shifts the
peak with the covariance ``M kappa_eff sigma_sys^2`` times the posterior's (Laplace limit,
where the posterior's precision is ``kappa_eff`` times the gradients' sum of squares), so::

    Cov = (1 + M kappa_eff sigma_sys^2) Cov_posterior  (+ the block jackknife's)        (5)

**Sandwich concentration** (``concentration: sandwich``, a variant). The AR(1) discount
assumes the residuals' shape; real ones (multipath: a few tenths of a radian, with jumps
near fades) make ``kappa_eff`` so small that the posterior spreads over the whole search
region. The variant instead tempers the likelihood to the sandwich covariance of the peak
(Chandler & Bate 2007, magnitude adjustment), from per-aperture residuals ``r_m`` and
centred phase gradients ``g_m``::

    kappa_eff = 2 / tr(A^-1 B),  A = sum cos(r_m) g_m g_m^T,
    B = sum_l k_l sum_m sin(r_m) sin(r_m+l) g_m g_m+l^T                            (6)

(Newey & West 1987, Bartlett weights ``k_l``; Andrews 1991's AR(1) bandwidth), then eq. 5
and the jackknife as in the default. With the phase steps of eq. 8, the same over the
apertures that end a step, ``r_m`` their steps' residual and ``g_m`` the gradient of their
step phase.

**Minimum-phase multipath correction** (``multipath: minimum_phase``, a variant). With a
direct path stronger than the rest, the round-trip channel ``h = h_d (1 + sum a_i
exp(j psi_i))`` has ``ln(1 + ...)`` analytic in the paths' phases, so its log-amplitude and
its phase error are a Hilbert pair (the minimum-phase relation, Bode's gain-phase
relation in discrete form; Oppenheim & Schafer, Discrete-Time Signal Processing, the
chapter on discrete Hilbert transforms): the RSSI, which the round-trip model ignores,
states the multipath phase. Per aperture ``m`` (in their order along the path), with ``A_m = 0.5 ln
P_m`` the log-amplitude of the mean linear power of its reads and ``T`` a quadratic in the
along-path coordinate (the direct path's smooth trend), the transform taken over the
record extended by its mirror image (the FFT's transform wraps the record; the mirror
removes the jump at its ends)::

    e_m = s Hilbert[A - T]_m,   phi_m -> phi_m - e_m,   s = sign(sum_m r_m Hilbert[A - T]_m)  (7)

with unit gain (the relation's own; nothing is fitted) and the sign ``s`` (whether the
excess path grows or shrinks along the path, which the amplitude cannot tell) from the
residuals ``r_m`` of the uncorrected fit: the sign under which the predicted error points
along them. The corrected phasors are solved again as in the default (grid, floor,
jackknife).

**Phase steps** (``phase_model: steps``, a variant). The residuals of eq. 1 at the true
position are smooth along the path (lag-1 autocorrelation 0.77-0.95 on real tracks): close to
a random walk, whose efficient likelihood is that of its increments, not of its levels. So
the variant fits the phase *steps* between successive apertures that read a channel (the
offset ``c_ch`` cancels in each step, so nothing is profiled), ``q_s = u_ch,m conj(u_ch,m')``
with ``m'`` the previous aperture with a read of that channel::

    l(p) = kappa sum_s w_s Re[q_s exp(-j 4 pi (d_m - d_m') / lambda_ch)]              (8)

(``w_s`` splits weight 1 over the steps that end at one aperture; ``kappa`` from the steps'
mean resultant length and their own lag-1 autocorrelation, as in the default). A smooth
mismatch shaped like a position shift is a position shift in either model, so the floor is
eq. 5's in its Laplace form, added: ``sigma_sys^2 M (sum_m g_m g_m^T)^-1`` with ``g_m`` the
centred gradients of the round-trip phase at the apertures; the jackknife as in the default.

The block jackknife (``covariance: block_jackknife``, the default) adds the spread of the
fit over delete-one-block fits (Kunsch 1989): a fit that moves when part of the track is
left out is told so. The ambiguity test keeps the posterior's own mass.

**Status.** ``initialising`` while the apertures span less than ``min_extent_m`` or fewer
than ``min_apertures`` exist, or while the covariance's largest standard deviation exceeds
``converged_std_m``; ``ambiguous`` when more than ``ambiguous_mass`` of the posterior lies
away from the peak; else ``converged``.
"""

from __future__ import annotations

import math
from typing import Any, Literal, Self

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import signal

from rfidloc.core import kernels
from rfidloc.core.types import Estimate, FloatArray, Status, decode_array, encode_array

C_M_S = 299_792_458.0
TWO_PI = 2.0 * math.pi
ComplexArray = NDArray[np.complex128]


class PhaseTrackConfig(BaseModel):
    """Settings of :class:`PhaseTagLocator` (physically motivated defaults)."""

    model_config = ConfigDict(extra="forbid")

    frequency_hz: float = Field(
        default=915e6, gt=0, description="carrier of reads that carry no channel"
    )
    antennas: list[dict[str, float]] = Field(
        default_factory=lambda: [{"x_m": 0.0, "y_m": 0.0, "azimuth_rad": 0.0}],
        description="antenna mounts on the robot (x_m, y_m, azimuth_rad), by index",
    )
    phase_offsets_rad: dict[str, dict[str, float]] = Field(
        default_factory=dict,
        description="calibrated offsets o_ch by antenna index and channel MHz (eq. 4); "
        "channels without one are profiled out one by one (eq. 3)",
    )
    use_phase_offsets: bool = Field(
        default=True,
        description="use phase_offsets_rad (eq. 4); off: every channel profiled out (eq. 3)",
    )
    aperture_merge_m: float = Field(
        default=0.005,
        ge=0,
        description="reads within this of the last aperture join it (a 16th of lambda/4: "
        "the round-trip phase moves by about 0.2 rad)",
    )
    max_apertures: int = Field(default=200, ge=3, description="apertures kept (oldest dropped)")
    min_apertures: int = Field(default=5, ge=3)
    min_extent_m: float = Field(
        default=0.33,
        ge=0,
        description="aperture span needed before converging (about one wavelength)",
    )
    min_range_m: float = Field(default=0.05, gt=0, description="search: nearest to the path")
    max_range_m: float = Field(
        default=3.0, gt=0, description="search: farthest from the path (passive UHF range)"
    )
    converged_std_m: float = Field(
        default=0.25, gt=0, description="largest standard deviation of a converged pose"
    )
    ambiguous_mass: float = Field(
        default=0.05, gt=0, lt=1, description="posterior mass away from the peak: ambiguous"
    )
    kappa_max: float = Field(
        default=400.0, gt=0, description="cap of the fitted concentration (0.05 rad)"
    )
    model_error_m: float = Field(
        default=0.01,
        ge=0,
        description="path-length tolerance of the round-trip model (phase centres of the "
        "reader's and the tag's antennas, a fraction of their sizes): a phase error "
        "sigma_sys = 4 pi model_error_m / lambda smooth along the path, which does not "
        "average down over apertures (eq. 5); 0: the apertures' own residuals alone",
    )
    covariance: Literal["posterior", "block_jackknife"] = Field(
        default="block_jackknife",
        description="posterior: the grid posterior's second moment; block_jackknife: plus "
        "the delete-one-block jackknife covariance of the fit (model mismatch)",
    )
    concentration: Literal["ar1", "sandwich"] = Field(
        default="ar1",
        description="the posterior's concentration: ar1, kappa from the residuals' mean "
        "resultant length discounted by their lag-1 autocorrelation; sandwich, the "
        "likelihood tempered to the sandwich covariance of the fit's residuals (eq. 6)",
    )
    jackknife_blocks: int = Field(
        default=5, ge=3, description="contiguous aperture blocks of the jackknife"
    )
    update_min_d_m: float = Field(
        default=0.05,
        ge=0,
        description="the feeder re-solves a tag after the antenna moved this far (AMCL's "
        "update_min_d)",
    )
    rigid_bodies: list[dict[str, list[float]]] = Field(
        default_factory=list,
        description="tags fixed to one rigid body of known layout and orientation: per "
        "body, EPC -> [x, y] offset in the frame the apertures are dead-reckoned in (the "
        "rigid variant locates them jointly, eq. R1 of phase_track_rigid)",
    )
    rigid: bool = Field(
        default=False,
        description="locate the tags of each of rigid_bodies jointly (the rigid variant)",
    )
    multipath: Literal["none", "minimum_phase"] = Field(
        default="none",
        description="none: the round-trip model alone; minimum_phase: each aperture's phase "
        "corrected by the multipath phase its RSSI implies (eq. 7: a dominant direct path "
        "makes log-amplitude and phase a Hilbert pair), its sign chosen from the fit",
    )
    phase_model: Literal["levels", "steps"] = Field(
        default="levels",
        description="levels: the phase of every aperture against eq. 1, one offset per "
        "channel profiled out (eq. 3); steps: the phase steps between successive apertures "
        "(eq. 8: a mismatch that is close to a random walk along the path, its increments "
        "fitted; the offsets cancel)",
    )
    kernel: Literal["numpy", "numba"] = Field(
        default="numba",
        description="how eqs. 3-4 are summed: numpy, the reference array operations; numba, "
        "the same sums compiled into one loop over the points, the phasors of successive "
        "channels by recurrence (rfidloc.core.kernels.holo_sum; equal to the last bits)",
    )

    @model_validator(mode="after")
    def _check_kernel(self) -> Self:
        if self.kernel == "numba" and not kernels.numba_available():
            raise ValueError(kernels.NEEDS_NUMBA)
        return self


def compose(
    pose: tuple[float, float, float], dx: float, dy: float, dtheta: float
) -> tuple[float, float, float]:
    """Dead reckoning: ``pose`` moved by odometry (dx, dy in its own frame, then dtheta)."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    th2 = math.atan2(math.sin(th + dtheta), math.cos(th + dtheta))
    return (x + c * dx - s * dy, y + s * dx + c * dy, th2)


def antenna_pose(
    robot: tuple[float, float, float], mount: dict[str, float]
) -> tuple[float, float, float]:
    """World pose (x, y, boresight heading) of an antenna mounted on the robot."""
    x, y, th = robot
    c, s = math.cos(th), math.sin(th)
    mx, my = float(mount.get("x_m", 0.0)), float(mount.get("y_m", 0.0))
    return (x + c * mx - s * my, y + s * mx + c * my, th + float(mount.get("azimuth_rad", 0.0)))


def pose_status(cfg: PhaseTrackConfig, *, ready: bool, away: float, sd: float) -> Status:
    """The status of a fit: ``initialising`` until the aperture is ``ready`` (enough looks
    over enough track), ``ambiguous`` with more than ``ambiguous_mass`` of the posterior away
    from the peak, ``converged`` once its largest std is under ``converged_std_m``."""
    if not ready:
        return Status.INITIALISING
    if away > cfg.ambiguous_mass:
        return Status.AMBIGUOUS
    if sd > cfg.converged_std_m:
        return Status.INITIALISING
    return Status.CONVERGED


def floor_cov(gram: FloatArray, m: int, sigma_sys: float, cfg: PhaseTrackConfig) -> FloatArray:
    """``sigma_sys^2 m gram^-1`` (eq. 8's floor), the search region's spread when ``gram``
    is singular (an aperture too short to fix the position)."""
    if float(np.linalg.eigvalsh(gram).min()) <= 1e-12 * max(float(np.trace(gram)), 1e-300):
        return cfg.max_range_m**2 * np.eye(2)
    out: FloatArray = np.asarray(sigma_sys**2 * m * np.linalg.inv(gram), dtype=np.float64)
    return out


def kappa_from_r(r: float) -> float:
    """``A1^-1(R)``: the von Mises concentration of mean resultant length ``R`` (Best &
    Fisher's approximation; Mardia & Jupp 2000, eq. 5.3.7)."""
    r = min(max(r, 0.0), 1.0 - 1e-9)
    if r < 0.53:
        return 2.0 * r + r**3 + 5.0 * r**5 / 6.0
    if r < 0.85:
        return -0.4 + 1.39 * r + 0.43 / (1.0 - r)
    return 1.0 / (r**3 - 4.0 * r**2 + 3.0 * r)


class PhaseTagLocator:
    """One tag: apertures (antenna poses), phasor sums per (aperture, channel key), the fit.

    Channel keys are ``(antenna index, channel MHz)``; the offset ``c_ch`` is per key.
    Deterministic (no random draws); ``seed`` is kept for the estimator protocol.
    """

    def __init__(self, config: PhaseTrackConfig, seed: int = 0) -> None:
        self.config = config
        self.seed = seed
        self._ap = np.zeros((0, 4))  # x, y, heading, antenna index
        self._z = np.zeros((0, 0), dtype=np.complex128)  # (apertures, keys) phasor sums
        self._n = np.zeros((0, 0))  # read counts
        self._pw = np.zeros((0, 2))  # per aperture: sum of linear RSSI power (mW), reads
        self._mp = np.zeros(0)  # per aperture: the multipath phase subtracted (eq. 7)
        self._keys: list[tuple[int, float]] = []
        self._key_index: dict[tuple[int, float], int] = {}
        self._t: float | None = None
        self._reads = 0
        self._result: tuple[float, float, FloatArray, Status, dict[str, float]] | None = None
        self._dirty = True
        self._cache: dict[str, Any] = {}  # _terms and the kernel's arrays, until new reads
        self._kern = kernels.compiled() if config.kernel == "numba" else None

    # ------------------------------------------------------------ data

    @property
    def n_apertures(self) -> int:
        """Apertures kept."""
        return int(self._ap.shape[0])

    @property
    def reads(self) -> int:
        """Reads added (with a phase)."""
        return self._reads

    def add_reads(
        self,
        antenna: tuple[float, float, float],
        antenna_index: int,
        channel_mhz: float,
        phases_rad: list[float],
        counts: list[int] | None = None,
        t: float | None = None,
        rssi_dbm: list[float] | None = None,
    ) -> None:
        """Reads of one channel at the antenna pose ``antenna`` (x, y, heading, world);
        ``rssi_dbm`` (one per read, optional) feeds the ``minimum_phase`` correction."""
        if not phases_rad:
            return
        zr = zi = n = 0.0  # the phasor sum in scalars: a round carries a read or a few
        for i, phi in enumerate(phases_rad):
            w = 1.0 if counts is None else float(counts[i])
            zr += w * math.cos(phi)
            zi += w * math.sin(phi)
            n += w
        m = self._aperture(antenna, antenna_index)
        k = self._key(antenna_index, channel_mhz)
        self._z[m, k] += complex(zr, zi)
        self._n[m, k] += n
        self._mp = np.zeros(0)  # eq. 7 is redone at the next solve
        if rssi_dbm is not None:
            for i, r in enumerate(rssi_dbm):
                if r is not None and math.isfinite(r):
                    w = 1.0 if counts is None else float(counts[i])
                    self._pw[m] += (w * 10.0 ** (float(r) / 10.0), w)
        self._reads += len(phases_rad)
        if t is not None:
            self._t = t if self._t is None else max(self._t, t)
        self._dirty = True
        self._cache.clear()

    def _aperture(self, pose: tuple[float, float, float], index: int) -> int:
        m = self._ap.shape[0]
        if m:
            x, y, _, last = self._ap[-1].tolist()
            if (
                int(last) == index
                and math.hypot(pose[0] - x, pose[1] - y) <= self.config.aperture_merge_m
            ):
                return m - 1
        row = np.array([[pose[0], pose[1], pose[2], float(index)]])
        self._ap = np.vstack([self._ap, row])
        self._z = np.vstack([self._z, np.zeros((1, len(self._keys)), dtype=np.complex128)])
        self._n = np.vstack([self._n, np.zeros((1, len(self._keys)))])
        self._pw = np.vstack([self._pw, np.zeros((1, 2))])
        if self.n_apertures > self.config.max_apertures:
            self._ap, self._z, self._n = self._ap[1:], self._z[1:], self._n[1:]
            self._pw = self._pw[1:]
            used = self._n.sum(axis=0) > 0
            if not used.all():
                self._keys = [k for k, u in zip(self._keys, used, strict=True) if u]
                self._key_index = {k: i for i, k in enumerate(self._keys)}
                self._z, self._n = self._z[:, used], self._n[:, used]
        return self.n_apertures - 1

    def _key(self, antenna_index: int, channel_mhz: float) -> int:
        key = (antenna_index, round(float(channel_mhz), 6))
        k = self._key_index.get(key)
        if k is not None:
            return k
        self._key_index[key] = len(self._keys)
        self._keys.append(key)
        self._z = np.hstack([self._z, np.zeros((self.n_apertures, 1), dtype=np.complex128)])
        self._n = np.hstack([self._n, np.zeros((self.n_apertures, 1))])
        return len(self._keys) - 1

    # ------------------------------------------------------------ model

    def _terms(self) -> tuple[FloatArray, ComplexArray, FloatArray, list[complex | None]]:
        """(apertures xy (M, 2), weighted unit phasors w_m u_ch,m (M, K), wavenumbers
        4 pi f / c per key (K,), known offset phasor exp(-j c) per key or None)."""
        if "terms" not in self._cache:
            self._cache["terms"] = self._make_terms()
        terms: tuple[FloatArray, ComplexArray, FloatArray, list[complex | None]]
        terms = self._cache["terms"]
        return terms

    def _make_terms(self) -> tuple[FloatArray, ComplexArray, FloatArray, list[complex | None]]:
        n = self._n
        read = n > 0
        per_ap = read.sum(axis=1, keepdims=True)
        w = np.where(read, 1.0 / np.maximum(per_ap, 1), 0.0)
        mag = np.abs(self._z)
        u = np.where(mag > 0, self._z / np.where(mag > 0, mag, 1.0), 0.0)
        if self._mp.shape[0] == u.shape[0]:
            u = u * np.exp(-1j * self._mp)[:, None]  # eq. 7
        beta = np.array([4.0 * math.pi * f * 1e6 / C_M_S for _, f in self._keys])
        known: list[complex | None] = []
        tables = self.config.phase_offsets_rad if self.config.use_phase_offsets else {}
        for ant, f in self._keys:
            table = tables.get(str(ant), {})
            off = _lookup(table, f)
            known.append(None if off is None else complex(np.exp(-1j * off)))
        return self._ap[:, :2], (w * u).astype(np.complex128), beta, known

    def _loglik_sum(self, pts: FloatArray, keep: NDArray[np.bool_] | None = None) -> FloatArray:
        """``sum_ch |H_ch(p)|`` (eq. 3; eq. 4 for keys with a known offset) at points (G, 2),
        over the apertures ``keep`` (all by default); eq. 8 with ``phase_model: steps``."""
        if self.config.phase_model == "steps":
            return self._loglik_steps(pts, keep)
        if self._kern is not None:
            return self._loglik_sum_compiled(pts, keep)
        xy, wu, beta, known = self._terms()
        if keep is not None:
            xy, wu = xy[keep], wu[keep]
        d = np.hypot(pts[:, None, 0] - xy[None, :, 0], pts[:, None, 1] - xy[None, :, 1])
        total = np.zeros(pts.shape[0])
        common: dict[int, ComplexArray] = {}
        for k in range(len(beta)):
            col = wu[:, k]
            used = col != 0
            if not used.any():
                continue
            h = np.exp(-1j * beta[k] * d[:, used]) @ col[used]
            off = known[k]
            if off is None:
                total += np.abs(h)
            else:
                ant = self._keys[k][0]
                common[ant] = common.get(ant, np.zeros(pts.shape[0], np.complex128)) + off * h
        for h in common.values():
            total += np.abs(h)
        return total

    def _kernel_arrays(self) -> dict[str, Any]:
        """The arguments of :func:`rfidloc.core.kernels.holo_sum` but the points: keys in
        order of frequency (whole Hz, as keys are rounded), the distinct steps between
        neighbours, each known offset's antenna group in order of first appearance."""
        if "kernel" in self._cache:
            out: dict[str, Any] = self._cache["kernel"]
            return out
        xy, wu, beta, known = self._terms()
        hz = np.array([round(f * 1e6) for _, f in self._keys], dtype=np.int64)
        order = np.argsort(hz, kind="stable")
        gaps = np.diff(hz[order])
        steps, step_of = np.unique(gaps, return_inverse=True)
        groups: dict[int, int] = {}
        group = np.full(len(self._keys), -1, dtype=np.int64)
        off = np.zeros(len(self._keys), dtype=np.complex128)
        for k, off_k in enumerate(known):
            if off_k is not None:
                group[k] = groups.setdefault(self._keys[k][0], len(groups))
                off[k] = off_k
        out = {
            "xy": np.ascontiguousarray(xy),
            "wu_re": np.ascontiguousarray(wu.real),
            "wu_im": np.ascontiguousarray(wu.imag),
            "beta0": float(beta[order[0]]),
            "step_of": np.concatenate([[0], step_of]).astype(np.int64),
            "dbeta": 4.0 * math.pi * steps.astype(float) / C_M_S,
            "order": order.astype(np.int64),
            "group": group,
            "off_re": off.real.copy(),
            "off_im": off.imag.copy(),
            "n_groups": len(groups),
        }
        self._cache["kernel"] = out
        return out

    def _steps(self) -> tuple[NDArray[np.intp], NDArray[np.intp], FloatArray, ComplexArray]:
        """Eq. 8's terms: per step, its aperture ``m``, the previous aperture ``m'`` with a
        read of the same key, the key's wavenumber and ``w_s q_s`` (cached until new reads)."""
        if "steps" not in self._cache:
            mag = np.abs(self._z)
            u = np.where(mag > 0, self._z / np.where(mag > 0, mag, 1.0), 0.0)
            if self._mp.shape[0] == u.shape[0]:
                u = u * np.exp(-1j * self._mp)[:, None]  # eq. 7
            cur, prev, beta, q = [], [], [], []
            for k, (_, f) in enumerate(self._keys):
                idx = np.flatnonzero(self._n[:, k] > 0)
                if idx.size >= 2:
                    cur.append(idx[1:])
                    prev.append(idx[:-1])
                    beta.append(np.full(idx.size - 1, 4.0 * math.pi * f * 1e6 / C_M_S))
                    q.append(u[idx[1:], k] * np.conj(u[idx[:-1], k]))
            if cur:
                c, pr = np.concatenate(cur), np.concatenate(prev)
                b, qq = np.concatenate(beta), np.concatenate(q)
            else:
                c = pr = np.zeros(0, dtype=np.intp)
                b, qq = np.zeros(0), np.zeros(0, dtype=np.complex128)
            per = np.bincount(c, minlength=self.n_apertures)
            w = 1.0 / np.maximum(per[c], 1)
            self._cache["steps"] = (c, pr, b, (w * qq).astype(np.complex128))
        out: tuple[NDArray[np.intp], NDArray[np.intp], FloatArray, ComplexArray]
        out = self._cache["steps"]
        return out

    def _loglik_steps(self, pts: FloatArray, keep: NDArray[np.bool_] | None = None) -> FloatArray:
        """Eq. 8 (without ``kappa``) at points (G, 2), over the steps whose two apertures
        are both in ``keep`` (all by default)."""
        cur, prev, beta, wq = self._steps()
        if keep is not None:
            used = keep[cur] & keep[prev]
            cur, prev, beta, wq = cur[used], prev[used], beta[used], wq[used]
        xy = self._ap[:, :2]
        total = np.zeros(pts.shape[0])
        for a in range(0, pts.shape[0], 1024):
            p = pts[a : a + 1024]
            d = np.hypot(p[:, None, 0] - xy[None, :, 0], p[:, None, 1] - xy[None, :, 1])
            ph = beta[None, :] * (d[:, cur] - d[:, prev])
            total[a : a + 1024] = np.cos(ph) @ wq.real + np.sin(ph) @ wq.imag
        return total

    def _step_residuals(self, p: FloatArray) -> FloatArray:
        """Per aperture that ends a step, in order, the residual phase of its steps at ``p``."""
        cur, prev, beta, wq = self._steps()
        xy = self._ap[:, :2]
        d = np.hypot(p[0] - xy[:, 0], p[1] - xy[:, 1])
        h = np.zeros(self.n_apertures, dtype=np.complex128)
        np.add.at(h, cur, wq * np.exp(-1j * beta * (d[cur] - d[prev])))
        return np.angle(h[np.unique(cur)])

    def gradient_gram(self, p: FloatArray) -> FloatArray:
        """``sum_m g_m g_m^T``: the centred gradients ``g_m`` of the round-trip phase of the
        apertures at ``p`` (the offsets profiled out), eq. 8's floor."""
        xy = self._ap[:, :2]
        beta = 4.0 * math.pi / self._wavelength()
        diff = p[None, :] - xy
        g = beta * diff / np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-9)[:, None]
        g = g - g.mean(axis=0)
        out: FloatArray = g.T @ g
        return out

    def _floor_cov(self, p: FloatArray, sigma_sys: float) -> FloatArray:
        """Eq. 5's floor in its Laplace form, for eq. 8: ``sigma_sys^2 M (sum_m g_m
        g_m^T)^-1`` (the position shift whose phase change along the path has rms
        ``sigma_sys``)."""
        return floor_cov(self.gradient_gram(p), self.n_apertures, sigma_sys, self.config)

    def _loglik_sum_compiled(
        self, pts: FloatArray, keep: NDArray[np.bool_] | None = None
    ) -> FloatArray:
        """:meth:`_loglik_sum` by the compiled kernel (``kernel: numba``)."""
        assert self._kern is not None
        a = dict(self._kernel_arrays())
        if keep is not None:
            for name in ("xy", "wu_re", "wu_im"):
                a[name] = np.ascontiguousarray(a[name][keep])
        pts = np.ascontiguousarray(pts, dtype=float)
        out: FloatArray = self._kern.holo_sum(
            pts,
            a["xy"],
            a["wu_re"],
            a["wu_im"],
            a["beta0"],
            a["step_of"],
            a["dbeta"],
            a["order"],
            a["group"],
            a["off_re"],
            a["off_im"],
            a["n_groups"],
        )
        return out

    def _residuals(self, p: FloatArray) -> FloatArray:
        """Per-aperture residual phase at ``p`` (channels combined, offsets at their fit)."""
        xy, wu, beta, known = self._terms()
        d = np.hypot(p[0] - xy[:, 0], p[1] - xy[:, 1])
        rot = wu * np.exp(-1j * beta[None, :] * d[:, None])
        h = rot.sum(axis=0)
        common: dict[int, complex] = {}
        for k, off_k in enumerate(known):
            if off_k is not None:
                ant = self._keys[k][0]
                common[ant] = common.get(ant, 0j) + off_k * complex(h[k])
        off = np.empty(len(beta), dtype=np.complex128)
        for k, off_k in enumerate(known):
            if off_k is None:
                off[k] = np.exp(-1j * np.angle(h[k]))
            else:
                off[k] = off_k * np.exp(-1j * np.angle(common[self._keys[k][0]]))
        return np.angle((rot * off[None, :]).sum(axis=1))

    # ------------------------------------------------------------ solve

    def _frame(self) -> tuple[FloatArray, FloatArray, FloatArray, float, float]:
        """Search frame: origin, along-path unit u, front unit v, path span (s_min, s_max)."""
        xy = self._ap[:, :2]
        origin = xy.mean(axis=0)
        head = self._ap[:, 2]
        bore = np.array([np.cos(head).mean(), np.sin(head).mean()])
        if xy.shape[0] >= 2 and np.ptp(xy, axis=0).max() > 1e-9:
            _, _, vt = np.linalg.svd(xy - origin)
            u = vt[0]
        else:
            u = np.array([-bore[1], bore[0]])
        v = np.array([-u[1], u[0]])
        if float(v @ bore) < 0:
            v = -v
        s = (xy - origin) @ u
        return origin, u, v, float(s.min()), float(s.max())

    def _wavelength(self) -> float:
        f = max((f for _, f in self._keys), default=self.config.frequency_hz / 1e6)
        return C_M_S / (f * 1e6)

    def _solve(self) -> tuple[float, float, FloatArray, Status, dict[str, float]]:
        if self.config.multipath != "minimum_phase":
            return self._solve_once()
        self._mp = np.zeros(0)
        self._cache.clear()
        first = self._solve_once()
        c = self._multipath_phase()
        if c is None:
            x0, y0, cov0, status0, quality0 = first
            return x0, y0, cov0, status0, quality0 | {"multipath_sign": 0.0}
        res = self._residuals(np.array(first[:2]))
        res = np.angle(np.exp(1j * (res - np.angle(np.exp(1j * res).mean()))))
        sign = 1.0 if float(res @ c) >= 0 else -1.0
        self._mp = sign * c
        self._cache.clear()
        x, y, cov, status, quality = self._solve_once()
        quality = quality | {
            "multipath_sign": sign,
            "multipath_rms_rad": math.sqrt(float(np.mean(c**2))),
        }
        return x, y, cov, status, quality

    def _multipath_phase(self) -> FloatArray | None:
        """Eq. 7: the multipath phase of every aperture from its RSSI (None with fewer than
        8 apertures with an RSSI): the log-amplitude ``0.5 ln P`` (P the mean linear power
        of the aperture's reads), less a quadratic in the along-path coordinate (the direct
        path's smooth trend: path loss, antenna patterns), Hilbert-transformed over the
        apertures in their order (taken as evenly spaced along the path), the record
        extended by its mirror image (no jump where the transform wraps it)."""
        pw, cnt = self._pw[:, 0], self._pw[:, 1]
        ok = (cnt > 0) & (pw > 0)
        if int(ok.sum()) < 8:
            return None
        origin, u, _, _, _ = self._frame()
        s = (self._ap[ok, :2] - origin) @ u
        la = 0.5 * np.log(pw[ok] / cnt[ok])
        trend = np.polyval(np.polyfit(s, la, 2), s) if np.ptp(s) > 0 else la.mean()
        y = la - trend
        # the even extension: the FFT's transform treats the record as periodic, and the
        # mirror joins its ends smoothly where wrapping would join them with a jump
        out = np.zeros(self.n_apertures)
        out[ok] = np.imag(signal.hilbert(np.concatenate([y, y[::-1]])))[: y.shape[0]]
        return out

    def _solve_once(self) -> tuple[float, float, FloatArray, Status, dict[str, float]]:
        cfg = self.config
        m = self.n_apertures
        origin, u, v, s0, s1 = self._frame() if m else (np.zeros(2),) * 3 + (0.0, 0.0)
        extent = s1 - s0
        if m < 3 or not self._keys:
            return self._prior(origin, v, extent)
        lam = self._wavelength()
        step = lam / 8.0
        ss = np.arange(s0 - cfg.max_range_m, s1 + cfg.max_range_m + step / 2, step)
        rr = np.arange(cfg.min_range_m, cfg.max_range_m + step / 2, step)
        S, R = np.meshgrid(ss, rr, indexing="ij")
        grid = origin + S.reshape(-1, 1) * u + R.reshape(-1, 1) * v
        ll = self._loglik_sum(grid)
        best = int(np.argmax(ll))
        # refine on a grid 8x finer around the best cell
        fine = np.arange(-1.0, 1.0 + 1e-9, 1.0 / 8.0) * step
        fs, fr = np.meshgrid(fine, fine, indexing="ij")
        s_b, r_b = S.reshape(-1)[best], R.reshape(-1)[best]
        local = (
            origin
            + (s_b + fs.reshape(-1, 1)) * u
            + np.maximum(cfg.min_range_m, r_b + fr.reshape(-1, 1)) * v
        )
        ll_local = self._loglik_sum(local)
        p_hat = local[int(np.argmax(ll_local))]
        peak = float(ll_local.max())
        # the concentration from the residuals (Best & Fisher), per independent aperture
        steps = cfg.phase_model == "steps"
        n_obs = len(np.unique(self._steps()[0])) if steps else m
        r_bar = peak / max(n_obs, 1)
        kappa = min(kappa_from_r(r_bar), cfg.kappa_max)
        res = self._step_residuals(p_hat) if steps else self._residuals(p_hat)
        res = res - np.angle(np.exp(1j * res).mean())
        res = np.angle(np.exp(1j * res))
        rho = 0.0
        if m >= 4 and float(res @ res) > 0:
            rho = float(np.clip((res[:-1] @ res[1:]) / (res @ res), 0.0, 0.95))
        kappa_eff = kappa * (1.0 - rho) / (1.0 + rho)
        sigma_sys = 4.0 * math.pi * cfg.model_error_m / lam
        if cfg.concentration == "sandwich":
            kappa_eff = min(self._sandwich_kappa(p_hat, res, rho) or kappa_eff, cfg.kappa_max)
        inflate = 1.0 if steps else 1.0 + m * kappa_eff * sigma_sys**2  # eq. 5
        # posterior on the search grid (ambiguity) and on a local grid (covariance)
        post = np.exp(kappa_eff * (ll - peak))
        post /= post.sum()
        dg = grid - p_hat
        cov_g = (dg * post[:, None]).T @ dg
        sd_g = math.sqrt(max(float(np.linalg.eigvalsh(cov_g).max()), step**2 / 12.0))
        half = min(max(4.0 * sd_g, 2.0 * step), cfg.max_range_m)
        n_loc = 41
        off = np.linspace(-half, half, n_loc)
        ls, lr = np.meshgrid(off, off, indexing="ij")
        r_loc = float(p_hat @ v - origin @ v)
        s_loc = float(p_hat @ u - origin @ u)
        rs = r_loc + lr.reshape(-1)
        keep = rs >= cfg.min_range_m
        pts = origin + (s_loc + ls.reshape(-1)[keep])[:, None] * u + rs[keep][:, None] * v
        pl = np.exp(kappa_eff * (self._loglik_sum(pts) - peak))
        pl /= pl.sum()
        dl = pts - p_hat
        cell = (2.0 * half / (n_loc - 1)) ** 2 / 12.0
        cov = inflate * ((dl * pl[:, None]).T @ dl + cell * np.eye(2))
        if steps:
            cov = cov + self._floor_cov(p_hat, sigma_sys)  # eq. 8's floor
        if cfg.covariance == "block_jackknife" and m >= 2 * cfg.jackknife_blocks:
            cov = cov + self._jackknife_cov(p_hat, origin, u, v, step)
        sd = math.sqrt(float(np.linalg.eigvalsh(cov).max()))
        # posterior mass away from the main peak
        inv = np.linalg.inv(cov + step**2 * np.eye(2))  # the search grid's own resolution
        maha = np.einsum("gi,ij,gj->g", dg, inv, dg)
        away = float(post[maha > 9.0].sum())
        ready = m >= cfg.min_apertures and extent >= cfg.min_extent_m
        status = pose_status(cfg, ready=ready, away=away, sd=sd)
        quality = {
            "apertures": float(m),
            "extent_m": extent,
            "mean_resultant": r_bar,
            "sigma_sys_rad": sigma_sys,
            "model_error_inflation": inflate,
            "kappa": kappa,
            "residual_rho": rho,
            "kappa_eff": kappa_eff,
            "mass_away": away,
            "std_m": sd,
        }
        return float(p_hat[0]), float(p_hat[1]), cov, status, quality

    def _sandwich_kappa(self, p_hat: FloatArray, res: FloatArray, rho: float) -> float | None:
        """Eq. 6: the concentration that gives the posterior the spread of the sandwich
        covariance of the peak (Chandler & Bate 2007, Biometrika 94, magnitude adjustment
        ``d / tr(A^-1 B)``, d = 2). Per aperture the residual ``r_m`` and the gradient ``g_m``
        of its round-trip phase (centred: the offsets are profiled out); ``A = sum cos(r_m)
        g_m g_m^T`` (the curvature of ``l``), ``B = sum_l k_l sum_m sin(r_m) sin(r_m+l) g_m
        g_m+l^T`` (the scores' long-run covariance: Newey & West 1987, Econometrica 55,
        Bartlett weights ``k_l``, over Andrews' 1991 AR(1) bandwidth from ``rho``). The
        residuals set the spread whatever their shape, where the AR(1) discount of the
        default assumes it. With ``phase_model: steps`` the same over the apertures that
        end a step (eq. 8): ``g_m`` the weighted mean over its steps of the gradient of the
        step's phase, ``beta (grad d_m - grad d_m')`` (nothing is profiled, so nothing is
        centred). None when ``A`` or ``B`` is not positive definite."""
        if self.config.phase_model == "steps":
            w_ap, g = self._step_gradients(p_hat)
        else:
            xy, wu, beta, _ = self._terms()
            wgt = np.abs(wu)
            w_ap = wgt.sum(axis=1)
            b_ap = (wgt * beta[None, :]).sum(axis=1) / np.maximum(w_ap, 1e-12)
            diff = p_hat[None, :] - xy
            d = np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-9)
            g = b_ap[:, None] * diff / d[:, None]
            g = g - (w_ap[:, None] * g).sum(axis=0) / max(float(w_ap.sum()), 1e-12)
        m = g.shape[0]
        a = (g * (w_ap * np.cos(res))[:, None]).T @ g
        psi = g * (w_ap * np.sin(res))[:, None]
        alpha = 4.0 * rho**2 / ((1.0 - rho) ** 2 * (1.0 + rho) ** 2)
        lags = min(m - 1, int(1.1447 * (alpha * m) ** (1.0 / 3.0)))
        b = psi.T @ psi
        for lag in range(1, lags + 1):
            c = psi[:-lag].T @ psi[lag:]
            b += (1.0 - lag / (lags + 1.0)) * (c + c.T)
        if min(np.linalg.eigvalsh(a).min(), np.linalg.eigvalsh(b).min()) <= 0:
            return None
        return 2.0 / float(np.trace(np.linalg.solve(a, b)))

    def _step_gradients(self, p: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Per aperture that ends a step (the order of :meth:`_step_residuals`), the weight
        ``sum_s |w_s q_s|`` of its steps and their weighted mean gradient of the step phase
        ``beta_s (grad d_m - grad d_m')`` at ``p`` (eq. 8's scores, for eq. 6)."""
        cur, prev, beta, wq = self._steps()
        diff = p[None, :] - self._ap[:, :2]
        unit = diff / np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-9)[:, None]
        wt = np.abs(wq)
        gs = (wt * beta)[:, None] * (unit[cur] - unit[prev])
        n = self.n_apertures
        w_ap: FloatArray = np.bincount(cur, weights=wt, minlength=n).astype(float)
        g = np.stack([np.bincount(cur, weights=gs[:, i], minlength=n) for i in (0, 1)], axis=1)
        ends = np.unique(cur)
        w_end = w_ap[ends]
        return w_end, g[ends].astype(float) / np.maximum(w_end, 1e-12)[:, None]

    def _jackknife_cov(
        self, p_hat: FloatArray, origin: FloatArray, u: FloatArray, v: FloatArray, step: float
    ) -> FloatArray:
        """Delete-one-block jackknife covariance of the peak (Kunsch 1989, Ann. Stat. 17,
        eq. 2.2): the fit without each of ``B`` contiguous aperture blocks in turn, searched
        within 4 grid steps of ``p_hat`` then refined, ``(B - 1) / B sum (p_b - p_bar)^2``.
        The residuals of a real aperture are smooth along the path (multipath, phase
        patterns), so the fit's spread over blocks measures what the posterior of
        independent apertures cannot."""
        cfg = self.config
        b = cfg.jackknife_blocks
        m = self.n_apertures
        s_hat, r_hat = float((p_hat - origin) @ u), float((p_hat - origin) @ v)
        coarse = np.arange(-4.0, 4.0 + 1e-9, 0.5) * step
        fine = np.arange(-0.5, 0.5 + 1e-9, 1.0 / 16.0) * step
        fits = []
        for j in range(b):
            keep = np.ones(m, dtype=bool)
            keep[j * m // b : (j + 1) * m // b] = False
            s_c, r_c = s_hat, r_hat
            for grid in (coarse, fine):
                gs, gr = np.meshgrid(grid, grid, indexing="ij")
                ss = s_c + gs.reshape(-1)
                rr = np.maximum(cfg.min_range_m, r_c + gr.reshape(-1))
                pts = origin + ss[:, None] * u + rr[:, None] * v
                i = int(np.argmax(self._loglik_sum(pts, keep)))
                s_c, r_c = float(ss[i]), float(rr[i])
            fits.append(origin + s_c * u + r_c * v)
        p = np.array(fits)
        dp = p - p.mean(axis=0)
        return (b - 1.0) / b * (dp.T @ dp)

    def _prior(
        self, origin: FloatArray, v: FloatArray, extent: float
    ) -> tuple[float, float, FloatArray, Status, dict[str, float]]:
        """Too few apertures: the centre of the search region, its spread as covariance."""
        cfg = self.config
        r = 0.5 * (cfg.min_range_m + cfg.max_range_m)
        p = origin + r * v
        var = (cfg.max_range_m - cfg.min_range_m) ** 2 / 12.0 + (extent + cfg.max_range_m) ** 2 / 3
        q = {"apertures": float(self.n_apertures), "extent_m": extent}
        return float(p[0]), float(p[1]), var * np.eye(2), Status.INITIALISING, q

    def world_estimate(self) -> tuple[float, float, FloatArray, Status, dict[str, float]]:
        """(x, y, 2x2 covariance, status, quality) in the frame of the apertures (cached
        until new reads arrive)."""
        if self._dirty or self._result is None:
            self._result = self._solve()
            self._dirty = False
        return self._result

    @property
    def status(self) -> Status:
        """The status of the latest solve (initialising before any)."""
        return self._result[3] if self._result is not None else Status.INITIALISING

    def estimate(self, robot: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Estimate:
        """The tag in the frame of the robot at pose ``robot`` (x, y, theta in the apertures'
        frame): position, covariance rotated into that frame, range and bearing."""
        return robot_frame_estimate(self.world_estimate(), robot, self._t)

    # ------------------------------------------------------------ snapshot

    def snapshot(self) -> dict[str, Any]:
        """JSON-safe state (:meth:`restore` continues exactly)."""
        return {
            "config": self.config.model_dump(mode="json"),
            "seed": self.seed,
            "ap": encode_array(self._ap),
            "z_re": encode_array(self._z.real.copy()),
            "z_im": encode_array(self._z.imag.copy()),
            "n": encode_array(self._n),
            "pw": encode_array(self._pw),
            "keys": [[a, f] for a, f in self._keys],
            "t": self._t,
            "reads": self._reads,
        }

    @classmethod
    def restore(cls, snap: dict[str, Any]) -> Self:
        """A locator from :meth:`snapshot`."""
        out = cls(PhaseTrackConfig.model_validate(snap["config"]), int(snap["seed"]))
        out._ap = decode_array(snap["ap"])
        out._z = (decode_array(snap["z_re"]) + 1j * decode_array(snap["z_im"])).astype(
            np.complex128
        )
        out._n = decode_array(snap["n"])
        if "pw" in snap:
            out._pw = decode_array(snap["pw"]).reshape(-1, 2)
        else:
            out._pw = np.zeros((out._ap.shape[0], 2))
        out._keys = [(int(a), float(f)) for a, f in snap["keys"]]
        out._key_index = {k: i for i, k in enumerate(out._keys)}
        out._t = snap["t"]
        out._reads = int(snap["reads"])
        return out


def robot_frame_estimate(
    world: tuple[float, float, FloatArray, Status, dict[str, float]],
    robot: tuple[float, float, float],
    t: float | None,
) -> Estimate:
    """A world fit (x, y, 2x2 covariance, status, quality) in the frame of the robot at pose
    ``robot``: position, covariance rotated into that frame, range and bearing."""
    x, y, cov2, status, quality = world
    c, s = math.cos(robot[2]), math.sin(robot[2])
    dx, dy = x - robot[0], y - robot[1]
    rx, ry = c * dx + s * dy, -s * dx + c * dy
    rot = np.array([[c, s], [-s, c]])
    cov = np.zeros((3, 3))
    cov[:2, :2] = rot @ cov2 @ rot.T
    cov[2, 2] = math.inf
    return Estimate(
        x=rx,
        y=ry,
        theta=None,
        cov=cov,
        status=status,
        range_m=math.hypot(rx, ry),
        bearing_rad=math.atan2(ry, rx),
        t=t,
        quality=dict(quality),
    )


def _lookup(table: dict[str, float], mhz: float) -> float | None:
    """The offset of channel ``mhz`` in a table keyed by MHz strings (1 kHz tolerance)."""
    for key, value in table.items():
        if abs(float(key) - mhz) < 1e-3:
            return float(value)
    return None
