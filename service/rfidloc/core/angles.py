"""Angle helpers: wrapping and circular statistics (radians throughout)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def wrap_angle(a: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap angles to [-pi, pi)."""
    w = (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi
    return float(w) if w.ndim == 0 else w


def angle_diff(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64] | float:
    """Signed smallest difference a - b, wrapped to [-pi, pi)."""
    return wrap_angle(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))


def circular_mean(
    angles: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    cos_sin: tuple[ArrayLike, ArrayLike] | None = None,
) -> float:
    """Weighted circular mean atan2(sum w sin, sum w cos).

    ``cos_sin`` optionally gives cos and sin of the angles, already computed by the caller.
    """
    a = np.asarray(angles, dtype=float)
    w = np.ones_like(a) if weights is None else np.asarray(weights, dtype=float)
    c, s = (np.cos(a), np.sin(a)) if cos_sin is None else cos_sin
    return float(np.arctan2(np.sum(w * s), np.sum(w * c)))


def circular_variance(angles: ArrayLike, weights: ArrayLike | None = None) -> float:
    """Weighted angular variance about the circular mean (small-angle, in rad^2)."""
    a = np.asarray(angles, dtype=float)
    w = np.ones_like(a) if weights is None else np.asarray(weights, dtype=float)
    w = w / np.sum(w)
    d = angle_diff(a, circular_mean(a, w))
    return float(np.sum(w * np.asarray(d) ** 2))
