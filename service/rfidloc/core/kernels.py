"""Compiled (Numba) estimator kernels: the HF MCL step of Mi & Takahashi (Sensors 2016), the
sweep likelihood of Deyle et al.'s UHF tag filter, the holographic sum of the phase tag
locator (Miesen et al. 2011, eq. 6) and the fixed-antenna RSSI posterior's moments.

The same arithmetic as the NumPy code in :mod:`rfidloc.core.estimators.hf_mcl`,
:mod:`rfidloc.core.estimators.uhf_tag_pf`, :mod:`rfidloc.core.estimators.phase_track` and
:mod:`rfidloc.core.estimators.fixed_tag`,
fused into loops over the particles (grid points) so an update costs a few calls instead of
tens of array operations.
Random numbers are drawn by the caller from the filter's own ``numpy.random.Generator`` (in
the NumPy kernel's order) and passed in, except the MCL's motion noise, drawn in the kernel
from a counter the filter keeps (:func:`std_normals`): deterministic by seed, and a
snapshot/restore continues bit-exactly. Results
differ from the NumPy kernel in the last bits (summation order, the kernels' own ``exp``,
``atan2``, ``sin``/``cos`` and ``mod``, which vectorise, against NumPy's).

The functions below are plain Python; :func:`compiled` imports ``numba`` and compiles them
(``njit(cache=True)``) on first use, so the core imports without numba.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import struct
import types
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Bound to ``numba.prange`` in the compiled kernels; the plain-Python ones loop serially.
prange = range

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

_TWO_PI = 2.0 * math.pi
_LN10_10 = math.log(10.0) / 10.0
NEEDS_NUMBA = 'kernel="numba" needs the numba package (pip install numba), which is not installed'


def numba_available() -> bool:
    """True when ``numba`` can be imported (checked without importing it)."""
    return importlib.util.find_spec("numba") is not None


#: Floating-point liberties the compiled kernels take: fused multiply-add, reciprocal
#: division, signed zeros ignored. Not reassociation (summation order stays as written) and
#: not "no NaN/inf" (a bad input stays visible).
FASTMATH = frozenset({"contract", "arcp", "nsz"})


#: The compiled kernels each estimator kind can call (in :func:`compiled`'s namespace; for
#: ``map_match``, :func:`rfidloc.core.kernels_map_match.compiled`'s). Each kind's site-load
#: warm-up calls every one of them with the argument types of the live path, so no estimate
#: compiles or loads a kernel (``tests/core/test_kernel_warmup.py`` holds it to that).
ESTIMATOR_KERNELS: dict[str, tuple[str, ...]] = {
    "hf_mcl": (
        "cos_sin", "mcl_motion_drawn", "mcl_update", "mcl_observe", "low_variance_gather",
        "place_over_tags", "pose_stats", "mode_split_stats",
    ),
    "uhf_tag_pf": (
        "uhf_sweep_ok", "uhf_update", "uhf_disagreements_serial", "uhf_motion",
        "low_variance_index", "xy_cov", "uhf_estimate_stats", "mode_split_stats",
    ),
    "phase_track": ("holo_sum",),
    "fixed_tag": ("rssi_grid_moments", "rssi_grid_posterior", "mode_split_stats"),
    "map_match": ("set_evidence", "set_evidence_many", "set_evidence_cells"),
}  # fmt: skip


@functools.cache
def compiled() -> SimpleNamespace:
    """The kernels below compiled by Numba (``cache=True``: compiled once per machine;
    ``nogil=True``: they release the GIL while they run; the UHF sweep kernel also runs its
    particle blocks on all cores, ``parallel=True``)."""
    try:
        from numba import njit
        from numba import prange as nb_prange
    except ImportError as exc:
        raise ImportError(f"{NEEDS_NUMBA}: {exc}") from exc
    bitcasts = _bitcasts()
    env = {**globals(), **bitcasts}
    inline = {}
    helpers = (
        exp_neg, atan2v, sincos, mod_two_pi, splitmix64, log_v, normal_pair, uhf_count,
        uhf_count_block, uhf_prepare, uhf_scratch_views, normalise_log_into, xy_moments,
    )  # fmt: skip
    for f in (*helpers, uhf_work_rows, uhf_scratch, mcl_weigh, low_variance_gather_into):
        inline[f.__name__] = njit(inline="always", fastmath=set(FASTMATH), cache=True)(
            _rebind(f, env)
        )
    # The kernels see the compiled helpers and numba's prange through their own globals.
    env.update(inline, prange=nb_prange)

    def jit(f: Any, **opts: Any) -> Any:
        # nogil: a kernel runs while other threads (the dispatcher, the other worker) hold
        # the GIL; error_model="numpy": a division by zero gives inf, not a raise (a branch
        # that would stop the loops from vectorising)
        return njit(cache=True, nogil=True, fastmath=set(FASTMATH), error_model="numpy", **opts)(
            _rebind(f, env)
        )

    fns = (
        cos_sin, mcl_motion, mcl_observe, place_over_tags, pose_stats, low_variance_gather,
        mode_split_stats, low_variance_index, xy_cov, holo_sum, rssi_grid_moments, uhf_update,
        rssi_grid_posterior,
        mcl_update, std_normals, mcl_motion_drawn, uhf_estimate_stats, uhf_sweep_ok,
    )  # fmt: skip
    out = {f.__name__: jit(f) for f in fns}
    env.update(out)  # the fused kernels call the others (resolved when they compile)
    out["uhf_disagreements"] = jit(uhf_disagreements, parallel=True)
    # IEEE arithmetic as NumPy's elementwise passes (no fused multiply-add): the same bits
    out["uhf_motion"] = njit(cache=True, nogil=True, error_model="numpy")(_rebind(uhf_motion, env))
    out["uhf_disagreements_serial"] = jit(uhf_disagreements)
    return SimpleNamespace(**out, **inline)


def _rebind(f: Any, env: dict[str, Any]) -> Any:
    """``f`` with the globals ``env`` (the compiled helpers in place of the Python ones)."""
    g = types.FunctionType(f.__code__, env, f.__name__, f.__defaults__, f.__closure__)
    g.__qualname__, g.__doc__ = f.__qualname__, f.__doc__
    return g


def _bitcasts() -> dict[str, Any]:
    """:func:`f64_bits` and :func:`bits_f64` as LLVM bitcasts (they vectorise)."""
    from llvmlite import ir
    from numba import types as nt
    from numba.extending import intrinsic

    @intrinsic
    def to_bits(typingctx: Any, x: Any) -> Any:
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return builder.bitcast(args[0], ir.IntType(64))

        return nt.int64(nt.float64), codegen

    @intrinsic
    def from_bits(typingctx: Any, b: Any) -> Any:
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return builder.bitcast(args[0], ir.DoubleType())

        return nt.float64(nt.int64), codegen

    return {"f64_bits": to_bits, "bits_f64": from_bits}


def cos_sin(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """cos and sin of every heading (:func:`sincos`, the values the motion kernel stores)."""
    n = theta.size
    c = np.empty(n)
    s = np.empty(n)
    for i in range(n):
        s[i], c[i] = sincos(theta[i])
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
    # three loops of few arrays each (the compiler vectorises them behind its overlap checks;
    # one loop over all six arrays stayed scalar); the same arithmetic per particle
    for i in range(theta.size):
        c = cos_t[i]
        s = sin_t[i]
        xy[i, 0] += c * dx - s * dy + sx * noise[0, i]
        xy[i, 1] += s * dx + c * dy + sy * noise[1, i]
    for i in range(theta.size):
        th = theta[i] + shift
        th += sw * noise[2, i]
        theta[i] = mod_two_pi(th) - math.pi
    for i in range(theta.size):
        sin_t[i], cos_t[i] = sincos(theta[i])


# ------------------------------------------------------------- counter-based normals
# The compiled MCL draws eq. 1's motion noise itself (1,500 normals a step from a numpy
# Generator cost more than the rest of the motion): SplitMix64 (Steele, Lea & Flood, OOPSLA
# 2014) on a uint64 counter the filter keeps (and snapshots), whose j-th output depends on
# the counter and j only, and Box-Muller pairs with straight-line log and sin/cos, so the
# loop vectorises.

_SM_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_SM_M1 = np.uint64(0xBF58476D1CE4E5B9)
_SM_M2 = np.uint64(0x94D049BB133111EB)
_U30, _U27, _U31 = np.uint64(30), np.uint64(27), np.uint64(31)
_U12 = np.uint64(12)
# fdlibm's log: ln 2 in two parts and the polynomial Lg1..Lg7 of e_log.c
_LN2_HI_D = 6.93147180369123816490e-01
_LN2_LO_D = 1.90821492927058770002e-10
_LG = (
    6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01,
    2.222219843214978396e-01, 1.818357216161805012e-01, 1.531383769920937332e-01,
    1.479819860511658591e-01,
)  # fmt: skip
_MANT = 0x000FFFFFFFFFFFFF
_ONE_BITS = 0x3FF0000000000000
_SQRT2 = math.sqrt(2.0)


def splitmix64(z: np.uint64) -> np.uint64:
    """SplitMix64's output function of the counter value ``z``."""
    z = (z ^ (z >> _U30)) * _SM_M1
    z = (z ^ (z >> _U27)) * _SM_M2
    return z ^ (z >> _U31)


def log_v(x: float) -> float:
    """log(x) for normal positive ``x`` (fdlibm's e_log.c, straight-line): ``x = 2^e m``,
    ``m`` in [sqrt(1/2), sqrt(2)), the Lg polynomial in ``s = f / (2 + f)``, ``f = m - 1``."""
    b = f64_bits(x)
    e = ((b >> 52) & 0x7FF) - 1023
    m = bits_f64((b & _MANT) | _ONE_BITS)
    big = m > _SQRT2
    m = 0.5 * m if big else m
    ef = float(e + 1) if big else float(e)
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (_LG[1] + w * (_LG[3] + w * _LG[5]))
    t2 = z * (_LG[0] + w * (_LG[2] + w * (_LG[4] + w * _LG[6])))
    r = t2 + t1
    hfsq = 0.5 * f * f
    return ef * _LN2_HI_D - ((hfsq - (s * (hfsq + r) + ef * _LN2_LO_D)) - f)


def normal_pair(s0: np.uint64, k: np.uint64) -> tuple[float, float]:
    """Box-Muller pair from SplitMix64 outputs ``k`` and ``k + 1`` of the counter ``s0``
    (their top 52 bits as the mantissas of ``u1`` in (0, 1] and ``u2`` in [0, 1)):
    ``sqrt(-2 log u1) (cos 2 pi u2, sin 2 pi u2)``."""
    z1 = splitmix64(s0 + k * _SM_GAMMA)
    z2 = splitmix64(s0 + (k + np.uint64(1)) * _SM_GAMMA)
    u1 = 2.0 - bits_f64(np.int64(z1 >> _U12) | _ONE_BITS)  # type: ignore[arg-type]
    u2 = bits_f64(np.int64(z2 >> _U12) | _ONE_BITS) - 1.0  # type: ignore[arg-type]
    r = math.sqrt(-2.0 * log_v(u1))
    sn, cs = sincos(_TWO_PI * u2)
    return r * cs, r * sn


def std_normals(state: NDArray[np.uint64], out: FloatArray) -> None:
    """Fill ``out`` (C order) with standard normals from the counter ``state``, advanced in
    place by ``out.size`` (entries ``2j, 2j + 1`` are :func:`normal_pair` ``2j + 1``)."""
    flat = out.reshape(out.size)
    s0 = state[0]
    half = flat.size // 2
    for j in range(half):
        a, b = normal_pair(s0, np.uint64(2 * j + 1))
        flat[2 * j] = a
        flat[2 * j + 1] = b
    if flat.size % 2:
        flat[flat.size - 1] = normal_pair(s0, np.uint64(2 * half + 1))[0]
    state[0] = s0 + np.uint64(flat.size) * _SM_GAMMA


def mcl_motion_drawn(
    xy: FloatArray,
    theta: FloatArray,
    cos_t: FloatArray,
    sin_t: FloatArray,
    dx: float,
    dy: float,
    dtheta: float,
    state: NDArray[np.uint64],
    noise: FloatArray,
    sigma_dt: FloatArray,
) -> None:
    """:func:`mcl_motion` with its (3, N) standard normals drawn into ``noise`` from the
    counter ``state`` (:func:`std_normals`) in the same call."""
    std_normals(state, noise)
    mcl_motion(xy, theta, cos_t, sin_t, dx, dy, dtheta, noise, sigma_dt)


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
    """:func:`mcl_weigh` into new arrays; returns (log_pos, w, max log_pos, max
    log-likelihood)."""
    n = theta.size
    log_pos = np.empty(n)
    w_new = np.empty(n)
    max_pos, max_lik = mcl_weigh(
        xy, cos_t, sin_t, w, uniform, readers, tags, det_reader, det_tag, combination,
        sigma, log_beta, extra_log_lik, log_pos, w_new,
    )  # fmt: skip
    return log_pos, w_new, max_pos, max_lik


def mcl_weigh(
    xy: FloatArray,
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
    log_pos: FloatArray,
    w_out: FloatArray,
) -> tuple[float, float]:
    """Algorithm 1 steps 4-7 for every particle, into ``log_pos`` and ``w_out`` (which may
    be ``w`` itself).

    log p(z | x) = sum over detections of log p(tag_j, r_i) at the reader's world position
    (eq. 2), Gaussian ``-d^2 / 2 sigma^2`` or the combination model (eq. 6: 0 inside sigma,
    log beta - d^2 / 2 sigma^2 outside), plus ``extra_log_lik`` (negative information, empty
    when unused); weights normalised from the log-weights with the maximum subtracted.

    Returns (max log_pos, max log-likelihood).
    """
    n = cos_t.size
    n_det = det_reader.size
    inv = 0.5 / (sigma * sigma)
    s2 = sigma * sigma
    max_pos = -np.inf
    max_lik = -np.inf
    max_w = -np.inf
    has_extra = extra_log_lik.size > 0
    px = np.empty(n)  # contiguous copies of x and y: the particle loops then vectorise
    py = np.empty(n)
    for i in range(n):
        log_pos[i] = 0.0
        px[i] = xy[i, 0]
        py[i] = xy[i, 1]
    for k in range(n_det):  # detections outer: the loop over the particles vectorises
        r = det_reader[k]
        t = det_tag[k]
        rx = readers[r, 0]
        ry = readers[r, 1]
        tx = tags[t, 0]
        ty = tags[t, 1]
        for i in range(n):
            ex = cos_t[i] * rx - sin_t[i] * ry + px[i] - tx
            ey = sin_t[i] * rx + cos_t[i] * ry + py[i] - ty
            d2 = ex * ex + ey * ey
            if combination:
                log_pos[i] += log_beta - d2 * inv if d2 >= s2 else 0.0
            else:
                log_pos[i] += -d2 * inv
    for i in range(n):
        ll = log_pos[i]
        max_pos = max(max_pos, ll)
        lik = ll + extra_log_lik[i] if has_extra else ll
        max_lik = max(max_lik, lik)
        lw = lik if uniform else math.log(w[i]) + lik
        w_out[i] = lw
        max_w = max(max_w, lw)
    if not np.isfinite(max_w):
        w_out[:] = 1.0 / n
    else:
        for i in range(n):  # apart from the (ordered, scalar) sum, so that it vectorises
            w_out[i] = exp_neg(w_out[i] - max_w)
        total = 0.0
        for i in range(n):
            total += w_out[i]
        for i in range(n):
            w_out[i] /= total
    return max_pos, max_lik


def place_over_tags(
    which: IntArray,
    pick: IntArray,
    theta_new: FloatArray,
    readers: FloatArray,
    tags: FloatArray,
    det_reader: IntArray,
    det_tag: IntArray,
    xy: FloatArray,
    theta: FloatArray,
    cos_t: FloatArray,
    sin_t: FloatArray,
) -> None:
    """Eq. 4 in place: particle ``which[j]`` gets heading ``theta_new[j]`` and the position
    that puts reader ``det_reader[pick[j]]`` over tag ``det_tag[pick[j]]``; its cos/sin
    (as :func:`cos_sin`) are stored too."""
    for j in range(which.size):
        i = which[j]
        th = theta_new[j]
        s, c = sincos(th)
        r = det_reader[pick[j]]
        t = det_tag[pick[j]]
        rx = readers[r, 0]
        ry = readers[r, 1]
        xy[i, 0] = tags[t, 0] - (c * rx - s * ry)
        xy[i, 1] = tags[t, 1] - (s * rx + c * ry)
        theta[i] = th
        cos_t[i] = c
        sin_t[i] = s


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
        et = mod_two_pi(theta[i] - mt + math.pi) - math.pi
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
    """:func:`low_variance_gather_into` new arrays: the resampled xy, theta, cos, sin and
    each new particle's parent log-likelihood (for eq. 4)."""
    n = w.size
    xy2 = np.empty((n, 2))
    th2 = np.empty(n)
    c2 = np.empty(n)
    s2 = np.empty(n)
    lp2 = np.empty(n)
    low_variance_gather_into(w, u0, xy, theta, cos_t, sin_t, log_pos, xy2, th2, c2, s2, lp2)
    return xy2, th2, c2, s2, lp2


def low_variance_gather_into(
    w: FloatArray,
    u0: float,
    xy: FloatArray,
    theta: FloatArray,
    cos_t: FloatArray,
    sin_t: FloatArray,
    log_pos: FloatArray,
    xy2: FloatArray,
    th2: FloatArray,
    c2: FloatArray,
    s2: FloatArray,
    lp2: FloatArray,
) -> None:
    """Low-variance (systematic) resampling (Thrun et al., Probabilistic Robotics, Table 4.4)
    of N particles with the offset ``u0`` in [0, 1) into the ``...2`` arrays: the selection
    of :func:`rfidloc.core.particles.low_variance_resample` (the same running sum, the last
    cumulative weight taken as 1)."""
    n = w.size
    k = 0
    cum = w[0]
    for j in range(n):
        u = (u0 + j) / n
        while k < n - 1 and cum < u:
            k += 1
            cum += w[k]
        xy2[j, 0] = xy[k, 0]
        xy2[j, 1] = xy[k, 1]
        th2[j] = theta[k]
        c2[j] = cos_t[k]
        s2[j] = sin_t[k]
        lp2[j] = log_pos[k]


def mcl_pack_model(
    readers: FloatArray,
    combination: bool,
    sigma: float,
    log_beta: float,
    log_alpha: float,
    cell: float,
) -> FloatArray:
    """The fixed arguments of :func:`mcl_update` packed once per filter (a cheaper call):
    ``[combination, sigma, log beta, log alpha, cluster cell, x_0, y_0, x_1, ...]`` with the
    readers' (x, y) in the robot frame."""
    head = np.array([1.0 if combination else 0.0, sigma, log_beta, log_alpha, cell])
    return np.concatenate([head, np.asarray(readers, dtype=float).reshape(-1)])


#: Entries of :func:`mcl_update`'s ``out`` (the tail of its ``work``).
MCL_OUT = 9


def mcl_update(
    xy: FloatArray,
    theta: FloatArray,
    cos_t: FloatArray,
    sin_t: FloatArray,
    w: FloatArray,
    uniform: bool,
    model: FloatArray,
    tags: FloatArray,
    det: IntArray,
    extra_log_lik: FloatArray,
    resample: bool,
    u0: float,
    want_mean_lik: bool,
    work: FloatArray,
    xy2: FloatArray,
    th2: FloatArray,
    c2: FloatArray,
    s2: FloatArray,
    low: IntArray,
) -> tuple[int, FloatArray, FloatArray]:
    """One sampling period of ``HfMcl.update_observation`` (Algorithm 1 steps 4-11) in one
    call: the weights (:func:`mcl_weigh`, into ``w``), eq. 3's mean and covariance
    (:func:`pose_stats`) and the modes (:func:`mode_split_stats`) of the weighted set, and
    with ``resample`` the low-variance resampling into the ``...2`` buffers
    (:func:`low_variance_gather_into`, ``w`` then uniform) and the resampled particles whose
    parent likelihood is below alpha listed in ``low`` (steps 11-13, placed by the caller).

    ``model``: :func:`mcl_pack_model`. ``det``: (D, 2) reader and tag indices. ``work``
    (2N + :data:`MCL_OUT`): the log-likelihoods, the parents' log-likelihoods, then ``out``
    (max log_pos, max log-likelihood, mean of exp(log_pos) (``want_mean_lik``, else 0),
    second mode weight, Ashman's D, mode spread, number of ``low``, the positional std
    (:func:`rfidloc.core.particles.top_std` of the covariance) and the heading std).
    Returns (0, mean, cov), or before touching anything (1, ...) for a detection index out
    of range.
    """
    n = theta.size
    readers = model[5:].reshape((model.size - 5) // 2, 2)
    for k in range(det.shape[0]):
        if not (0 <= det[k, 0] < readers.shape[0] and 0 <= det[k, 1] < tags.shape[0]):
            return 1, np.zeros(3), np.zeros((3, 3))
    log_pos = work[:n]
    lp2 = work[n : 2 * n]
    out = work[2 * n :]
    max_pos, max_lik = mcl_weigh(
        xy, cos_t, sin_t, w, uniform, readers, tags, det[:, 0], det[:, 1], model[0] != 0.0,
        model[1], model[2], extra_log_lik, log_pos, w,
    )  # fmt: skip
    mean_lik = 0.0
    if want_mean_lik:
        for i in range(n):
            mean_lik += math.exp(log_pos[i])
    mean, cov = pose_stats(xy, theta, cos_t, sin_t, w)
    second, sep, spread = mode_split_stats(xy, w, model[4])
    n_low = 0
    if resample:
        log_alpha = model[3]
        low_variance_gather_into(w, u0, xy, theta, cos_t, sin_t, log_pos, xy2, th2, c2, s2, lp2)
        for i in range(n):
            w[i] = 1.0 / n
            if lp2[i] < log_alpha:
                low[n_low] = i
                n_low += 1
    a, b, d = cov[0, 0], cov[0, 1], cov[1, 1]
    top = 0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)
    out[0] = max_pos
    out[1] = max_lik
    out[2] = mean_lik / n
    out[3] = second
    out[4] = sep
    out[5] = spread
    out[6] = n_low
    out[7] = math.sqrt(max(top, 0.0))
    out[8] = math.sqrt(max(cov[2, 2], 0.0))
    return 0, mean, cov


def low_variance_index(w: FloatArray, u0: float, m: int) -> NDArray[np.int64]:
    """The indices of :func:`rfidloc.core.particles.low_variance_resample` (Thrun et al.
    Table 4.4) for the offset ``u0``: the same cumulative sum and selection, bit for bit."""
    n = w.size
    cum = np.empty(n)
    acc = 0.0
    for i in range(n):
        acc += w[i]
        cum[i] = acc
    cum[n - 1] = 1.0
    idx = np.empty(m, dtype=np.int64)
    k = 0
    for j in range(m):
        u = (u0 + j) / m
        while cum[k] < u:
            k += 1
        idx[j] = k
    return idx


def xy_cov(xy: FloatArray, w: FloatArray) -> FloatArray:
    """The weighted 3x3 covariance of positions without heading (theta row and column 0), as
    :func:`rfidloc.core.particles.weighted_pose_stats` with ``theta=None`` (to rounding)."""
    _, _, cxx, cxy, cyy = xy_moments(xy, w)
    cov = np.zeros((3, 3))
    cov[0, 0] = cxx
    cov[0, 1] = cov[1, 0] = cxy
    cov[1, 1] = cyy
    return cov


def xy_moments(xy: FloatArray, w: FloatArray) -> tuple[float, float, float, float, float]:
    """The weighted mean and 2x2 covariance of positions (weights normalised by their sum):
    (mean x, mean y, cxx, cxy, cyy), sums in particle order."""
    n = xy.shape[0]
    sw = 0.0
    mx = 0.0
    my = 0.0
    for i in range(n):
        sw += w[i]
        mx += w[i] * xy[i, 0]
        my += w[i] * xy[i, 1]
    mx /= sw
    my /= sw
    cxx = cxy = cyy = 0.0
    for i in range(n):
        wi = w[i] / sw
        ex = xy[i, 0] - mx
        ey = xy[i, 1] - my
        cxx += wi * ex * ex
        cxy += wi * ex * ey
        cyy += wi * ey * ey
    return mx, my, cxx, cxy, cyy


def normalise_log_into(log_w: FloatArray, max_w: float, w: FloatArray) -> None:
    """Normalised weights of ``log_w`` (its largest value ``max_w``) into ``w``, as
    :func:`rfidloc.core.particles.normalise_log_weights`: max subtracted, uniform when no
    weight is finite."""
    n = log_w.size
    if not np.isfinite(max_w):
        w[:] = 1.0 / n
        return
    for i in range(n):  # vectorised: exp_neg, apart from the (ordered, scalar) sum
        w[i] = exp_neg(log_w[i] - max_w)
    total = 0.0
    for i in range(n):
        if log_w[i] - max_w < -700.0:  # below exp_neg's clamp (about 1e-304): libm
            w[i] = math.exp(log_w[i] - max_w)
        total += w[i]
    for i in range(n):
        w[i] /= total


def uhf_estimate_stats(xy: FloatArray, log_w: FloatArray) -> tuple[float, ...]:
    """What ``UhfTagFilter.estimate`` needs of the particles, in one call: the weights
    normalised (:func:`normalise_log_into`), their mean position and 2x2 covariance (as
    :func:`rfidloc.core.particles.weighted_pose_stats` without heading) and Kish's effective
    sample size ``1 / sum(w^2)``. Returns (mean x, mean y, cxx, cxy, cyy, ESS); equal to the
    NumPy statistics to rounding (sums in order, not NumPy's pairwise ones)."""
    n = xy.shape[0]
    max_w = -np.inf
    for i in range(n):
        max_w = max(max_w, log_w[i])
    w = np.empty(n)
    normalise_log_into(log_w, max_w, w)
    mx, my, cxx, cxy, cyy = xy_moments(xy, w)
    s2 = 0.0
    for i in range(n):
        s2 += w[i] * w[i]
    return mx, my, cxx, cxy, cyy, 1.0 / s2


# ---------------------------------------------------------------- vectorisable math
# exp and atan2 written as straight-line arithmetic (polynomials and selects, no calls), so
# the compiler vectorises the loops that use them (4 doubles per AVX2 instruction); libm's
# scalar calls would not vectorise. Both are accurate to a few ulp (tested against libm).
# Rounding is ``np.floor`` (a float), not ``math.floor`` (an int64 in Numba): AVX2 has no
# packed conversion between doubles and int64, so an integer there kept the loops scalar
# (``exp_neg`` twice as slow); the values are the same.

_LOG2E = 1.4426950408889634
_LN2_HI = 6.93145751953125e-1
_LN2_LO = 1.42860682030941723212e-6
_PI = math.pi
_PIO2 = 0.5 * math.pi
_PIO4 = 0.25 * math.pi
_MOREBITS = 6.123233995736765886130e-17
# Cephes atan rational approximation on [0, 0.66] (P degree 4, Q monic degree 5)
_ATP = (
    -8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
    -1.228866684490136173410e2, -6.485021904942025371773e1,
)  # fmt: skip
_ATQ = (
    2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
    4.853903996359136964868e2, 1.945506571482613964425e2,
)  # fmt: skip


_MAGIC = 6755399441055744.0  # 1.5 * 2^52: adding it rounds a small float to an integer
_MAGIC_BITS = 0x4338000000000000  # ... whose bits are then these plus that integer


def f64_bits(x: float) -> int:
    """The IEEE-754 bits of ``x`` as an int64 (a bitcast in the compiled kernels)."""
    return int(struct.unpack("<q", struct.pack("<d", x))[0])


def bits_f64(b: int) -> float:
    """The float64 with IEEE-754 bits ``b`` (a bitcast in the compiled kernels)."""
    return float(struct.unpack("<d", struct.pack("<q", b))[0])


def exp_neg(x: float) -> float:
    """exp(x) for x <= 0 (clamped at -700): ``2^n exp(r)``, ``|r| <= ln 2 / 2`` by a degree-12
    Taylor polynomial, ``2^n`` built from its exponent bits."""
    x = max(x, -700.0)
    n = np.floor(x * _LOG2E + 0.5)  # a float: AVX2 converts no doubles to int64
    r = (x - n * _LN2_HI) - n * _LN2_LO
    p = 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    return p * bits_f64((f64_bits(n + _MAGIC) - _MAGIC_BITS + 1023) << 52)


def atan2v(y: float, x: float) -> float:
    """atan2(y, x): Cephes' atan of min/max(|x|, |y|) in [0, 1], then the octant."""
    ax = abs(x)
    ay = abs(y)
    hi = max(ax, ay)
    t = min(ax, ay) / (hi if hi > 0.0 else 1.0)
    big = t > 0.66
    u = (t - 1.0) / (t + 1.0) if big else t
    z = u * u
    num = (((_ATP[0] * z + _ATP[1]) * z + _ATP[2]) * z + _ATP[3]) * z + _ATP[4]
    den = ((((z + _ATQ[0]) * z + _ATQ[1]) * z + _ATQ[2]) * z + _ATQ[3]) * z + _ATQ[4]
    r = u * (z * num / den) + u
    r = _PIO4 + (r + 0.5 * _MOREBITS) if big else r
    r = (_PIO2 + _MOREBITS) - r if ay > ax else r
    r = (_PI + 2.0 * _MOREBITS) - r if x < 0.0 else r
    return -r if y < 0.0 else r


# Cephes sin/cos polynomials on [-pi/4, pi/4] and pi/4 split in three (sin.c)
_SINP = (
    1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
    -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1,
)  # fmt: skip
_COSP = (
    -1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
    2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2,
)  # fmt: skip
_DP1 = 2.0 * 7.85398125648498535156e-1
_DP2 = 2.0 * 3.77489470793079817668e-8
_DP3 = 2.0 * 2.69515142907905952645e-15
_TWO_OVER_PI = 2.0 / math.pi


def sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) for moderate ``|x|`` (headings): ``x = k pi/2 + r`` (Cody-Waite, three
    parts), Cephes' polynomials in ``r``, the quadrant ``k mod 4`` from the bits of ``k``;
    straight-line, so loops over it vectorise. Accurate to about 1 ulp."""
    kf = np.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - kf * _DP1) - kf * _DP2) - kf * _DP3
    z = r * r
    ps = ((((_SINP[0] * z + _SINP[1]) * z + _SINP[2]) * z + _SINP[3]) * z + _SINP[4]) * z
    sn = r + r * z * (ps + _SINP[5])
    pc = ((((_COSP[0] * z + _COSP[1]) * z + _COSP[2]) * z + _COSP[3]) * z + _COSP[4]) * z
    cs = 1.0 - 0.5 * z + z * z * (pc + _COSP[5])
    q = (f64_bits(kf + _MAGIC) - _MAGIC_BITS) & 3
    s_out = cs if (q & 1) == 1 else sn
    c_out = sn if (q & 1) == 1 else cs
    s_out = -s_out if (q & 2) == 2 else s_out
    c_out = -c_out if ((q + 1) & 2) == 2 else c_out
    return s_out, c_out


def mod_two_pi(x: float) -> float:
    """``x mod 2 pi`` in [0, 2 pi) (Python's ``%``), by ``floor``: straight-line, so loops
    over it vectorise (``%`` is a libm ``fmod`` call)."""
    r = x - _TWO_PI * np.floor(x / _TWO_PI)
    return r - _TWO_PI if r >= _TWO_PI else r


UHF_BLOCK = 256  # particles per block of uhf_count_block (its scratch: about 36 kB)


def uhf_prepare(
    antenna_group: IntArray,
    mount: FloatArray,
    bore: FloatArray,
    patch: FloatArray,
    elev_class: IntArray,
    class_group: IntArray,
    class_vbw: FloatArray,
    image_z: FloatArray,
    bounces: FloatArray,
    reflection_loss_db: float,
    frequency_hz: float,
    speed_of_light: float,
    base_dbm: float,
    antenna: IntArray,
    tx_power_dbm: FloatArray,
    read: NDArray[np.bool_],
) -> tuple[Any, ...]:
    """The per-sweep constants of :func:`uhf_count_block`: which groups, elevation classes
    and antennas the sweep uses, the azimuth and elevation coefficients, the front-back
    floors, the reflection factors, and the attempts grouped by antenna in chunks of 9:
    antenna, eq. 4's thresholds on the linear sum, per attempt -1 if read and +1 if not (a
    powered tag is then one disagreement less or more) and the chunk's number of reads
    (disagreements of an unpowered tag); padded with NaN thresholds, never met."""
    n_groups = mount.shape[0]
    n_paths = image_z.size
    n_ant = bore.size
    n_class = class_vbw.size
    n_att = antenna.size
    deg2 = (180.0 / math.pi) ** 2
    k_db = -1.2 * math.log(10.0)  # 10^(-12 x / 10) = exp(k_db x)
    used_ant = np.zeros(n_ant, dtype=np.bool_)
    for k in range(n_att):
        used_ant[antenna[k]] = True
    used_group = np.zeros(n_groups, dtype=np.bool_)
    used_class = np.zeros(n_class, dtype=np.bool_)
    for a in range(n_ant):
        if used_ant[a]:
            used_group[antenna_group[a]] = True
            used_class[elev_class[a]] = True
    lam2 = (4.0 * math.pi * frequency_hz / speed_of_light) ** 2
    c_az = np.empty(n_ant)
    floor = np.empty(n_ant)
    for a in range(n_ant):
        c_az[a] = k_db * deg2 / (patch[a, 1] * patch[a, 1])
        floor[a] = math.exp(-patch[a, 3] * _LN10_10)
    c_el = np.empty(n_class)
    for c in range(n_class):
        c_el[c] = k_db * deg2 / (class_vbw[c] * class_vbw[c])
    refl = np.empty(n_paths)
    for p in range(n_paths):
        refl[p] = math.exp(-reflection_loss_db * bounces[p] * _LN10_10)
    per_ant = np.zeros(n_ant, dtype=np.intp)
    for k in range(n_att):
        per_ant[antenna[k]] += 1
    n_chunks = 0
    for a in range(n_ant):
        n_chunks += (per_ant[a] + 8) // 9
    chunk_ant = np.empty(n_chunks, dtype=np.intp)
    ch_thr = np.full((n_chunks, 9), np.nan)
    ch_sgn = np.zeros((n_chunks, 9), dtype=np.int64)
    ch_base = np.zeros(n_chunks, dtype=np.int64)
    first = np.empty(n_ant, dtype=np.intp)  # each antenna's first chunk
    j = 0
    for a in range(n_ant):
        first[a] = j
        for q in range((per_ant[a] + 8) // 9):
            chunk_ant[j + q] = a
        j += (per_ant[a] + 8) // 9
    seen = np.zeros(n_ant, dtype=np.intp)
    for k in range(n_att):
        a = antenna[k]
        m = seen[a]
        g0 = patch[a, 0]
        ch_thr[first[a] + m // 9, m % 9] = (
            math.exp((base_dbm - tx_power_dbm[k] - g0) * _LN10_10) * lam2
        )
        ch_sgn[first[a] + m // 9, m % 9] = -1 if read[k] else 1
        ch_base[first[a] + m // 9] += 1 if read[k] else 0
        seen[a] = m + 1
    chunks = (chunk_ant, ch_thr, ch_sgn, ch_base)
    return used_group, used_class, used_ant, c_az, floor, c_el, refl, chunks


def uhf_count_block(
    lo: np.uint64,
    m: np.uint64,
    xy: FloatArray,
    antenna_group: IntArray,
    mount: FloatArray,
    bore: FloatArray,
    elev_class: IntArray,
    class_group: IntArray,
    image_z: FloatArray,
    min_path_m: float,
    threshold_offset_db: FloatArray,
    prep: tuple[Any, ...],
    scratch: tuple[FloatArray, ...],
    wrong: NDArray[np.int64],
) -> None:
    """Into ``wrong[0:m]``: per particle ``lo .. lo + m - 1`` of ``xy``, how many attempts of
    a sweep the power-up model gets wrong (Deyle et al. eqs. 2-5), as
    ``UhfTagFilter.sweep_disagreements`` computes it in NumPy; ``prep`` is
    :func:`uhf_prepare`'s, ``scratch`` :func:`uhf_scratch` of at least ``m`` columns.

    Antenna ``a`` sits at ``mount[antenna_group[a]] = (x, y, height)`` with boresight
    ``bore[a]`` and :class:`~rfidloc.core.antenna.PatchPattern` (G0 dBi, HPBW_h deg, HPBW_v
    deg, front-back dB); ``elev_class[a]`` indexes the (group, HPBW_v) pairs whose elevation
    factors are shared (group ``class_group``). Paths: image heights ``image_z``. Eq. 3's
    sum is kept linear: with the pattern loss ``L = 12 ((az / HPBW_h)^2 + (el /
    HPBW_v)^2)`` (dB, floored at front-back ``fb``), Friis ``(c / 4 pi f d)^2`` (eq. 5) and
    the reflection loss, an attempt at ``P_tx`` powers the tag up (eq. 4, ``base_dbm - 10
    log10 sum >= ...`` solved for the sum) when::

        sum_p max(10^(-L_az/10) 10^(-L_el,p/10), 10^(-fb/10)) Gamma^b_p / d_p^2
            >= 10^((base_dbm + offset - P_tx - G0) / 10) (4 pi f / c)^2

    which needs no logarithm; ``threshold_offset_db`` (per particle, or empty) is Sens's
    offset. Every loop over the block's particles is free of calls, so that it vectorises.
    """
    used_group, used_class, used_ant, c_az, floor, c_el, refl, chunks = prep
    chunk_ant, ch_thr, ch_sgn, ch_base = chunks
    n_groups = mount.shape[0]
    n_paths = image_z.size
    n_ant = bore.size
    min2 = min_path_m * min_path_m
    px, py, horiz, az0, e_az, inv_d2, e_el, s = scratch
    # unsigned bounds: indexing needs no negative-index check, so the loops vectorise
    for i in range(m):  # contiguous copies: the loops below then vectorise
        px[i] = xy[lo + i, 0]
        py[i] = xy[lo + i, 1]
    for a in range(n_ant):
        for i in range(m):
            s[a, i] = 0.0
    for g in range(n_groups):
        if not used_group[g]:
            continue
        gx = mount[g, 0]
        gy = mount[g, 1]
        gz = mount[g, 2]
        for i in range(m):
            dx = px[i] - gx
            dy = py[i] - gy
            horiz[i] = math.sqrt(dx * dx + dy * dy)
            az0[i] = atan2v(dy, dx)
        for p in range(n_paths):
            dz = image_z[p] - gz
            rp = refl[p]
            for i in range(m):
                h = horiz[i]
                inv_d2[p, i] = rp / max(h * h + dz * dz, min2)
            for c in range(class_group.size):
                if class_group[c] != g or not used_class[c]:
                    continue
                ce = c_el[c]
                for i in range(m):
                    el = atan2v(dz, horiz[i])
                    e_el[c, p, i] = exp_neg(ce * el * el)
        for a in range(n_ant):
            if antenna_group[a] != g or not used_ant[a]:
                continue
            bo = bore[a]
            ca = c_az[a]
            fl = floor[a]
            c = elev_class[a]
            for i in range(m):
                t = az0[i] - bo
                t -= _TWO_PI * np.floor((t + math.pi) / _TWO_PI)
                e_az[i] = exp_neg(ca * t * t)
            for p in range(n_paths):
                for i in range(m):
                    s[a, i] += max(e_az[i] * e_el[c, p, i], fl) * inv_d2[p, i]
    if threshold_offset_db.size > 0:
        for i in range(m):
            sc = math.exp(-threshold_offset_db[lo + i] * _LN10_10)
            for a in range(n_ant):
                s[a, i] *= sc
    for i in range(m):
        wrong[i] = 0
    for j in range(chunk_ant.size):  # eq. 4 for up to 9 attempts of one antenna per pass
        a = chunk_ant[j]
        t0, t1, t2, t3, t4, t5, t6, t7, t8 = ch_thr[j]
        g0, g1, g2, g3, g4, g5, g6, g7, g8 = ch_sgn[j]
        base = ch_base[j]
        for i in range(m):  # every read is wrong, less those powered, plus the unread powered
            v = s[a, i]
            c = base
            c += g0 if v >= t0 else 0
            c += g1 if v >= t1 else 0
            c += g2 if v >= t2 else 0
            c += g3 if v >= t3 else 0
            c += g4 if v >= t4 else 0
            c += g5 if v >= t5 else 0
            c += g6 if v >= t6 else 0
            c += g7 if v >= t7 else 0
            c += g8 if v >= t8 else 0
            wrong[i] += c


def uhf_count(
    xy: FloatArray,
    antenna_group: IntArray,
    mount: FloatArray,
    bore: FloatArray,
    patch: FloatArray,
    elev_class: IntArray,
    class_group: IntArray,
    class_vbw: FloatArray,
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
    threshold_offset_db: FloatArray,
    wrong: NDArray[np.int64],
) -> None:
    """In place into ``wrong``: :func:`uhf_count_block` over all the particles, in blocks of
    :data:`UHF_BLOCK` (``prange``: on all cores where compiled ``parallel``), each block with
    its own scratch."""
    n = xy.shape[0]
    prep = uhf_prepare(
        antenna_group, mount, bore, patch, elev_class, class_group, class_vbw, image_z, bounces,
        reflection_loss_db, frequency_hz, speed_of_light, base_dbm, antenna, tx_power_dbm, read,
    )  # fmt: skip
    n_blocks = (n + UHF_BLOCK - 1) // UHF_BLOCK
    for b in prange(n_blocks):
        lo = np.uint64(b * UHF_BLOCK)
        m = np.uint64(min(b * UHF_BLOCK + UHF_BLOCK, n) - b * UHF_BLOCK)
        scratch = uhf_scratch(UHF_BLOCK, image_z.size, class_vbw.size, bore.size)
        wb = np.empty(UHF_BLOCK, dtype=np.int64)
        uhf_count_block(
            lo, m, xy, antenna_group, mount, bore, elev_class, class_group, image_z, min_path_m,
            threshold_offset_db, prep, scratch, wb,
        )  # fmt: skip
        for i in range(m):
            wrong[lo + i] = wb[i]


def uhf_motion(
    xy: FloatArray,
    noise: FloatArray,
    dx: float,
    dy: float,
    dtheta: float,
    s_t: float,
    s_r: float,
    out: FloatArray,
) -> None:
    """``UhfTagFilter.update_motion``'s particle move into ``out``: each tag hypothesis moved
    by the inverse of its own noisy copy of the step (``noise`` (N, 3) standard normals),
    with the NumPy code's operations in its order and libm's ``cos``/``sin``."""
    for i in range(xy.shape[0]):
        ndx = dx + s_t * noise[i, 0]
        ndy = dy + s_t * noise[i, 1]
        nth = dtheta + s_r * noise[i, 2]
        px = xy[i, 0] - ndx
        py = xy[i, 1] - ndy
        c = math.cos(nth)
        s = math.sin(nth)
        out[i, 0] = c * px + s * py
        out[i, 1] = -s * px + c * py


def uhf_scratch(n: int, n_paths: int, n_class: int, n_ant: int) -> tuple[FloatArray, ...]:
    """Scratch of :func:`uhf_count_block` for ``n`` particles (:func:`uhf_scratch_views` of
    a new :func:`uhf_work` array)."""
    return uhf_scratch_views(np.empty((uhf_work_rows(n_paths, n_class, n_ant), n)), n_paths,
                             n_class)  # fmt: skip


def uhf_work_rows(n_paths: int, n_class: int, n_ant: int) -> int:
    """Rows of the scratch array of :func:`uhf_scratch_views`."""
    return 5 + n_paths + n_class * n_paths + n_ant


def uhf_scratch_views(work: FloatArray, n_paths: int, n_class: int) -> tuple[FloatArray, ...]:
    """The scratch of :func:`uhf_count_block` as views of the rows of ``work`` (C order,
    :func:`uhf_work_rows` rows, one column per particle of a block): x, y, horizontal
    range, azimuth, azimuth factor, 1 / d^2 per path (paths, n), elevation factors
    (classes, paths, n), eq. 3's sums (antennas, n)."""
    n = work.shape[1]
    e0 = 5 + n_paths
    e1 = e0 + n_class * n_paths
    return (
        work[0], work[1], work[2], work[3], work[4], work[5:e0],
        work[e0:e1].reshape((n_class, n_paths, n)), work[e1:],
    )  # fmt: skip


def uhf_disagreements(
    xy: FloatArray,
    antenna_group: IntArray,
    mount: FloatArray,
    bore: FloatArray,
    patch: FloatArray,
    elev_class: IntArray,
    class_group: IntArray,
    class_vbw: FloatArray,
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
    threshold_offset_db: FloatArray,
) -> NDArray[np.int64]:
    """:func:`uhf_count` into a new array."""
    wrong = np.empty(xy.shape[0], dtype=np.int64)
    uhf_count(
        xy, antenna_group, mount, bore, patch, elev_class, class_group, class_vbw, image_z,
        bounces, reflection_loss_db, frequency_hz, speed_of_light, min_path_m, base_dbm,
        antenna, tx_power_dbm, read, threshold_offset_db, wrong,
    )  # fmt: skip
    return wrong


def uhf_sweep_ok(antenna: IntArray, tx_power_dbm: FloatArray, n_ant: int) -> bool:
    """Whether every antenna index is in [0, ``n_ant``) and every power finite (the checks of
    ``UhfTagFilter._check_sweep`` on a sweep already in the kernel's layout)."""
    for k in range(antenna.size):
        if antenna[k] < 0 or antenna[k] >= n_ant or not math.isfinite(tx_power_dbm[k]):
            return False
    return True


def uhf_pack_model(
    model: tuple[Any, ...], log_hit: float, log_miss: float, cell: float
) -> tuple[IntArray, FloatArray, FloatArray, FloatArray]:
    """The arguments of :func:`uhf_disagreements` that describe the model (``model``: from
    ``antenna_group`` to ``base_dbm``), eq. 2's factors and the cluster cell packed for
    :func:`uhf_update` (fewer arguments, a cheaper call): (``model_i``, ``model_f``,
    ``mount``, ``patch``)."""
    group, mount, bore, patch, elev_class, class_group, class_vbw, image_z, bounces = model[:9]
    scalars = (*model[9:], log_hit, log_miss, cell)
    model_i = np.concatenate([group, elev_class, class_group]).astype(np.intp)
    model_f = np.concatenate([scalars, bore, class_vbw, image_z, bounces]).astype(float)
    return model_i, model_f, np.ascontiguousarray(mount), np.ascontiguousarray(patch)


def uhf_update(
    xy: FloatArray,
    off: FloatArray,
    log_w: FloatArray,
    xy_out: FloatArray,
    off_out: FloatArray,
    w: FloatArray,
    work: FloatArray,
    wrong: NDArray[np.int64],
    model_i: IntArray,
    model_f: FloatArray,
    mount: FloatArray,
    patch: FloatArray,
    antenna: IntArray,
    tx_power_dbm: FloatArray,
    read: NDArray[np.bool_],
    threshold_offset_db: FloatArray,
    resample: bool,
    u0: float,
    out: FloatArray,
) -> int:
    """One sweep of ``UhfTagFilter.update_observation`` in one call: per block of
    :data:`UHF_BLOCK` particles the disagreements (:func:`uhf_count_block`, scratch the
    rows of ``work``, :func:`uhf_scratch_views`; counts into ``wrong``, one block long) and
    eq. 2 added to ``log_w`` (in place); then the weights normalised into ``w`` (max
    subtracted, as :func:`rfidloc.core.particles.normalise_log_weights`), with ``resample``
    the low-variance selection of :func:`low_variance_index` for the offset ``u0`` gathered
    into ``xy_out``/``off_out`` (``log_w`` then zero, ``w`` uniform), and the status
    statistics of the resulting set (:func:`xy_cov`, :func:`mode_split_stats`).

    ``out`` receives (fewest disagreements, largest eq. 2 log-likelihood, sqrt of the top
    eigenvalue of cov_xy, second mode weight, Ashman's D, mode spread). Returns 0, or before
    touching anything 1 for an antenna index out of range, 2 for a non-finite power. The
    model comes packed (:func:`uhf_pack_model`).
    """
    n_ant = patch.shape[0]
    n_class = model_i.size - 2 * n_ant
    antenna_group = model_i[:n_ant]
    elev_class = model_i[n_ant : 2 * n_ant]
    class_group = model_i[2 * n_ant :]
    reflection_loss_db, frequency_hz, speed_of_light, min_path_m = model_f[:4]
    base_dbm, log_hit, log_miss, cell = model_f[4:8]
    bore = model_f[8 : 8 + n_ant]
    class_vbw = model_f[8 + n_ant : 8 + n_ant + n_class]
    n_paths = (model_f.size - 8 - n_ant - n_class) // 2
    image_z = model_f[8 + n_ant + n_class : 8 + n_ant + n_class + n_paths]
    bounces = model_f[8 + n_ant + n_class + n_paths :]
    n = xy.shape[0]
    n_att = antenna.size
    for k in range(n_att):
        if antenna[k] < 0 or antenna[k] >= bore.size:
            return 1
        if not math.isfinite(tx_power_dbm[k]):
            return 2
    prep = uhf_prepare(
        antenna_group, mount, bore, patch, elev_class, class_group, class_vbw, image_z, bounces,
        reflection_loss_db, frequency_hz, speed_of_light, base_dbm, antenna, tx_power_dbm, read,
    )  # fmt: skip
    scratch = uhf_scratch_views(work, image_z.size, class_vbw.size)
    best = n_att
    max_ll = -np.inf
    max_w = -np.inf
    block = work.shape[1]
    for lo_ in range(0, n, block):
        lo = np.uint64(lo_)
        m = np.uint64(min(lo_ + block, n) - lo_)
        uhf_count_block(
            lo, m, xy, antenna_group, mount, bore, elev_class, class_group, image_z, min_path_m,
            threshold_offset_db, prep, scratch, wrong,
        )  # fmt: skip
        for i in range(m):
            wr = wrong[i]
            best = min(best, wr)
            ll = (n_att - wr) * log_hit + wr * log_miss
            max_ll = max(max_ll, ll)
            lw = log_w[lo + i] + ll
            log_w[lo + i] = lw
            max_w = max(max_w, lw)
    normalise_log_into(log_w, max_w, w)
    pts = xy
    if resample:
        k = 0
        cum = w[0]
        for j in range(n):  # Thrun et al. Table 4.4, the cumulative sum as low_variance_index
            u = (u0 + j) / n
            while k < n - 1 and cum < u:
                k += 1
                cum += w[k]
            xy_out[j, 0] = xy[k, 0]
            xy_out[j, 1] = xy[k, 1]
            off_out[j] = off[k]
        for i in range(n):
            log_w[i] = 0.0
            w[i] = 1.0 / n
        pts = xy_out
    cov = xy_cov(pts, w)
    a_, b_, d_ = cov[0, 0], cov[0, 1], cov[1, 1]
    top = 0.5 * (a_ + d_) + math.sqrt(0.25 * (a_ - d_) ** 2 + b_ * b_)
    second, sep, spread = mode_split_stats(pts, w, cell)
    out[0] = best
    out[1] = max_ll
    out[2] = math.sqrt(max(top, 0.0))
    out[3] = second
    out[4] = sep
    out[5] = spread
    return 0


def mode_split_stats(xy: FloatArray, w: FloatArray, cell: float) -> tuple[float, float, float]:
    """:func:`rfidloc.core.particles.mode_split` of normalised weights ``w``: AMCL's clusters
    (8-connected occupied cells of a ``cell`` grid, labelled in raster order like
    ``scipy.ndimage.label``), the heaviest two (ties to the higher label) and Ashman's D
    between them; returns (second weight, D, spread), zeros without a second cluster."""
    n = xy.shape[0]
    ix = np.empty(n, dtype=np.int64)
    iy = np.empty(n, dtype=np.int64)
    for i in range(n):  # floor as integers by the bits of floor + 1.5 * 2^52 (vectorises)
        ix[i] = f64_bits(np.floor(xy[i, 0] / cell) + _MAGIC) - _MAGIC_BITS
        iy[i] = f64_bits(np.floor(xy[i, 1] / cell) + _MAGIC) - _MAGIC_BITS
    x0 = y0 = np.iinfo(np.int64).max
    x1 = y1 = np.iinfo(np.int64).min
    for i in range(n):
        x0 = min(x0, ix[i])
        x1 = max(x1, ix[i])
        y0 = min(y0, iy[i])
        y1 = max(y1, iy[i])
    nx = x1 - x0 + 1
    ny = y1 - y0 + 1
    if nx * ny > 4_000_000:  # absurdly spread: one cluster (as cluster_labels)
        return 0.0, 0.0, 0.0
    # the grid with a free border, flat: cell (a, b) at (a + 1) * wd + b + 1
    wd = ny + 2
    grid = np.zeros((nx + 2) * wd, dtype=np.int64)  # 0 free, -1 occupied, k > 0 label
    for i in range(n):
        ix[i] = (ix[i] - x0 + 1) * wd + iy[i] - y0 + 1
        grid[ix[i]] = -1
    stack = np.empty(n, dtype=np.int64)
    n_lab = 0
    for a in range(nx):
        for b in range(ny):
            c0 = (a + 1) * wd + b + 1
            if grid[c0] != -1:
                continue
            n_lab += 1
            grid[c0] = n_lab
            stack[0] = c0
            top = 1
            while top > 0:
                top -= 1
                c = stack[top]
                for q in (c - wd - 1, c - wd, c - wd + 1, c - 1, c + 1, c + wd - 1, c + wd,
                          c + wd + 1):  # fmt: skip
                    if grid[q] == -1:
                        grid[q] = n_lab
                        stack[top] = q
                        top += 1
    if n_lab <= 1:
        return 0.0, 0.0, 0.0
    lab = iy  # reused
    mass = np.zeros(n_lab + 1)
    k = 0
    acc = 0.0  # mass[k] in a register while the label repeats (the same sums, in order)
    for i in range(n):
        kn = grid[ix[i]]
        lab[i] = kn
        if kn != k:
            mass[k] = acc
            k = kn
            acc = mass[k]
        acc += w[i]
    mass[k] = acc
    first = 0
    for k in range(n_lab + 1):
        if mass[k] >= mass[first]:
            first = k
    second = 0 if first != 0 else 1
    for k in range(n_lab + 1):
        if k != first and mass[k] >= mass[second]:
            second = k
    if mass[second] <= 0.0:
        return 0.0, 0.0, 0.0
    floor = cell * cell / 12.0
    mus = np.zeros((2, 2))
    covs = np.zeros((2, 3))  # xx, xy, yy
    for j in range(2):
        k = first if j == 0 else second
        mx = my = 0.0
        for i in range(n):
            if lab[i] == k:
                wk = w[i] / mass[k]
                mx += wk * xy[i, 0]
                my += wk * xy[i, 1]
        sxx = sxy = syy = 0.0
        for i in range(n):
            if lab[i] == k:
                wk = w[i] / mass[k]
                ex = xy[i, 0] - mx
                ey = xy[i, 1] - my
                sxx += wk * ex * ex
                sxy += wk * ex * ey
                syy += wk * ey * ey
        mus[j, 0], mus[j, 1] = mx, my
        covs[j, 0], covs[j, 1], covs[j, 2] = sxx + floor, sxy, syy + floor
    spread = 0.0
    for j in range(2):
        a_, b_, d_ = covs[j, 0], covs[j, 1], covs[j, 2]
        t = 0.5 * (a_ + d_) + math.sqrt(0.25 * (a_ - d_) ** 2 + b_ * b_)
        spread = max(spread, math.sqrt(max(t, 0.0)))
    gx = mus[1, 0] - mus[0, 0]
    gy = mus[1, 1] - mus[0, 1]
    dist = math.hypot(gx, gy)
    if dist == 0.0:
        return mass[second], 0.0, spread
    ux, uy = gx / dist, gy / dist
    s2 = 0.0
    for j in range(2):  # u' cov_j u, without the floor, then 2 floor
        s2 += (covs[j, 0] - floor) * ux * ux + 2.0 * covs[j, 1] * ux * uy
        s2 += (covs[j, 2] - floor) * uy * uy
    s2 += 2.0 * floor
    return mass[second], math.sqrt(2.0) * dist / math.sqrt(s2), spread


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


def rssi_grid_moments(
    means: FloatArray,
    read: IntArray,
    m: FloatArray,
    w: FloatArray,
    nu: float,
    profile: bool,
    block: IntArray,
    origin: FloatArray,
) -> FloatArray:
    """Mean and covariance of the posterior of :mod:`rfidloc.core.estimators.fixed_tag`
    (eq. 3, or 3t for ``nu > 0``, without the censored term) over the cells ``i0 <= i < i1``,
    ``j0 <= j < j1`` (``block`` = i0, i1, j0, j1, di, dj) of a regular grid: ``means`` (K,
    ni, nj) eq. 1 at the cells, cell ``(i, j)`` at ``x0 + (i + di + 0.5) sx``, ``y0 + (j +
    dj + 0.5) sy`` (``origin`` = x0, y0, sx, sy); ``read`` the read antennas, ``m`` their mean
    RSSI, ``w`` their ``1 / v_a``; ``profile``: the common offset ``c`` profiled out.
    Returns (mean x, mean y, cxx, cxy, cyy), no cell term.

    Every loop runs along a row of cells (``j``) into per-column sums (no reduction over
    ``j`` until the end), so it vectorises; the moments are sums of powers of the offsets
    from the block's centre (the central moments follow)."""
    i0, i1, j0, j1, di, dj = block[0], block[1], block[2], block[3], block[4], block[5]
    ni = i1 - i0
    nj = j1 - j0
    k = read.size
    x0, y0, sx, sy = origin[0], origin[1], origin[2], origin[3]
    xc = x0 + (0.5 * (i0 + i1 - 1) + di + 0.5) * sx
    yc = y0 + (0.5 * (j0 + j1 - 1) + dj + 0.5) * sy
    sum_w = 0.0
    for a in range(k):
        sum_w += w[a]
    ll = np.zeros((ni, nj))
    c = np.zeros(nj)
    top = np.full(nj, -np.inf)
    h = 0.5 * (nu + 1.0)
    for i in range(ni):
        if profile:
            for j in range(nj):
                c[j] = 0.0
            for a in range(k):
                ma = m[a]
                wa = w[a]
                ra = read[a]
                for j in range(nj):
                    c[j] += (ma - means[ra, i0 + i, j0 + j]) * wa
            for j in range(nj):
                c[j] /= sum_w
        for a in range(k):
            ma = m[a]
            wa = w[a]
            ra = read[a]
            if nu > 0.0:
                t = wa / (nu - 2.0)
                for j in range(nj):
                    r = ma - means[ra, i0 + i, j0 + j] - c[j]
                    ll[i, j] -= h * math.log1p(r * r * t)
            else:
                for j in range(nj):
                    r = ma - means[ra, i0 + i, j0 + j] - c[j]
                    ll[i, j] -= 0.5 * (r * r) * wa
        for j in range(nj):
            top[j] = max(top[j], ll[i, j])
    best = -np.inf
    for j in range(nj):
        best = max(best, top[j])
    s0 = np.zeros(nj)  # per column: sum e, sum e dx, sum e dx^2
    s1 = np.zeros(nj)
    s2 = np.zeros(nj)
    for i in range(ni):
        dx = x0 + (i0 + i + di + 0.5) * sx - xc
        for j in range(nj):
            e = exp_neg(ll[i, j] - best)
            s0[j] += e
            s1[j] += e * dx
            s2[j] += e * (dx * dx)
    sw = ex = ey = exx = exy = eyy = 0.0
    for j in range(nj):
        dy = y0 + (j0 + j + dj + 0.5) * sy - yc
        sw += s0[j]
        ex += s1[j]
        ey += s0[j] * dy
        exx += s2[j]
        exy += s1[j] * dy
        eyy += s0[j] * (dy * dy)
    ex /= sw
    ey /= sw
    res = np.empty(5)
    res[0] = xc + ex
    res[1] = yc + ey
    res[2] = exx / sw - ex * ex
    res[3] = exy / sw - ex * ey
    res[4] = eyy / sw - ey * ey
    return res


def rssi_grid_posterior(
    means: FloatArray,
    read: IntArray,
    m: FloatArray,
    w: FloatArray,
    nu: float,
    profile: bool,
    xy: FloatArray,
    mass: float,
) -> tuple[FloatArray, NDArray[np.bool_], FloatArray]:
    """The coarse grid's posterior of :mod:`rfidloc.core.estimators.fixed_tag` in one pass:
    eq. 3 (3t for ``nu > 0``, without the censored term) at the cells ``xy`` (n, 2), ``means``
    (n, K) eq. 1 there (``read``, ``m``, ``w``, ``profile`` as in :func:`rssi_grid_moments`),
    normalised; returns the weights, the highest-weight cells holding ``mass`` of them (as
    ``fixed_tag.hpd_mask``; ties at the cut: the lower index first) and (mean x, mean y, cxx,
    cxy, cyy), no cell term."""
    n = means.shape[0]
    k = read.size
    sum_w = 0.0
    for a in range(k):
        sum_w += w[a]
    h = 0.5 * (nu + 1.0)
    ll = np.empty(n)
    best = -np.inf
    for i in range(n):
        c = 0.0
        if profile:
            for a in range(k):
                c += (m[a] - means[i, read[a]]) * w[a]
            c /= sum_w
        s = 0.0
        for a in range(k):
            r = m[a] - means[i, read[a]] - c
            if nu > 0.0:
                s -= h * math.log1p(r * r * (w[a] / (nu - 2.0)))
            else:
                s -= 0.5 * (r * r) * w[a]
        ll[i] = s
        best = max(best, s)
    weight = np.empty(n)
    total = 0.0
    for i in range(n):
        weight[i] = exp_neg(ll[i] - best)
        total += weight[i]
    mx = my = 0.0
    for i in range(n):
        weight[i] /= total
        mx += weight[i] * xy[i, 0]
        my += weight[i] * xy[i, 1]
    cxx = cxy = cyy = 0.0
    for i in range(n):
        ex = xy[i, 0] - mx
        ey = xy[i, 1] - my
        cxx += weight[i] * (ex * ex)
        cxy += weight[i] * (ex * ey)
        cyy += weight[i] * (ey * ey)
    # The cells above 1e-3 / n hold over 0.999 of the weight, so the cut falls among them:
    # only they are sorted (stably, from index order, as a stable sort of all cells orders
    # them), all cells only if the cut is not reached there.
    hpd = np.zeros(n, dtype=np.bool_)
    for tail in (1e-3 / n, -1.0):
        cand = np.flatnonzero(weight > tail)
        order = cand[np.argsort(-weight[cand], kind="mergesort")]
        acc = 0.0
        keep = order.size
        for q in range(order.size):
            acc += weight[order[q]]
            if acc >= mass:
                keep = q + 1
                break
        if acc >= mass or tail < 0.0:
            for q in range(keep):
                hpd[order[q]] = True
            break
    stats = np.empty(5)
    stats[0], stats[1], stats[2], stats[3], stats[4] = mx, my, cxx, cxy, cyy
    return weight, hpd, stats
