"""An antenna's residual field: a Gaussian process of the RSSI model's error over the floor.

A calibrated model leaves at each surveyed point a mean residual (reads less the model) that
every read of the point shares. Where the antennas' real patterns and large reflections
make it vary slowly, neighbouring points share part of it, and a Gaussian process of it
(Ferris, Haehnel & Fox 2006, "Gaussian processes for signal strength-based location
estimation", RSS; Rasmussen & Williams 2006, *Gaussian Processes for Machine Learning*,
ch. 2 and 5) predicts it at a new place. The residuals ``y_j`` at points ``x_j`` of one
antenna are

    (1)  y = mu 1 + f + e,   f ~ GP(0, k),   k(x, x') = s^2 exp(-|x - x'|^2 / (2 l^2)),
         e ~ N(0, n^2 I)

(the squared-exponential kernel, length scale ``l``, signal variance ``s^2``, the nugget
``n^2`` holding what does not vary smoothly: fading, the sampling error of the mean). With
``K = k(X, X) + n^2 I`` and ``k_*`` the covariances of a point with the survey, the
prediction of the smooth part there (R&W eqs. 2.25-2.26) is

    (2)  m(x) = mu + k_*^T K^-1 (y - mu 1),   v(x) = s^2 - k_*^T K^-1 k_*.

``l`` and the signal share ``s^2 / (s^2 + n^2)`` are shared by the antennas fitted together
and each antenna has its own total variance ``s^2 + n^2`` (one that fits worse has larger
residuals), all maximising the marginal likelihood of the survey (R&W eq. 2.30, ``mu`` its
generalised least-squares value; :func:`fit_hyperparameters`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.optimize import minimize

FloatArray = NDArray[np.float64]


def _sq_dist(a: FloatArray, b: FloatArray) -> FloatArray:
    """Squared distances between the rows of ``a`` (n, 2) and ``b`` (m, 2), (n, m)."""
    out = (a * a).sum(axis=1)[:, None] + (b * b).sum(axis=1)[None, :] - 2.0 * (a @ b.T)
    return np.maximum(out, 0.0)


class ResidualField(BaseModel):
    """One antenna's residual field (module docstring, eqs. 1-2), world frame."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kernel: Literal["squared_exponential"] = "squared_exponential"
    length_scale_m: float = Field(gt=0.0, allow_inf_nan=False, description="l of eq. 1, m")
    variance_db2: float = Field(ge=0.0, allow_inf_nan=False, description="s^2 of eq. 1, dB^2")
    nugget_db2: float = Field(gt=0.0, allow_inf_nan=False, description="n^2 of eq. 1, dB^2")
    mean_db: float = Field(0.0, allow_inf_nan=False, description="mu of eq. 1, dB")
    points: tuple[tuple[float, float, float], ...] = Field(
        min_length=1,
        description="each surveyed point: x, y (world, m) and its mean residual (dB, reads "
        "less the calibrated model)",
    )

    def _solve(self, xy: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The Cholesky factor of ``K``, ``k_*`` of each point (n_pts, n) and the data."""
        q = np.asarray(xy, dtype=float).reshape(-1, 2)
        p = np.asarray(self.points, dtype=float)
        inv2l2 = 0.5 / self.length_scale_m**2
        k = self.variance_db2 * np.exp(-_sq_dist(p[:, :2], p[:, :2]) * inv2l2)
        k[np.diag_indices_from(k)] += self.nugget_db2
        ks = self.variance_db2 * np.exp(-_sq_dist(p[:, :2], q) * inv2l2)
        return np.asarray(np.linalg.cholesky(k), dtype=float), ks, np.asarray(p[:, 2], dtype=float)

    def mean(self, xy: ArrayLike) -> FloatArray:
        """``m`` of eq. 2 at points ``xy`` (n, 2): the predicted residual, dB."""
        low, ks, y = self._solve(xy)
        return np.asarray(self.mean_db + ks.T @ cho_solve((low, True), y - self.mean_db))

    def variance(self, xy: ArrayLike) -> FloatArray:
        """``v`` of eq. 2 at points ``xy`` (n, 2): the variance of the smooth part there (the
        nugget not included), dB^2."""
        low, ks, _ = self._solve(xy)
        w = solve_triangular(low, ks, lower=True)
        return np.asarray(np.maximum(self.variance_db2 - np.sum(w * w, axis=0), 0.0))

    def predict(self, xy: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Eq. 2 at points ``xy`` (n, 2): :meth:`mean` and :meth:`variance`."""
        return self.mean(xy), self.variance(xy)

    @property
    def signal_share(self) -> float:
        """``s^2 / (s^2 + n^2)``: the share of the residual's variance that varies smoothly."""
        return self.variance_db2 / (self.variance_db2 + self.nugget_db2)

    def variance_ratio(self, xy: ArrayLike) -> FloatArray:
        """``(n^2 + v(x)) / (n^2 + s^2)``: the share of the residual's variance that eq. 2
        leaves at each point (1 far from the survey)."""
        v = self.variance(xy)
        return np.asarray((self.nugget_db2 + v) / (self.nugget_db2 + self.variance_db2))


def _profile_nll(
    ell: float, share: float, groups: Sequence[tuple[FloatArray, FloatArray]]
) -> tuple[float, list[float]]:
    """Minus the log marginal likelihood (R&W eq. 2.30) summed over ``groups`` for the
    correlation ``share x exp(-d^2 / (2 l^2)) + (1 - share) I``, each group's mean ``mu``
    and total variance ``tau = s^2 + n^2`` at their maximum-likelihood values given it
    (profiled out in closed form); and those ``tau``."""
    total, taus = 0.0, []
    for d2, y in groups:
        k = share * np.exp(-0.5 * d2 / ell**2)
        k[np.diag_indices_from(k)] += 1.0 - share
        c = cho_factor(k, lower=True)
        one = np.ones(y.size)
        mu = float(one @ cho_solve(c, y)) / float(one @ cho_solve(c, one))
        z = y - mu
        tau = max(float(z @ cho_solve(c, z)) / y.size, 1e-12)
        taus.append(tau)
        total += 0.5 * y.size * (1.0 + math.log(2.0 * math.pi * tau))
        total += float(np.log(np.diag(c[0])).sum())
    return total, taus


def fit_hyperparameters(
    groups: Sequence[tuple[ArrayLike, ArrayLike]],
) -> tuple[float, float, list[float], float]:
    """Eq. 1's length scale ``l`` and signal share ``s^2 / (s^2 + n^2)``, shared by
    ``groups`` (each: points (n, 2) and their residuals (n,); groups of fewer than 3 points
    are left out), and each group's own total variance ``s^2 + n^2`` (an antenna that fits
    worse has larger residuals, smooth and not), by maximum marginal likelihood; and the gain
    in log likelihood over the nugget alone (share 0: white residuals, each group its own
    variance; a likelihood-ratio statistic of twice the gain, 2 parameters). Deterministic:
    a grid of ``l`` over 0.5-10 times the median nearest-neighbour spacing and of the share
    over 0.05-0.95, then L-BFGS-B from its best point (``l`` within 0.3-20 spacings, share at
    most 0.99)."""
    prepared: list[tuple[FloatArray, FloatArray]] = []
    spacing: list[float] = []
    for xy, y in groups:
        p = np.asarray(xy, dtype=float).reshape(-1, 2)
        v = np.asarray(y, dtype=float).reshape(-1)
        if v.size < 3:
            continue
        d2 = _sq_dist(p, p)
        prepared.append((d2, v))
        near = np.sqrt(np.where(np.eye(v.size, dtype=bool), np.inf, d2)).min(axis=1)
        spacing.append(float(np.median(near)))
    if not prepared:
        raise ValueError("residual field: no antenna has 3 or more surveyed points")
    h = float(np.median(spacing)) or 1.0
    white, _ = _profile_nll(h, 0.0, prepared)
    grid = [
        (_profile_nll(h * lf, share, prepared)[0], h * lf, share)
        for lf in np.geomspace(0.5, 10.0, 10)
        for share in np.linspace(0.05, 0.95, 7)
    ]
    _, ell0, share0 = min(grid)
    res = minimize(
        lambda x: _profile_nll(math.exp(x[0]), x[1], prepared)[0],
        np.array([math.log(ell0), share0]),
        method="L-BFGS-B",
        bounds=[(math.log(0.3 * h), math.log(20.0 * h)), (0.0, 0.99)],
    )
    ell, share = math.exp(float(res.x[0])), float(res.x[1])
    best, taus = _profile_nll(ell, share, prepared)
    if best > white:  # the nugget alone is the better fit
        ell, share, (best, taus) = h, 0.0, _profile_nll(h, 0.0, prepared)
    out, it = [], iter(taus)
    for _, y in groups:
        out.append(next(it) if np.asarray(y).size >= 3 else math.nan)
    return ell, share, out, white - best


def fit_fields(
    groups: Sequence[tuple[ArrayLike, ArrayLike]],
) -> tuple[list[ResidualField | None], float]:
    """One :class:`ResidualField` per group (None for a group of fewer than 3 points), with
    the hyperparameters of :func:`fit_hyperparameters` (``s^2 = share x tau``, ``n^2 = (1 -
    share) x tau``, at least 1e-6 of ``tau``), each ``mu`` its group's generalised
    least-squares mean; and the log-likelihood gain over the nugget alone."""
    ell, share, taus, gain = fit_hyperparameters(groups)
    out: list[ResidualField | None] = []
    for (xy, y), tau in zip(groups, taus, strict=True):
        p = np.asarray(xy, dtype=float).reshape(-1, 2)
        v = np.asarray(y, dtype=float).reshape(-1)
        if v.size < 3:
            out.append(None)
            continue
        s2, n2 = share * tau, max((1.0 - share) * tau, 1e-6 * tau)
        k = s2 * np.exp(-0.5 * _sq_dist(p, p) / ell**2)
        k[np.diag_indices_from(k)] += n2
        c = cho_factor(k, lower=True)
        one = np.ones(v.size)
        mu = float(one @ cho_solve(c, v)) / float(one @ cho_solve(c, one))
        pts = tuple((float(a), float(b), float(r)) for (a, b), r in zip(p, v, strict=True))
        out.append(
            ResidualField(
                length_scale_m=ell, variance_db2=s2, nugget_db2=n2, mean_db=mu, points=pts
            )
        )
    return out, gain


def cell_means(
    xy: ArrayLike, group: ArrayLike, cell: ArrayLike, residual_db: ArrayLike
) -> list[tuple[FloatArray, FloatArray]]:
    """Per group ``0..max(group)``: the points (n, 2) and mean residuals of its cells (reads
    sharing ``cell``, e.g. a survey position and tag), from one row per read."""
    p = np.asarray(xy, dtype=float).reshape(-1, 2)
    g = np.asarray(group, dtype=np.int64).reshape(-1)
    c = np.asarray(cell, dtype=np.int64).reshape(-1)
    r = np.asarray(residual_db, dtype=float).reshape(-1)
    out: list[tuple[FloatArray, FloatArray]] = []
    for k in range(int(g.max()) + 1 if g.size else 0):
        m = g == k
        cells, inv = np.unique(c[m], return_inverse=True)
        n = np.bincount(inv, minlength=cells.size)
        mean = np.bincount(inv, r[m], minlength=cells.size) / n
        pts = np.column_stack(
            [np.bincount(inv, p[m, 0], minlength=cells.size) / n,
             np.bincount(inv, p[m, 1], minlength=cells.size) / n]
        )  # fmt: skip
        out.append((pts, mean))
    return out
