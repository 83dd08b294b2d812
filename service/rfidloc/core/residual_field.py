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

``l``, ``s^2``, ``n^2`` maximise the marginal likelihood of the survey (R&W eq. 2.30, ``mu``
its generalised least-squares value), one set shared by the antennas fitted together
(:func:`fit_hyperparameters`).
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
    return np.asarray(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=-1), dtype=float)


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

    def predict(self, xy: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Eq. 2 at points ``xy`` (n, 2): the predicted residual ``m`` and the variance ``v``
        of its smooth part (the nugget not included)."""
        q = np.asarray(xy, dtype=float).reshape(-1, 2)
        p = np.asarray(self.points, dtype=float)
        inv2l2 = 0.5 / self.length_scale_m**2
        k = self.variance_db2 * np.exp(-_sq_dist(p[:, :2], p[:, :2]) * inv2l2)
        k[np.diag_indices_from(k)] += self.nugget_db2
        low = np.linalg.cholesky(k)
        ks = self.variance_db2 * np.exp(-_sq_dist(p[:, :2], q) * inv2l2)  # (n_pts, n)
        alpha = cho_solve((low, True), p[:, 2] - self.mean_db)
        w = solve_triangular(low, ks, lower=True)
        var = np.maximum(self.variance_db2 - np.sum(w * w, axis=0), 0.0)
        return self.mean_db + ks.T @ alpha, var

    def variance_ratio(self, xy: ArrayLike) -> FloatArray:
        """``(n^2 + v(x)) / (n^2 + s^2)``: the share of the residual's variance that eq. 2
        leaves at each point (1 far from the survey)."""
        _, v = self.predict(xy)
        return np.asarray((self.nugget_db2 + v) / (self.nugget_db2 + self.variance_db2))


def _nll(log_theta: FloatArray, groups: Sequence[tuple[FloatArray, FloatArray]]) -> float:
    """Minus the log marginal likelihood (R&W eq. 2.30) summed over ``groups``, each mean
    ``mu`` at its generalised least-squares value."""
    l2, s2, n2 = np.exp(log_theta)
    total = 0.0
    for d2, y in groups:
        k = s2 * np.exp(-0.5 * d2 / l2)
        k[np.diag_indices_from(k)] += n2
        try:
            c = cho_factor(k, lower=True)
        except np.linalg.LinAlgError:
            return math.inf
        one = np.ones(y.size)
        ki1, kiy = cho_solve(c, one), cho_solve(c, y)
        mu = float(one @ kiy) / float(one @ ki1)
        z = y - mu
        total += 0.5 * float(z @ cho_solve(c, z)) + float(np.log(np.diag(c[0])).sum())
        total += 0.5 * y.size * math.log(2.0 * math.pi)
    return total


def fit_hyperparameters(
    groups: Sequence[tuple[ArrayLike, ArrayLike]],
) -> tuple[float, float, float, float]:
    """``l``, ``s^2``, ``n^2`` of eq. 1 shared by ``groups`` (each: points (n, 2) and their
    residuals (n,)) by maximum marginal likelihood, and the gain in log likelihood over the
    nugget alone (``s^2 = 0``). Deterministic: L-BFGS-B from a fixed set of starts, ``l``
    within 0.3-20 times the median nearest-neighbour spacing, ``n^2`` at least 1e-4 of the
    residuals' variance."""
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
    var = float(np.mean([np.var(y) for _, y in prepared])) or 1.0
    h = float(np.median(spacing)) or 1.0
    bounds = [
        (2 * math.log(0.3 * h), 2 * math.log(20.0 * h)),
        (math.log(1e-6 * var), math.log(10.0 * var)),
        (math.log(1e-4 * var), math.log(10.0 * var)),
    ]
    best: tuple[float, FloatArray] | None = None
    for lf in (1.0, 3.0, 10.0):
        for share in (0.25, 0.75):
            x0 = np.log([lf * lf * h * h, share * var, (1.0 - share) * var])
            r = minimize(_nll, x0, args=(prepared,), method="L-BFGS-B", bounds=bounds)
            if best is None or r.fun < best[0]:
                best = (float(r.fun), np.asarray(r.x))
    assert best is not None
    l2, s2, n2 = np.exp(best[1])
    nugget_only = sum(
        0.5 * y.size * (1.0 + math.log(2.0 * math.pi * max(float(np.var(y)), 1e-12)))
        for _, y in prepared
    )
    return math.sqrt(l2), float(s2), float(n2), nugget_only - best[0]


def fit_fields(
    groups: Sequence[tuple[ArrayLike, ArrayLike]],
) -> tuple[list[ResidualField | None], float]:
    """One :class:`ResidualField` per group (None for a group of fewer than 3 points), with
    the shared hyperparameters of :func:`fit_hyperparameters`, each ``mu`` its group's
    generalised least-squares mean; and the log-likelihood gain over the nugget alone."""
    ell, s2, n2, gain = fit_hyperparameters(groups)
    out: list[ResidualField | None] = []
    for xy, y in groups:
        p = np.asarray(xy, dtype=float).reshape(-1, 2)
        v = np.asarray(y, dtype=float).reshape(-1)
        if v.size < 3:
            out.append(None)
            continue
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
