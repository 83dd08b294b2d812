"""Deyle's UHF power sweep in a true world that is not the filter's model.

The true hardware is the nominal antenna pattern with a smooth random ripple, a gain offset
and a pointing error per antenna; every tag has its own power-up threshold (spread around
the nominal); every read attempt sees log-normal shadowing; bounces lose
``reflection_loss_db``. The forward-link physics is :mod:`rfidloc.core.rf` (eqs. 3-5).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rfidloc.core import rf
from rfidloc.core.antenna import AntennaPattern, TabulatedPattern, maxrad_mp8906ptnf

FloatArray = NDArray[np.float64]


def smooth_ripple(rng: np.random.Generator, angles_rad: FloatArray, std_db: float) -> FloatArray:
    """A random smooth ripple (4 harmonics) with the given RMS, in dB."""
    k = np.arange(1, 5)
    amp = rng.standard_normal(4) / k
    phase = rng.uniform(0.0, 2.0 * np.pi, 4)
    r = np.sum(amp[:, None] * np.cos(k[:, None] * angles_rad[None, :] + phase[:, None]), axis=0)
    rms = float(np.sqrt(np.mean(r**2)))
    return r * (std_db / rms) if rms > 0 else r


@dataclass(frozen=True)
class TrueAntenna:
    """One antenna of the simulated robot: perturbed pattern, pointing, mount offset."""

    azimuth_rad: float
    pattern: TabulatedPattern
    height_m: float
    x_m: float = 0.0
    y_m: float = 0.0


def true_antennas(
    rng: np.random.Generator,
    azimuths_rad: Sequence[float],
    *,
    heights_m: Sequence[float],
    ripple_db: float,
    gain_offset_db: float,
    pointing_error_deg: float,
    offsets_xy: Sequence[tuple[float, float]] | None = None,
    nominal: AntennaPattern | None = None,
) -> list[TrueAntenna]:
    """The simulated hardware: per antenna, the nominal pattern sampled every 5 degrees with
    an azimuth ripple plus gain offset and an elevation ripple, and a pointing error."""
    base = nominal if nominal is not None else maxrad_mp8906ptnf()
    out = []
    for i, az in enumerate(azimuths_rad):
        az_grid = np.radians(np.arange(-180.0, 180.0, 5.0))
        el_grid = np.radians(np.arange(-90.0, 92.5, 5.0))
        offset = rng.normal(0.0, gain_offset_db)
        pat = TabulatedPattern.from_pattern(
            base,
            step_deg=5.0,
            azimuth_ripple_db=smooth_ripple(rng, az_grid, ripple_db) + offset,
            elevation_ripple_db=smooth_ripple(rng, 2.0 * el_grid, ripple_db),
        )
        point = math.radians(rng.normal(0.0, pointing_error_deg))
        ox, oy = offsets_xy[i] if offsets_xy is not None else (0.0, 0.0)
        out.append(TrueAntenna(float(az) + point, pat, float(heights_m[i]), ox, oy))
    return out


def sweep_reads(
    rng: np.random.Generator,
    hardware: Sequence[TrueAntenna],
    tags_robot_xy: ArrayLike,
    tag_heights_m: ArrayLike,
    thresholds_dbm: ArrayLike,
    *,
    power_levels_dbm: Sequence[float] = rf.POWER_LEVELS_DBM,
    ceiling_m: float,
    shadowing_db: float,
    reflection_loss_db: float,
    cable_loss_db: float = rf.CABLE_LOSS_DB,
    tag_gain_dbi: float = rf.TAG_GAIN_DBI,
    frequency_hz: float = rf.FREQUENCY_HZ,
) -> tuple[NDArray[np.intp], FloatArray, NDArray[np.bool_]]:
    """One sweep of the true world over every antenna x power level, for T tags at once.

    Returns ``(antenna (N,), tx_dbm (N,), read (N, T))`` with N = antennas x levels,
    antenna-major. Shadowing is drawn per attempt and tag as one ``(T, N)`` normal array
    (for one tag: the same draws as a length-N vector).
    """
    xy = np.atleast_2d(np.asarray(tags_robot_xy, dtype=float))
    heights = np.broadcast_to(np.asarray(tag_heights_m, dtype=float), (xy.shape[0],))
    thresholds = np.broadcast_to(np.asarray(thresholds_dbm, dtype=float), (xy.shape[0],))
    levels = np.asarray(power_levels_dbm, dtype=float)
    antenna = np.repeat(np.arange(len(hardware)), levels.size)
    tx = np.tile(levels, len(hardware))
    gain = np.empty((len(hardware), xy.shape[0]))
    for i, ant in enumerate(hardware):
        paths = rf.image_paths(
            xy[:, 0] - ant.x_m,
            xy[:, 1] - ant.y_m,
            antenna_height_m=ant.height_m,
            tag_height_m=heights,
            ceiling_height_m=ceiling_m,
            boresight_azimuth_rad=ant.azimuth_rad,
            model="multipath",
        )
        gain[i] = rf.channel_gain_db(
            paths, ant.pattern, frequency_hz=frequency_hz, reflection_loss_db=reflection_loss_db
        )
    noise = rng.normal(0.0, shadowing_db, (xy.shape[0], tx.size)).T
    p_inc = (
        rf.incident_power_dbm(
            tx[:, None], gain[antenna], cable_loss_db=cable_loss_db, tag_gain_dbi=tag_gain_dbi
        )
        + noise
    )
    read = rf.tag_powers_up(p_inc, thresholds[None, :])
    return antenna, tx, read
