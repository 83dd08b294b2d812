"""UHF forward-link physics: Friis path loss, image-method multipath, tag power-up.

Deyle, Kemp & Reynolds, Sec. IV-B. A passive tag reads when the power incident on it
reaches its power-up threshold, ``P_inc >= P_th``. The incident power is summed (as linear
power) over propagation paths, eq. 3::

    P_inc = sum_paths P_rdr * CL * G_rdr(theta_path) * PL(d_path) * G_tag * Gamma_path

with the Friis path loss eq. 5, ``PL = (c / (4 pi d f))^2``. ``Gamma_path`` is an optional
reflection loss per bounce (the paper's plain power sum has none: 0 dB). Paths come from the
image method: the direct path, the ground bounce (tag mirrored in the floor) and the ceiling
bounce (tag mirrored in the ceiling). Everything is vectorised over tag positions.

Since ``P_rdr`` only shifts ``P_inc`` by a constant in dB, :func:`channel_gain_db`
(``10 log10 sum G_rdr PL Gamma``) is computed once per antenna and position; a power level
then reads iff ``P_rdr + CL + G_tag + channel_gain >= P_th``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rfidloc.core.antenna import AntennaPattern

FloatArray = NDArray[np.float64]
PropagationModel = Literal["los", "multipath"]

SPEED_OF_LIGHT_M_S = 3.0e8
#: The paper's constants (Sec. IV-V).
FREQUENCY_HZ = 915.0e6
TAG_THRESHOLD_DBM = -13.0
TAG_GAIN_DBI = 1.0
CABLE_LOSS_DB = -2.5
POWER_LEVELS_DBM: tuple[float, ...] = tuple(float(p) for p in np.linspace(5.0, 30.0, 9))
N_ANTENNAS = 6
ANTENNA_SPACING_RAD = np.pi / 3.0
#: Shortest path length used in the Friis formula (it diverges at d = 0).
MIN_PATH_LENGTH_M = 0.05


def db_to_linear(db: ArrayLike) -> FloatArray:
    """Ratio in dB to a fractional ratio, 10^(x/10) (the paper's footnote 1)."""
    return np.power(10.0, np.asarray(db, dtype=float) / 10.0)


def linear_to_db(ratio: ArrayLike) -> FloatArray:
    """Fractional power ratio to dB, 10 log10(x)."""
    return 10.0 * np.log10(np.asarray(ratio, dtype=float))


def dbm_to_watts(dbm: ArrayLike) -> FloatArray:
    """Power in dBm to watts."""
    return 1e-3 * db_to_linear(dbm)


def watts_to_dbm(watts: ArrayLike) -> FloatArray:
    """Power in watts to dBm."""
    return linear_to_db(np.asarray(watts, dtype=float) / 1e-3)


def friis_path_loss(distance_m: ArrayLike, frequency_hz: float = FREQUENCY_HZ) -> FloatArray:
    """Free-space path loss as a fractional ratio, eq. 5: (c / (4 pi d f))^2."""
    d = np.maximum(np.asarray(distance_m, dtype=float), MIN_PATH_LENGTH_M)
    return (SPEED_OF_LIGHT_M_S / (4.0 * np.pi * d * frequency_hz)) ** 2


def friis_path_loss_db(distance_m: ArrayLike, frequency_hz: float = FREQUENCY_HZ) -> FloatArray:
    """Eq. 5 in dB (negative: a loss)."""
    d = np.maximum(np.asarray(distance_m, dtype=float), MIN_PATH_LENGTH_M)
    return 20.0 * np.log10(SPEED_OF_LIGHT_M_S / (4.0 * np.pi * d * frequency_hz))


@dataclass(frozen=True)
class Paths:
    """Image-method paths from one antenna to many tag positions.

    Arrays are shaped (P, ...) with P paths and the tag positions' shape after it.
    ``bounces[p]`` counts the reflections on path p.
    """

    length_m: FloatArray
    azimuth_rad: FloatArray
    elevation_rad: FloatArray
    bounces: NDArray[np.int64]


def image_paths(
    dx: ArrayLike,
    dy: ArrayLike,
    *,
    antenna_height_m: float,
    tag_height_m: float | ArrayLike,
    ceiling_height_m: float,
    boresight_azimuth_rad: float | ArrayLike = 0.0,
    model: PropagationModel = "multipath",
) -> Paths:
    """Direct, ground-bounce and ceiling-bounce paths by the image method (Fig. 3).

    ``(dx, dy)`` is the tag's horizontal offset from the antenna in the frame in which the
    boresight points at ``boresight_azimuth_rad``; all inputs broadcast together (e.g.
    positions (1, N) against boresights (A, 1) for A co-located antennas). The floor is
    z = 0 and the ceiling z = ``ceiling_height_m``; the ground image sits at
    ``-tag_height`` and the ceiling image at ``2 ceiling - tag_height``. Azimuth is
    relative to boresight, elevation is the departure angle above the horizontal.
    ``model="los"`` keeps the direct path only.
    """
    dx = np.asarray(dx, dtype=float)
    dy = np.asarray(dy, dtype=float)
    h_tag = np.asarray(tag_height_m, dtype=float)
    bore = np.asarray(boresight_azimuth_rad, dtype=float)
    shape = np.broadcast_shapes(dx.shape, dy.shape, h_tag.shape, bore.shape)
    horiz = np.broadcast_to(np.hypot(dx, dy), shape)
    azimuth = (np.arctan2(dy, dx) - bore + np.pi) % (2.0 * np.pi) - np.pi
    image_z = [h_tag]
    bounces = [0]
    if model == "multipath":
        image_z += [-h_tag, 2.0 * ceiling_height_m - h_tag]
        bounces += [1, 1]
    elif model != "los":
        raise ValueError(f"unknown propagation model {model!r}")
    dz = np.stack([np.broadcast_to(z - antenna_height_m, horiz.shape) for z in image_z])
    horiz_p = np.broadcast_to(horiz, dz.shape)
    return Paths(
        length_m=np.hypot(horiz_p, dz),
        azimuth_rad=np.broadcast_to(azimuth, dz.shape).copy(),
        elevation_rad=np.arctan2(dz, horiz_p),
        bounces=np.asarray(bounces, dtype=np.int64),
    )


def channel_gain_db(
    paths: Paths,
    pattern: AntennaPattern,
    *,
    frequency_hz: float = FREQUENCY_HZ,
    reflection_loss_db: float = 0.0,
) -> FloatArray:
    """``10 log10 sum_paths G_rdr(theta_p) PL(d_p) Gamma^bounces``, the bracket of eq. 4.

    ``reflection_loss_db`` (>= 0) is the loss per bounce; 0 dB is the paper's plain sum.
    """
    shape = (-1,) + (1,) * (paths.length_m.ndim - 1)
    per_path_db = (
        pattern.gain_db(paths.azimuth_rad, paths.elevation_rad)
        + friis_path_loss_db(paths.length_m, frequency_hz)
        - reflection_loss_db * paths.bounces.reshape(shape)
    )
    if per_path_db.shape[0] == 1:
        return per_path_db[0]
    m = np.max(per_path_db, axis=0)
    return m + 10.0 * np.log10(np.sum(np.power(10.0, (per_path_db - m) / 10.0), axis=0))


def image_path_length_m(
    forward_m: ArrayLike,
    left_m: ArrayLike,
    *,
    plane_distance_m: float,
    normal_azimuth_rad: float = 0.0,
    normal_elevation_rad: float = 0.0,
) -> FloatArray:
    """Length of the path antenna -> plane -> tag by the image method (Fig. 3, any plane).

    The antenna is at the origin of its own frame (x along boresight, y to its left, z up)
    and the tag at ``(forward, left, 0)``; the plane is ``{p : p . n = plane_distance}`` with
    unit normal ``n`` at the given azimuth (from boresight) and elevation. The reflected path
    is as long as the straight line from the antenna to the tag's image ``p - 2 (p.n - D) n``.
    A floor at ``D`` below the antenna and the tag is ``normal_elevation = -pi/2``: length
    ``sqrt(d^2 + 4 D^2)``.
    """
    f = np.asarray(forward_m, dtype=float)
    left = np.asarray(left_m, dtype=float)
    ce = np.cos(normal_elevation_rad)
    n = (
        ce * np.cos(normal_azimuth_rad),
        ce * np.sin(normal_azimuth_rad),
        np.sin(normal_elevation_rad),
    )
    s = f * n[0] + left * n[1] - plane_distance_m
    return np.sqrt((f - 2.0 * s * n[0]) ** 2 + (left - 2.0 * s * n[1]) ** 2 + (2.0 * s * n[2]) ** 2)


def coherent_multipath_db(
    direct_m: ArrayLike,
    reflected_m: Sequence[ArrayLike],
    reflection: Sequence[complex],
    frequency_hz: ArrayLike,
    *,
    passes: int = 2,
) -> FloatArray:
    """Gain of the image paths over the direct one, summed as fields (coherently), in dB.

    ``20 passes log10 |1 + sum_i Gamma_i (d / d_i) exp(-j 2 pi f (d_i - d) / c)|``: each
    image path's amplitude falls as ``1 / d_i`` (eq. 5 as a field), it is delayed by its
    excess length and scaled by its complex reflection coefficient ``Gamma_i``. Eq. 3 sums
    the paths' powers (no interference); the field sum makes the gain depend on frequency
    and position (fading). A backscattered read crosses the channel twice (``passes = 2``,
    the same paths out and back).
    """
    d = np.maximum(np.asarray(direct_m, dtype=float), MIN_PATH_LENGTH_M)
    f = np.asarray(frequency_hz, dtype=float)
    field = np.ones(np.broadcast_shapes(d.shape, f.shape), dtype=complex)
    for length, gamma in zip(reflected_m, reflection, strict=True):
        di = np.maximum(np.asarray(length, dtype=float), MIN_PATH_LENGTH_M)
        field = field + gamma * (d / di) * np.exp(-2j * np.pi * f * (di - d) / SPEED_OF_LIGHT_M_S)
    return 20.0 * passes * np.log10(np.maximum(np.abs(field), 1e-6))


def incident_power_dbm(
    tx_power_dbm: ArrayLike,
    channel_gain: ArrayLike,
    *,
    cable_loss_db: float = CABLE_LOSS_DB,
    tag_gain_dbi: float = TAG_GAIN_DBI,
) -> FloatArray:
    """Eq. 4 in dB: ``P_inc = P_rdr + CL + G_tag + channel_gain`` (CL is negative)."""
    return (
        np.asarray(tx_power_dbm, dtype=float)
        + cable_loss_db
        + tag_gain_dbi
        + np.asarray(channel_gain, dtype=float)
    )


def tag_powers_up(
    incident_dbm: ArrayLike, threshold_dbm: float | ArrayLike = TAG_THRESHOLD_DBM
) -> NDArray[np.bool_]:
    """The forward-link condition of Sec. IV-A: the tag operates iff P_inc >= P_th."""
    return np.asarray(incident_dbm, dtype=float) >= np.asarray(threshold_dbm, dtype=float)


def direct_read_range_m(
    tx_power_dbm: float,
    gain_dbi: float,
    *,
    frequency_hz: float = FREQUENCY_HZ,
    threshold_dbm: float = TAG_THRESHOLD_DBM,
    cable_loss_db: float = CABLE_LOSS_DB,
    tag_gain_dbi: float = TAG_GAIN_DBI,
) -> float:
    """Largest direct-path distance at which the tag powers up (eqs. 4-5 solved for d)."""
    margin_db = tx_power_dbm + cable_loss_db + tag_gain_dbi + gain_dbi - threshold_dbm
    wavelength = SPEED_OF_LIGHT_M_S / frequency_hz
    return float(wavelength / (4.0 * np.pi) * 10.0 ** (margin_db / 20.0))


def antenna_azimuths_rad(n: int = N_ANTENNAS) -> FloatArray:
    """Boresight azimuths of n antennas evenly spaced around the robot (0, 60, ... deg)."""
    return np.arange(n, dtype=np.float64) * (2.0 * np.pi / n)
