"""Mi & Takahashi's HF world: floor tags as installed, readers detecting them (eq. 5)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rfidloc.core.hf import ReaderLayout, TagField

FloatArray = NDArray[np.float64]


def installed_tags(
    nominal_xy: ArrayLike, jitter_std_m: float, rng: np.random.Generator
) -> FloatArray:
    """Where the tags really are: the map's positions plus isotropic Gaussian installation
    error (Section 6); the estimator keeps the nominal map."""
    xy = np.asarray(nominal_xy, dtype=float)
    if jitter_std_m <= 0.0:
        return xy.copy()
    return xy + rng.normal(0.0, jitter_std_m, size=xy.shape)


def detect(
    field: TagField,
    pose: ArrayLike,
    layout: ReaderLayout,
    *,
    miss_probability: float = 0.0,
    rng: np.random.Generator | None = None,
) -> list[tuple[int, int]]:
    """(reader, tag) pairs detected at ``pose`` (eqs. 2 and 5); with ``miss_probability`` each
    detection is independently lost (one uniform draw per detection, only when p > 0)."""
    pairs = field.detect(pose, layout)
    if miss_probability <= 0.0 or not pairs:
        return pairs
    if rng is None:
        raise ValueError("miss_probability > 0 needs an rng")
    keep = rng.uniform(size=len(pairs)) >= miss_probability
    return [p for p, k in zip(pairs, keep, strict=True) if k]
