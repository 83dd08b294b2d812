"""Compiled (Numba) estimator kernels: the HF MCL step of Mi & Takahashi (Sensors 2016), the
sweep likelihood of Deyle et al.'s UHF tag filter and the holographic sum of the phase tag
locator (Miesen et al. 2011, eq. 6).

The same arithmetic as the NumPy code in :mod:`rfidloc.core.estimators.hf_mcl`,
:mod:`rfidloc.core.estimators.uhf_tag_pf` and :mod:`rfidloc.core.estimators.phase_track`,
fused into loops over the particles (grid points) so an update costs a few calls instead of
tens of array operations.
Every random number is drawn by the caller from the filter's own ``numpy.random.Generator``
(in the NumPy kernel's order) and passed in, so the kernels are pure functions of their
arguments: deterministic by seed, and a snapshot/restore continues bit-exactly. Results
differ from the NumPy kernel in the last bits (summation order, libm ``cos``/``sin``).

The functions below are plain Python; :func:`compiled` imports ``numba`` and compiles them
(``njit(cache=True)``) on first use, so the core imports without numba.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from types import SimpleNamespace

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

_TWO_PI = 2.0 * math.pi
_LN10_10 = math.log(10.0) / 10.0
NEEDS_NUMBA = 'kernel="numba" needs the numba package (pip install numba), which is not installed'


def numba_available() -> bool:
    """True when ``numba`` can be imported (checked without importing it)."""
    return importlib.util.find_spec("numba") is not None


@functools.cache
def compiled() -> SimpleNamespace:
    """The kernels below compiled by Numba (``cache=True``: compiled once per machine;
    ``nogil=True``: they release the GIL while they run)."""
    try:
        from numba import njit
    except ImportError as exc:
        raise ImportError(f"{NEEDS_NUMBA}: {exc}") from exc
    fns = (
        cos_sin,
        mcl_motion,
        mcl_observe,
        pose_stats,
        low_variance_gather,
        uhf_disagreements,
        holo_sum,
    )
    # nogil: a kernel runs while other threads (the dispatcher, the other worker) hold the GIL
    return SimpleNamespace(**{f.__name__: njit(cache=True, nogil=True)(f) for f in fns})


def cos_sin(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """cos and sin of every heading (libm, the same values the motion kernel stores)."""
    n = theta.size
    c = np.empty(n)
    s = np.empty(n)
    for i in range(n):
        c[i] = math.cos(theta[i])
        s[i] = math.sin(theta[i])
    return c, s


def mcl_motion(
    xy: FloatArray,
    theta: FloatArray,
    cos_t: FloatArray,
    sin_t: FloatArray,
    dx: float,
    dy: float,
    dtheta: float,
    noise: FloatArray,
    sigma_dt: FloatArray,
) -> None:
    """Eq. 1 in place: rotate the odometry (dx, dy) by each heading, add dtheta, add the
    Gaussian noise ``sigma_dt * noise`` (noise (3, N) standard normals), wrap the heading to
    [-pi, pi) and store its new cos/sin in ``cos_t``/``sin_t`` (which hold the old ones)."""
    sx, sy, sw = sigma_dt[0], sigma_dt[1], sigma_dt[2]
    shift = dtheta + math.pi
    for i in range(theta.size):
        c = cos_t[i]
        s = sin_t[i]
        xy[i, 0] += c * dx - s * dy + sx * noise[0, i]
        xy[i, 1] += s * dx + c * dy + sy * noise[1, i]
        th = theta[i] + shift
        th += sw * noise[2, i]
        th = th % _TWO_PI - math.pi
        theta[i] = th
        cos_t[i] = math.cos(th)
        sin_t[i] = math.sin(th)


def mcl_observe(
    xy: FloatArray,
    theta: FloatArray,
    cos_t: FloatArray,
    sin_t: FloatArray,
    w: FloatArray,
    uniform: bool,
    readers: FloatArray,
    tags: FloatArray,
    det_reader: IntArray,
    det_tag: IntArray,
    combination: bool,
    sigma: float,
    log_beta: float,
    extra_log_lik: FloatArray,
) -> tuple[FloatArray, FloatArray, float, float]:
    """Algorithm 1 steps 4-7 for every particle.

    log p(z | x) = sum over detections of log p(tag_j, r_i) at the reader's world position
    (eq. 2), Gaussian ``-d^2 / 2 sigma^2`` or the combination model (eq. 6: 0 inside sigma,
    log beta - d^2 / 2 sigma^2 outside), plus ``extra_log_lik`` (negative information, empty
    when unused); weights normalised from the log-weights with the maximum subtracted.

    Returns (log_pos, w, max log_pos, max log-likelihood).
    """
    n = theta.size
    n_det = det_reader.size
    inv = 0.5 / (sigma * sigma)
    s2 = sigma * sigma
    log_pos = np.empty(n)
    log_w = np.empty(n)
    max_pos = -np.inf
    max_lik = -np.inf
    max_w = -np.inf
    has_extra = extra_log_lik.size > 0
    for i in range(n):
        c = cos_t[i]
        s = sin_t[i]
        x = xy[i, 0]
        y = xy[i, 1]
        ll = 0.0
        for k in range(n_det):
            r = det_reader[k]
            t = det_tag[k]
            rx = readers[r, 0]
            ry = readers[r, 1]
            ex = c * rx - s * ry + x - tags[t, 0]
            ey = s * rx + c * ry + y - tags[t, 1]
            d2 = ex * ex + ey * ey
            if combination:
                if d2 >= s2:
                    ll += log_beta - d2 * inv
            else:
                ll += -d2 * inv
        log_pos[i] = ll
        max_pos = max(max_pos, ll)
        lik = ll + extra_log_lik[i] if has_extra else ll
        max_lik = max(max_lik, lik)
        lw = lik if uniform else math.log(w[i]) + lik
        log_w[i] = lw
        max_w = max(max_w, lw)
    w_new = np.empty(n)
    if not np.isfinite(max_w):
        w_new[:] = 1.0 / n
    else:
        total = 0.0
        for i in range(n):
            e = math.exp(log_w[i] - max_w)
            w_new[i] = e
            total += e
        for i in range(n):
            w_new[i] /= total
    return log_pos, w_new, max_pos, max_lik


def pose_stats(
    xy: FloatArray, theta: FloatArray, cos_t: FloatArray, sin_t: FloatArray, w: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Eq. 3: weighted mean (x, y, circular mean heading) and the 3x3 covariance with wrapped
    heading deviations, as :func:`rfidloc.core.particles.weighted_pose_stats`."""
    n = theta.size
    mean = np.zeros(3)
    cov = np.zeros((3, 3))
    sw = 0.0
    mx = 0.0
    my = 0.0
    sc = 0.0
    ss = 0.0
    for i in range(n):
        wi = w[i]
        sw += wi
        mx += wi * xy[i, 0]
        my += wi * xy[i, 1]
        sc += wi * cos_t[i]
        ss += wi * sin_t[i]
    mx /= sw
    my /= sw
    mt = math.atan2(ss, sc)
    mean[0] = mx
    mean[1] = my
    mean[2] = mt
    cxx = cxy = cxt = cyy = cyt = ctt = 0.0
    for i in range(n):
        wi = w[i] / sw
        ex = xy[i, 0] - mx
        ey = xy[i, 1] - my
        et = (theta[i] - mt + math.pi) % _TWO_PI - math.pi
        cxx += wi * ex * ex
        cxy += wi * ex * ey
        cxt += wi * ex * et
        cyy += wi * ey * ey
        cyt += wi * ey * et
        ctt += wi * et * et
    cov[0, 0] = cxx
    cov[0, 1] = cov[1, 0] = cxy
    cov[0, 2] = cov[2, 0] = cxt
    cov[1, 1] = cyy
    cov[1, 2] = cov[2, 1] = cyt
    cov[2, 2] = ctt
    return mean, cov


def low_variance_gather(
    w: FloatArray,
    u0: float,
    xy: FloatArray,
    theta: FloatArray,
    cos_t: FloatArray,
    sin_t: FloatArray,
    log_pos: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Low-variance (systematic) resampling (Thrun et al., Probabilistic Robotics, Table 4.4)
    of N particles with the offset ``u0`` in [0, 1), the same selection as
    :func:`rfidloc.core.particles.low_variance_resample`; returns the resampled xy, theta,
    cos, sin and each new particle's parent log-likelihood (for eq. 4)."""
    n = w.size
    cum = np.empty(n)
    acc = 0.0
    for i in range(n):
        acc += w[i]
        cum[i] = acc
    cum[n - 1] = 1.0
    xy2 = np.empty((n, 2))
    th2 = np.empty(n)
    c2 = np.empty(n)
    s2 = np.empty(n)
    lp2 = np.empty(n)
    k = 0
    for j in range(n):
        u = (u0 + j) / n
        while cum[k] < u:
            k += 1
        xy2[j, 0] = xy[k, 0]
        xy2[j, 1] = xy[k, 1]
        th2[j] = theta[k]
        c2[j] = cos_t[k]
        s2[j] = sin_t[k]
        lp2[j] = log_pos[k]
    return xy2, th2, c2, s2, lp2


def uhf_disagreements(
    xy: FloatArray,
    antenna_group: IntArray,
    mount: FloatArray,
    bore: FloatArray,
    patch: FloatArray,
    image_z: FloatArray,
    bounces: FloatArray,
    reflection_loss_db: float,
    frequency_hz: float,
    speed_of_light: float,
    min_path_m: float,
    base_dbm: float,
    antenna: IntArray,
    tx_power_dbm: FloatArray,
    read: NDArray[np.bool_],
) -> NDArray[np.int64]:
    """Per particle, how many attempts of a sweep the power-up model gets wrong (Deyle et al.
    eqs. 2-5), as ``UhfTagFilter.sweep_disagreements`` computes it in NumPy.

    Antenna ``a`` sits at ``mount[antenna_group[a]] = (x, y, height)``; co-located antennas
    share every image path's length and elevation (computed once per group). ``bore`` is
    each antenna's boresight azimuth and ``patch`` its
    :class:`~rfidloc.core.antenna.PatchPattern` (G0 dBi, HPBW_h deg, HPBW_v deg, front-back
    dB). Per path (image heights ``image_z``, ``bounces`` reflections): pattern gain + Friis
    loss (eq. 5, dB) - reflection loss, summed as linear power over the paths (eq. 3); the
    required reader power is ``base_dbm - gain`` (eq. 4 solved for P_rdr), and an attempt
    (``antenna``, ``tx_power_dbm``) powers the tag up when that is at most its power.
    """
    n = xy.shape[0]
    n_groups = mount.shape[0]
    n_paths = image_z.size
    n_ant = bore.size
    deg = 180.0 / math.pi
    used_ant = np.zeros(n_ant, dtype=np.bool_)
    used_group = np.zeros(n_groups, dtype=np.bool_)
    for k in range(antenna.size):
        used_ant[antenna[k]] = True
        used_group[antenna_group[antenna[k]]] = True
    friis = np.empty((n_groups, n_paths))
    elev = np.empty((n_groups, n_paths))
    az0 = np.empty(n_groups)
    per_path = np.empty(n_paths)
    required = np.empty(n_ant)
    wrong = np.zeros(n, dtype=np.int64)
    for i in range(n):
        for g in range(n_groups):
            if not used_group[g]:
                continue
            dx = xy[i, 0] - mount[g, 0]
            dy = xy[i, 1] - mount[g, 1]
            horiz = math.hypot(dx, dy)
            az0[g] = math.atan2(dy, dx)
            for p in range(n_paths):
                dz = image_z[p] - mount[g, 2]
                d = max(math.hypot(horiz, dz), min_path_m)
                friis[g, p] = 20.0 * math.log10(speed_of_light / (4.0 * math.pi * d * frequency_hz))
                elev[g, p] = math.atan2(dz, horiz) * deg
        for a in range(n_ant):
            if not used_ant[a]:
                continue
            g = antenna_group[a]
            az = (az0[g] - bore[a] + math.pi) % _TWO_PI - math.pi
            az_deg = ((az + math.pi) % _TWO_PI - math.pi) * deg
            g0, h_bw, v_bw, fb = patch[a, 0], patch[a, 1], patch[a, 2], patch[a, 3]
            top = -np.inf
            for p in range(n_paths):
                loss = 12.0 * ((az_deg / h_bw) ** 2 + (elev[g, p] / v_bw) ** 2)
                v = (g0 - min(loss, fb)) + friis[g, p] - reflection_loss_db * bounces[p]
                per_path[p] = v
                top = max(top, v)
            if n_paths == 1:
                gain = per_path[0]
            else:
                acc = 0.0
                for p in range(n_paths):
                    x = per_path[p] - top
                    acc += 1.0 if x == 0.0 else math.exp(x * _LN10_10)  # 10^(x / 10)
                gain = top + 10.0 * math.log10(acc)
            required[a] = base_dbm - gain
        c = 0
        for k in range(antenna.size):
            if (required[antenna[k]] <= tx_power_dbm[k]) != read[k]:
                c += 1
        wrong[i] = c
    return wrong


def holo_sum(
    pts: FloatArray,
    xy: FloatArray,
    wu_re: FloatArray,
    wu_im: FloatArray,
    beta0: float,
    step_of: IntArray,
    dbeta: FloatArray,
    order: IntArray,
    group: IntArray,
    off_re: FloatArray,
    off_im: FloatArray,
    n_groups: int,
) -> FloatArray:
    """``sum_ch |H_ch(p)|`` of :mod:`rfidloc.core.estimators.phase_track` (eqs. 3-4) at each
    point of ``pts`` (G, 2), apertures ``xy`` (M, 2), weighted unit phasors ``wu`` (M, K; 0:
    key not read there).

    Keys are visited in ``order`` (increasing wavenumber ``beta``): the first's phasor
    ``exp(-j beta0 d)`` is computed, each next one's as the previous one's times ``exp(-j
    dbeta[step_of[i]] d)`` (the channel raster has few distinct spacings, so a point and
    aperture costs ``1 + len(dbeta)`` sines and cosines instead of one per key).
    ``group[k]`` is -1 for a key whose offset is profiled out (``|H_k|`` added), else the
    index of its antenna's coherent sum, to which ``exp(-j o_k) H_k`` (``off``) is added."""
    n_pts = pts.shape[0]
    n_ap = xy.shape[0]
    n_keys = order.size
    n_steps = dbeta.size
    out = np.zeros(n_pts)
    ar = np.zeros(n_keys)
    ai = np.zeros(n_keys)
    sr = np.zeros(n_steps)
    si = np.zeros(n_steps)
    cr = np.zeros(max(n_groups, 1))
    ci = np.zeros(max(n_groups, 1))
    for g in range(n_pts):
        px = pts[g, 0]
        py = pts[g, 1]
        for k in range(n_keys):
            ar[k] = 0.0
            ai[k] = 0.0
        for m in range(n_ap):
            d = math.hypot(px - xy[m, 0], py - xy[m, 1])
            for j in range(n_steps):
                sr[j] = math.cos(dbeta[j] * d)
                si[j] = -math.sin(dbeta[j] * d)
            er = math.cos(beta0 * d)
            ei = -math.sin(beta0 * d)
            for i in range(n_keys):
                if i > 0:
                    j = step_of[i]
                    er, ei = er * sr[j] - ei * si[j], er * si[j] + ei * sr[j]
                k = order[i]
                a = wu_re[m, k]
                b = wu_im[m, k]
                if a != 0.0 or b != 0.0:
                    ar[k] += a * er - b * ei
                    ai[k] += a * ei + b * er
        total = 0.0
        for k in range(n_keys):
            if group[k] < 0:
                total += math.hypot(ar[k], ai[k])
        for j in range(n_groups):
            cr[j] = 0.0
            ci[j] = 0.0
        for k in range(n_keys):
            j = group[k]
            if j >= 0:
                cr[j] += off_re[k] * ar[k] - off_im[k] * ai[k]
                ci[j] += off_re[k] * ai[k] + off_im[k] * ar[k]
        for j in range(n_groups):
            total += math.hypot(cr[j], ci[j])
        out[g] = total
    return out
