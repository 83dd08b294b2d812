"""The phase a UHF reader reports for a backscattered tag reply, in the simulated world.

Round-trip phase model (monostatic reader, reciprocal channel). The one-way channel from an
antenna to the tag is the complex sum over the image-method paths of :func:`rf.image_paths`
(direct, ground bounce, ceiling bounce; the direct path only where a world has no
multipath)::

    h = sum_p a_p * Gamma_p * exp(-j 2 pi L_p / lambda)

with ``a_p = 10^(g_p / 20)`` the path's amplitude from its gain in dB (antenna pattern at the
path's departure angles plus eq. 5's Friis loss, the same terms :func:`rf.channel_gain_db`
sums as powers) and ``Gamma_p = -10^(-loss_db / 20)`` per bounce (a reflection loss and a
phase reversal, as for grazing incidence on floor and ceiling). The reply travels the same
channel back, so the round trip is ``h^2`` and the reported phase is::

    phi = (-2 arg h + phi_channel + phi_antenna + n) mod 2 pi,   n ~ N(0, sigma_phi^2)

For the direct path alone ``-2 arg h = 4 pi d / lambda``: the textbook round-trip phase (e.g.
Nikitin et al., "Phase based spatial identification of UHF RFID tags", IEEE RFID 2010,
eq. 1). The difference between ``-2 arg h`` and ``4 pi d / lambda`` is the multipath phase
error; ``phi_channel`` (per reader and carrier frequency: synthesiser and filter delays),
``phi_antenna`` (per antenna port: cable length) are constant offsets drawn uniformly in
[0, 2 pi) once per seed; ``n`` is the reader's phase noise per read.

Phase draws come from their own generator, never from the one that draws RSSI, fading and
odometry, so adding phase leaves every other simulated quantity unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rfidloc.core import rf
from rfidloc.core.antenna import AntennaPattern
from rfidloc.sim.uhf import TrueAntenna

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * np.pi

#: Default phase noise of one read (rad): Impinj readers report RF phase with a few degrees
#: of noise at good signal (their "Speedway RAIN RFID phase" application note, 0.0015 rad
#: resolution); 0.1 rad (5.7 deg) is a conservative value.
PHASE_NOISE_STD_RAD = 0.1


def wavelength_m(frequency_hz: float) -> float:
    """Carrier wavelength ``c / f`` (m)."""
    return rf.SPEED_OF_LIGHT_M_S / float(frequency_hz)


def one_way_channel(
    paths: rf.Paths,
    pattern: AntennaPattern,
    *,
    frequency_hz: float = rf.FREQUENCY_HZ,
    reflection_loss_db: float = 0.0,
) -> NDArray[np.complex128]:
    """``h = sum_p a_p Gamma_p exp(-j 2 pi L_p / lambda)`` over the paths (module docstring)."""
    shape = (-1,) + (1,) * (paths.length_m.ndim - 1)
    bounces = paths.bounces.reshape(shape)
    gain_db = (
        pattern.gain_db(paths.azimuth_rad, paths.elevation_rad)
        + rf.friis_path_loss_db(paths.length_m, frequency_hz)
        - reflection_loss_db * bounces
    )
    amp = np.power(10.0, gain_db / 20.0) * np.where(bounces % 2 == 1, -1.0, 1.0)
    k = TWO_PI / wavelength_m(frequency_hz)
    h: NDArray[np.complex128] = np.sum(amp * np.exp(-1j * k * paths.length_m), axis=0)
    return h


def round_trip_phase(
    paths: rf.Paths,
    pattern: AntennaPattern,
    *,
    frequency_hz: float = rf.FREQUENCY_HZ,
    reflection_loss_db: float = 0.0,
) -> FloatArray:
    """``-2 arg h mod 2 pi``: the round-trip phase through the paths, before offsets and noise."""
    h = one_way_channel(
        paths, pattern, frequency_hz=frequency_hz, reflection_loss_db=reflection_loss_db
    )
    return np.mod(-2.0 * np.angle(h), TWO_PI)


def offsets_rad(rng: np.random.Generator, n: int) -> FloatArray:
    """``n`` constant phase offsets, uniform in [0, 2 pi) (per antenna, or per channel)."""
    return rng.uniform(0.0, TWO_PI, n)


def reported_phase(
    rng: np.random.Generator,
    true_phase_rad: ArrayLike,
    offset_rad: ArrayLike,
    noise_std_rad: float = PHASE_NOISE_STD_RAD,
) -> FloatArray:
    """``(phi_true + offset + N(0, noise_std^2)) mod 2 pi``; one normal per element."""
    phi = np.asarray(true_phase_rad, dtype=float) + np.asarray(offset_rad, dtype=float)
    return np.mod(phi + rng.normal(0.0, noise_std_rad, phi.shape), TWO_PI)


def sweep_phases(
    rng: np.random.Generator,
    hardware: Sequence[TrueAntenna],
    tags_robot_xy: ArrayLike,
    tag_heights_m: ArrayLike,
    antenna: ArrayLike,
    read: ArrayLike,
    *,
    antenna_offsets_rad: ArrayLike,
    channel_offset_rad: float,
    ceiling_m: float,
    reflection_loss_db: float,
    frequency_hz: float = rf.FREQUENCY_HZ,
    noise_std_rad: float = PHASE_NOISE_STD_RAD,
    model: rf.PropagationModel = "multipath",
) -> FloatArray:
    """The phase of every read of one sweep (:func:`rfidloc.sim.uhf.sweep_reads`'s output).

    ``hardware`` is the true antennas; ``antenna (N,)`` and ``read (N, T)``
    are the sweep's attempts. Returns ``(N, T)`` phases in [0, 2 pi), NaN where not read.
    Noise is drawn for every (attempt, tag) cell in one ``(N, T)`` array whether read or not,
    so the draws do not depend on which tags were read.
    """
    xy = np.atleast_2d(np.asarray(tags_robot_xy, dtype=float))
    heights = np.broadcast_to(np.asarray(tag_heights_m, dtype=float), (xy.shape[0],))
    ant = np.asarray(antenna, dtype=np.intp).ravel()
    rd = np.asarray(read, dtype=bool).reshape(ant.size, xy.shape[0])
    offs = np.asarray(antenna_offsets_rad, dtype=float)
    true = np.empty((len(hardware), xy.shape[0]))
    for i, hw in enumerate(hardware):
        paths = rf.image_paths(
            xy[:, 0] - hw.x_m,
            xy[:, 1] - hw.y_m,
            antenna_height_m=hw.height_m,
            tag_height_m=heights,
            ceiling_height_m=ceiling_m,
            boresight_azimuth_rad=hw.azimuth_rad,
            model=model,
        )
        true[i] = round_trip_phase(
            paths,
            hw.pattern,
            frequency_hz=frequency_hz,
            reflection_loss_db=reflection_loss_db,
        )
    phi = reported_phase(rng, true[ant], (offs[ant] + channel_offset_rad)[:, None], noise_std_rad)
    return np.where(rd, phi, np.nan)
