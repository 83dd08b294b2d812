"""Compiled (Numba) kernel of the map matcher's validity-set evidence (Saab & Msheik).

:func:`set_evidence` is the NumPy path of
:meth:`rfidloc.core.estimators.map_match.MapMatcher._set_evidence` on one table in one pass:
eq. 14 against every cell, the cells with ``E <= C`` (eq. 19), the unweighted moments of
their origin poses, and the set's connected parts (26-neighbours in ``(d, phi, theta)``
index space, theta wrapping round) with the moments of the two largest. The same cells,
counts and parts as the NumPy path (``E^2`` is summed in the same order with no fused
multiply-add, so the comparison with ``C^2`` is the same), the moments equal up to summation
order of the covariance's sums (the means bit for bit, on cells sorted as the NumPy path
sorts them). The scan skips the ``(d, phi)`` runs of headings whose per-tag power ranges
lie farther than C from the reading (:attr:`PowerMap.block_bounds`), and the parts are found by
theta runs (:func:`_run_parts`); both give the full scan's cells and parts.
:func:`set_evidence_many` is the same for many readings in one call (the objects of one
reader round).

The functions are plain Python; :func:`compiled` imports ``numba`` and compiles it
(``njit(cache=True, nogil=True)``) on first use, so the core imports without numba.
"""

from __future__ import annotations

import functools
import math
import types
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rfidloc.core.kernels import NEEDS_NUMBA

FloatArray = NDArray[np.float64]

#: Layout of :func:`set_evidence`'s result (float64 vector).
N_CELLS, N_PARTS, SIZE_1, SIZE_2 = 0, 1, 2, 3
MEAN, COV = 4, 7  # the whole set: mean (3), covariance (3 x 3, row-major)
MEAN_1, COV_1 = 16, 19  # the largest part
MEAN_2, COV_2 = 28, 31  # the second largest
OUT_SIZE = 40


def _block(a: FloatArray, lo: int, n: int) -> float:
    """NumPy's pairwise sum of ``a[lo:lo + n]`` for ``n <= 128``: 8 lanes, then the rest."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


def _pairwise(a: FloatArray, n: int) -> float:
    """``numpy.sum(a[:n])`` bit for bit: NumPy's pairwise summation (blocks of up to 128,
    halves split at a multiple of 8), its recursion walked with an explicit stack."""
    if n <= 128:
        return _block(a, 0, n)
    st_lo = np.empty(64, np.int64)
    st_n = np.empty(64, np.int64)
    st_stage = np.zeros(64, np.int64)
    st_left = np.zeros(64)
    top = 0
    st_lo[0], st_n[0] = 0, n
    ret = 0.0
    while top >= 0:
        lo, m = st_lo[top], st_n[top]
        if m <= 128:
            ret = _block(a, lo, m)
            top -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if st_stage[top] == 0:  # the left half first
            st_stage[top] = 1
            top += 1
            st_lo[top], st_n[top], st_stage[top] = lo, n2, 0
        elif st_stage[top] == 1:  # then the right half
            st_left[top] = ret
            st_stage[top] = 2
            top += 1
            st_lo[top], st_n[top], st_stage[top] = lo + n2, m - n2, 0
        else:
            ret = st_left[top] + ret
            top -= 1
    return ret


def _wrap_shifted(x: float, two_pi: float) -> float:
    """``x % two_pi`` (Python's and NumPy's float remainder) bit for bit, without a
    division for ``-two_pi < x < 2 * two_pi`` (a heading difference plus pi): ``fmod`` is
    ``x`` there, or ``x - two_pi`` (exact, Sterbenz), and a negative remainder gains
    ``two_pi``."""
    if 0.0 < x < two_pi:
        return x
    if two_pi <= x < 2.0 * two_pi:
        return x - two_pi
    if -two_pi < x < 0.0:
        return x + two_pi
    return x % two_pi


def _moments(
    frames: FloatArray, cells: NDArray[np.int64], sel: NDArray[np.int64], part: int, out: FloatArray
) -> None:
    """Unweighted mean and covariance (written to ``out[0:3]``, ``out[3:12]``) of the
    origin poses of the ``cells`` whose ``sel`` equals ``part`` (every cell for -1), as
    ``MapMatcher._set_moments`` on the same cells in the same order: the means bit for bit
    (NumPy's summation, :func:`_pairwise`), so the wrapped heading deviations are too;
    the covariance's sums in order (``dev @ dev.T`` is BLAS's)."""
    v = np.empty((4, cells.size))
    n = 0
    for i in range(cells.size):
        if part >= 0 and sel[i] != part:
            continue
        k = cells[i]
        v[0, n] = frames[0, k]
        v[1, n] = frames[1, k]
        v[2, n] = frames[3, k]
        v[3, n] = frames[4, k]
        n += 1
    _mean_of(v, n, out)
    acc = np.zeros(6)
    for i in range(cells.size):
        if part >= 0 and sel[i] != part:
            continue
        _accumulate(frames, cells[i], out, acc)
    _cov_of(acc, n, out)


def _mean_of(v: FloatArray, n: int, out: FloatArray) -> None:
    """``out[0:3]``: the mean x, y and circular heading of the ``n`` gathered columns of
    ``v`` (x, y, cos, sin), summed as NumPy sums (:func:`_pairwise`)."""
    out[0] = _pairwise(v[0], n) / n
    out[1] = _pairwise(v[1], n) / n
    out[2] = math.atan2(_pairwise(v[3], n), _pairwise(v[2], n))


def _accumulate(frames: FloatArray, k: int, out: FloatArray, acc: FloatArray) -> None:
    """Add cell ``k``'s deviation products from the mean ``out[0:3]`` to ``acc`` (6 sums)."""
    two_pi = 2.0 * math.pi
    dx = frames[0, k] - out[0]
    dy = frames[1, k] - out[1]
    dh = _wrap_shifted(frames[2, k] - out[2] + math.pi, two_pi) - math.pi
    acc[0] += dx * dx
    acc[1] += dx * dy
    acc[2] += dx * dh
    acc[3] += dy * dy
    acc[4] += dy * dh
    acc[5] += dh * dh


def _cov_of(acc: FloatArray, n: int, out: FloatArray) -> None:
    """``out[3:12]``: the covariance (row-major) from the 6 sums of :func:`_accumulate`."""
    out[3] = acc[0] / n
    out[4] = acc[1] / n
    out[5] = acc[2] / n
    out[6] = acc[1] / n
    out[7] = acc[3] / n
    out[8] = acc[4] / n
    out[9] = acc[2] / n
    out[10] = acc[4] / n
    out[11] = acc[5] / n


def _find(parent: NDArray[np.int64], i: int) -> int:
    """Root of ``i`` in the union-find forest (path halving)."""
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def _scan(
    powers: FloatArray,
    reading: FloatArray,
    c2: float,
    bounds: FloatArray,
    pos: NDArray[np.int64],
    cells: NDArray[np.int64],
) -> int:
    """Eq. 14 against every cell of the blocks ``bounds`` cannot rule out; the cells with
    ``E^2 <= c2`` into ``cells`` (in order) and their places into ``pos`` (-1 elsewhere).

    A block is ruled out when the squared distance of ``reading`` from its per-tag power
    ranges exceeds ``c2`` by a relative 1e-6, far above rounding: each of its cells has a
    larger E, so the cells found are those of the full scan."""
    m, k_all = powers.shape
    n_blocks = bounds.shape[2]
    block = k_all // n_blocks
    limit = c2 * (1.0 + 1e-6) + 1e-300
    e2 = np.empty(block)
    pos[:] = -1
    n = 0
    for b in range(n_blocks):
        lb = 0.0
        for j in range(m):
            g = bounds[j, 0, b] - reading[j]
            if g <= 0.0:
                g = reading[j] - bounds[j, 1, b]
            if g > 0.0:
                lb += g * g
        lo = b * block
        if lb > limit:
            continue
        r0 = reading[0]
        for i in range(block):  # E^2 tag by tag, each loop vectorised, the sum in tag order
            d = powers[0, lo + i] - r0
            e2[i] = d * d
        for j in range(1, m):
            rj = reading[j]
            for i in range(block):
                d = powers[j, lo + i] - rj
                e2[i] += d * d
        for i in range(block):
            if e2[i] <= c2:
                pos[lo + i] = n
                cells[n] = lo + i
                n += 1
    return n


def set_evidence(
    powers: FloatArray,
    reading: FloatArray,
    c2: float,
    frames: FloatArray,
    n_d: int,
    n_phi: int,
    n_theta: int,
    bounds: FloatArray,
) -> FloatArray:
    """The validity set of ``reading`` on one table: its size, moments and largest parts.

    ``powers`` (M, K) the table, ``c2`` = C^2, ``frames`` (5, K) the cells' origin poses
    (x, y, heading, cos, sin; :meth:`PowerMap.origin_frames`), ``bounds`` the table's
    :attr:`PowerMap.block_bounds` (over blocks of ``n_theta`` cells). The result's layout is the
    module's constants; the moments are set for 2 or more cells, the parts' for 2 or more
    parts (the largest by size, ties to the part whose lowest cell comes later, as the
    NumPy path's stable sort of the parts numbered by their lowest cell).
    """
    out = np.zeros(OUT_SIZE)
    pos = np.empty(powers.shape[1], np.int64)
    cells = np.empty(powers.shape[1], np.int64)
    _set_evidence_into(powers, reading, c2, frames, n_d, n_phi, n_theta, bounds, pos, cells, out)
    return out


def set_evidence_many(
    powers: FloatArray,
    readings: FloatArray,
    c2: FloatArray,
    frames: FloatArray,
    n_d: int,
    n_phi: int,
    n_theta: int,
    bounds: FloatArray,
) -> FloatArray:
    """:func:`set_evidence` for each row of ``readings`` (N, M) with its own ``c2[i]``, in
    one call (N, OUT_SIZE): the sets of one reader round's objects on a shared table."""
    out = np.zeros((readings.shape[0], OUT_SIZE))
    pos = np.empty(powers.shape[1], np.int64)
    cells = np.empty(powers.shape[1], np.int64)
    for i in range(readings.shape[0]):
        _set_evidence_into(
            powers, readings[i], c2[i], frames, n_d, n_phi, n_theta, bounds, pos, cells, out[i]
        )
    return out


def _set_evidence_into(
    powers: FloatArray,
    reading: FloatArray,
    c2: float,
    frames: FloatArray,
    n_d: int,
    n_phi: int,
    n_theta: int,
    bounds: FloatArray,
    pos: NDArray[np.int64],
    cells: NDArray[np.int64],
    out: FloatArray,
) -> None:
    """:func:`set_evidence` into ``out`` (zeros) with work buffers ``pos``, ``cells``."""
    n = _scan(powers, reading, c2, bounds, pos, cells)
    out[N_CELLS] = n
    if n >= 2:
        _evidence(cells[:n], cells[:n], pos, frames, n_d, n_phi, n_theta, out)


def set_evidence_cells(
    cells: NDArray[np.int64],
    frames: FloatArray,
    n_cells: int,
    n_d: int,
    n_phi: int,
    n_theta: int,
) -> FloatArray:
    """:func:`set_evidence` for a set found otherwise (sorted ``cells`` of a table of
    ``n_cells``, e.g. by its k-d tree), ``frames`` (5, n) their origin poses in that order."""
    n = cells.size
    out = np.zeros(OUT_SIZE)
    out[N_CELLS] = n
    if n >= 2:
        pos = np.full(n_cells, -1, np.int64)
        for i in range(n):
            pos[cells[i]] = i
        _evidence(cells, np.arange(n), pos, frames, n_d, n_phi, n_theta, out)
    return out


def _cell_parts(
    cells: NDArray[np.int64], pos: NDArray[np.int64], n_phi: int, n_theta: int
) -> NDArray[np.int64]:
    """The union-find forest of the set's connected parts over its cells (26-neighbours,
    theta cyclic): each pair of neighbours joined once."""
    n = cells.size
    parent = np.arange(n)
    for i in range(n):  # each pair once: the neighbours at d - 1, and at d the phi - 1 ones
        k = cells[i]
        t = k % n_theta
        b = (k // n_theta) % n_phi
        a = k // (n_theta * n_phi)
        ri = _find(parent, i)
        dt0 = -1
        if t >= 1 and i >= 1 and cells[i - 1] == k - 1:
            # the cell before in theta is in the set: joined to it, k needs only its
            # neighbours at t + 1 (those at t - 1 and t are the cell before's too)
            rq = _find(parent, i - 1)
            if ri < rq:
                parent[rq] = ri
            else:
                parent[ri] = rq
                ri = rq
            dt0 = 1
        for da in range(-1, 1):
            aa = a + da
            if aa < 0:
                continue
            for db in range(-1, 2):
                if da == 0 and db == 1:
                    break
                bb = b + db
                if bb < 0 or bb >= n_phi:
                    continue
                base = (aa * n_phi + bb) * n_theta
                for dt in range(dt0, 2):
                    if da == 0 and db == 0 and dt >= 0:
                        continue
                    tt = t + dt
                    if tt < 0:
                        tt += n_theta
                    elif tt >= n_theta:
                        tt -= n_theta
                    q = pos[base + tt]
                    if q >= 0:
                        rq = _find(parent, q)
                        if ri != rq:  # the lower root stays: a part's root is its lowest
                            if ri < rq:
                                parent[rq] = ri
                            else:
                                parent[ri] = rq
                                ri = rq
    return parent


def _run_parts(cells: NDArray[np.int64], n_d: int, n_phi: int, n_theta: int) -> NDArray[np.int64]:
    """:func:`_cell_parts` by theta runs (``n_theta <= 62``): the runs of consecutive
    headings of one ``(d, phi)`` are joined among themselves, across the seam, and to
    the runs of the neighbouring ``(d, phi)`` whose headings they touch (a run's heading
    mask widened by one each way, cyclic). Returns the forest over the runs, each cell
    mapped to its run's entry (the same parts as cell by cell)."""
    n = cells.size
    run_of = np.empty(n, np.int64)
    r_blk = np.empty(n, np.int64)
    r_mask = np.empty(n, np.int64)
    n_runs = 0
    for i in range(n):
        k = cells[i]
        if i > 0 and cells[i - 1] == k - 1 and k % n_theta != 0:
            r_mask[n_runs - 1] |= np.int64(1) << (k % n_theta)
        else:
            r_blk[n_runs] = k // n_theta
            r_mask[n_runs] = np.int64(1) << (k % n_theta)
            n_runs += 1
        run_of[i] = n_runs - 1
    n_blocks = n_d * n_phi
    first = np.full(n_blocks, -1, np.int64)
    last = np.full(n_blocks, -1, np.int64)
    for r in range(n_runs):
        if first[r_blk[r]] < 0:
            first[r_blk[r]] = r
        last[r_blk[r]] = r
    parent = np.arange(n_runs)
    top = np.int64(1) << (n_theta - 1)
    full = (top << 1) - 1
    for r in range(n_runs):
        blk = r_blk[r]
        m = r_mask[r]
        if r == last[blk] and r != first[blk] and m & top and r_mask[first[blk]] & 1:
            _union(parent, r, first[blk])  # the seam: heading n_theta - 1 touches 0
        wide = (m | (m << 1) | (m >> 1)) & full
        if m & 1:
            wide |= top
        if m & top:
            wide |= 1
        a = blk // n_phi
        b = blk - a * n_phi
        for da in range(-1, 1):  # the (d, phi) before this one: d - 1, and at d phi - 1
            aa = a + da
            if aa < 0:
                continue
            for db in range(-1, 2):
                if da == 0 and db >= 0:
                    break
                bb = b + db
                if bb < 0 or bb >= n_phi:
                    continue
                nb = aa * n_phi + bb
                if first[nb] < 0:
                    continue
                for q in range(first[nb], last[nb] + 1):
                    if wide & r_mask[q]:
                        _union(parent, r, q)
    out = np.empty(n, np.int64)
    for i in range(n):
        out[i] = _find(parent, run_of[i])
    return out


def _union(parent: NDArray[np.int64], i: int, j: int) -> None:
    """Join the trees of ``i`` and ``j`` (the lower root stays)."""
    ri = _find(parent, i)
    rj = _find(parent, j)
    if ri < rj:
        parent[rj] = ri
    elif rj < ri:
        parent[ri] = rj


def _evidence(
    cells: NDArray[np.int64],
    cols: NDArray[np.int64],
    pos: NDArray[np.int64],
    frames: FloatArray,
    n_d: int,
    n_phi: int,
    n_theta: int,
    out: FloatArray,
) -> None:
    """Moments and parts of a set of 2 or more sorted ``cells`` (``pos``: each table cell's
    place in ``cells`` or -1; ``cols``: each one's column of ``frames``) into ``out``."""
    n = cells.size
    if n_theta <= 62:
        roots = _run_parts(cells, n_d, n_phi, n_theta)
    else:
        parent = _cell_parts(cells, pos, n_phi, n_theta)
        roots = np.empty(n, np.int64)
        for i in range(n):
            roots[i] = _find(parent, i)
    # parts numbered by their lowest cell
    label = np.full(n, -1, np.int64)
    part = np.empty(n, np.int64)
    sizes = np.zeros(n, np.int64)
    n_parts = 0
    for i in range(n):  # first seen in cell order: numbered by their lowest cell
        r = roots[i]
        if label[r] < 0:
            label[r] = n_parts
            n_parts += 1
        part[i] = label[r]
        sizes[part[i]] += 1
    out[N_PARTS] = n_parts
    first = -1
    second = -1
    if n_parts >= 2:
        for p in range(n_parts):  # ascending order of (size, number): the last two
            if first < 0 or sizes[p] >= sizes[first]:
                second = first
                first = p
            elif second < 0 or sizes[p] >= sizes[second]:
                second = p
        out[SIZE_1] = sizes[first]
        out[SIZE_2] = sizes[second]
    # the moments of the set and of its two largest parts, in one gathering pass and one
    # pass of deviation products (each in cell order, as _moments)
    n1 = sizes[first] if n_parts >= 2 else 0
    n2 = sizes[second] if n_parts >= 2 else 0
    v = np.empty((4, n))
    v1 = np.empty((4, n1))
    v2 = np.empty((4, n2))
    i1 = 0
    i2 = 0
    for i in range(n):
        k = cols[i]
        x, y, c, s = frames[0, k], frames[1, k], frames[3, k], frames[4, k]
        v[0, i], v[1, i], v[2, i], v[3, i] = x, y, c, s
        if part[i] == first:
            v1[0, i1], v1[1, i1], v1[2, i1], v1[3, i1] = x, y, c, s
            i1 += 1
        elif part[i] == second:
            v2[0, i2], v2[1, i2], v2[2, i2], v2[3, i2] = x, y, c, s
            i2 += 1
    o = out[MEAN : MEAN + 12]
    o1 = out[MEAN_1 : MEAN_1 + 12]
    o2 = out[MEAN_2 : MEAN_2 + 12]
    _mean_of(v, n, o)
    if n_parts >= 2:
        _mean_of(v1, n1, o1)
        _mean_of(v2, n2, o2)
    acc = np.zeros(6)
    acc1 = np.zeros(6)
    acc2 = np.zeros(6)
    for i in range(n):
        k = cols[i]
        _accumulate(frames, k, o, acc)
        if part[i] == first:
            _accumulate(frames, k, o1, acc1)
        elif part[i] == second:
            _accumulate(frames, k, o2, acc2)
    _cov_of(acc, n, o)
    if n_parts >= 2:
        _cov_of(acc1, n1, o1)
        _cov_of(acc2, n2, o2)


@functools.cache
def compiled() -> SimpleNamespace:
    """:func:`set_evidence` compiled by Numba (no fastmath: eq. 14's sum is rounded as in
    the NumPy path, so the cells within C are the same)."""
    try:
        from numba import njit
    except ImportError as exc:
        raise ImportError(f"{NEEDS_NUMBA}: {exc}") from exc
    env = dict(globals())
    fns: tuple[Any, ...] = (_block, _pairwise, _find, _wrap_shifted, _mean_of, _accumulate)
    fns += (_cov_of, _moments, _union, _cell_parts, _run_parts, _evidence, _scan)
    fns += (_set_evidence_into,)
    fns += (set_evidence, set_evidence_many, set_evidence_cells)
    for f in fns:  # each sees the ones compiled before it
        g = types.FunctionType(f.__code__, env, f.__name__, f.__defaults__, f.__closure__)
        env[f.__name__] = njit(cache=True, nogil=True, error_model="numpy")(g)
    names: tuple[str, ...] = ("_pairwise", "_moments", "set_evidence")
    names += ("set_evidence_many", "set_evidence_cells")
    return SimpleNamespace(**{k: env[k] for k in names})
