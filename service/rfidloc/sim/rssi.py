"""Saab's fixed-antenna RSSI world: eq. 3 with log-normal shadowing, quantised to Delta P."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rfidloc.core.pathloss import PathLossModel, polar_from_antenna, quantise_power

FloatArray = NDArray[np.float64]


def world_tags(tags: tuple[tuple[float, float], ...], poses: FloatArray) -> FloatArray:
    """Tag world positions (N, M, 2) for object poses (N, 3) (tag offsets in the object frame)."""
    t = np.asarray(tags, dtype=float)
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    x = poses[:, 0:1] + c * t[:, 0] - s * t[:, 1]
    y = poses[:, 1:2] + s * t[:, 0] + c * t[:, 1]
    return np.stack([x, y], axis=-1)


@dataclass(frozen=True)
class Channel:
    """The simulated world: true path loss, shadowing and reader resolution."""

    model: PathLossModel
    sigma_db: float
    delta_p_db: float
    antenna_xy: tuple[float, float] = (0.0, 0.0)
    boresight_rad: float = 0.0

    def polar(self, tags_world: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Distance and off-boresight angle of tag positions (..., 2)."""
        return polar_from_antenna(tags_world, self.antenna_xy, self.boresight_rad)

    def mean_rss(self, tags_world: FloatArray) -> FloatArray:
        """Noise-free RSSI (eq. 4) of tag positions (..., 2)."""
        d, phi = self.polar(tags_world)
        return self.model.mean_rss_dbm(d, phi)

    def sample(self, mean: FloatArray, rng: np.random.Generator, n_avg: int = 1) -> FloatArray:
        """Reader output: eq. 3's shadowing, quantised per sample, averaged over ``n_avg``."""
        draws = mean[None] + self.sigma_db * rng.standard_normal((n_avg, *mean.shape))
        return quantise_power(draws, self.delta_p_db).mean(axis=0)
