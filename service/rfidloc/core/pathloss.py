"""Log-distance path loss with an angle-dependent antenna loss (Saab & Msheik, eqs. 1-4).

The received signal strength of a tag at distance ``d`` from the reader antenna and angle
``phi`` off the antenna's main beam is, eq. 3,

    P_r(d, phi) = P_r(d0) - 10 q log10(d / d0) - L_D(phi) + X_sigma,

with ``X_sigma ~ N(0, sigma^2)`` the log-normal shadowing (random shadowing error, RSE) and
``L_D(phi) >= 0`` the antenna's angle-dependent loss in dB (``L_D(0) = 0``). Eq. 4 is the
noise-free mean that fills the power map.

**Sign convention.** The paper's eqs. 3-4 print ``+ L_D(phi)`` while Example 1 and
Section VI give ``L_D`` as a positive *loss* (``2e-3 phi_deg^2`` dB). Received power must
fall off boresight, so this module treats ``L_D`` as a non-negative loss and *subtracts* it.
That is the only reading under which the paper's examples describe a directive antenna; with
``+`` the modelled power would grow away from the beam.

The reader reports RSSI quantised to its resolution ``Delta P`` (power quantisation error,
PQE, Section III-B): the reported value is the nearest multiple of ``Delta P``, so the
error is uniform on ``±Delta P / 2``.

:class:`RssiModel` is a reader's calibrated model (``rfidloc calibrate``): eq. 4 plus the
shadowing std and per-antenna, per-tag and per-channel offsets; it is the one definition
every estimator that models RSSI uses. :class:`TagPattern` is a tag's own (dipole) gain
pattern, a function of the direction at the tag, counted twice in the backscatter link.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from rfidloc.core import rf

FloatArray = NDArray[np.float64]

_MIN_DISTANCE_M = 1e-6
"""Distances are clipped here before the logarithm (a tag on the antenna is unphysical)."""


class QuadraticLoss(BaseModel):
    """``L_D(phi) = c * phi_deg^2`` dB (Example 1: ``c = 2e-3``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["quadratic"] = "quadratic"
    coeff_db_per_deg2: float = Field(2e-3, ge=0.0)

    def loss_db(self, phi_rad: ArrayLike) -> FloatArray:
        """Angle-dependent loss in dB (non-negative)."""
        phi_deg = np.degrees(np.asarray(phi_rad, dtype=float))
        return self.coeff_db_per_deg2 * phi_deg**2


class PiecewiseLoss(BaseModel):
    """Section VI: ``L_D = 0`` for ``|phi| <= flat``, ``c * phi_deg^2`` dB beyond."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["piecewise"] = "piecewise"
    flat_half_width_deg: float = Field(30.0, ge=0.0)
    coeff_db_per_deg2: float = Field(2.2e-3, ge=0.0)

    def loss_db(self, phi_rad: ArrayLike) -> FloatArray:
        """Angle-dependent loss in dB (non-negative)."""
        phi_deg = np.degrees(np.asarray(phi_rad, dtype=float))
        quad = self.coeff_db_per_deg2 * phi_deg**2
        return np.where(np.abs(phi_deg) <= self.flat_half_width_deg, 0.0, quad)


class TabulatedLoss(BaseModel):
    """A measured pattern: loss in dB at given angles (degrees), linearly interpolated.

    With ``symmetric`` the table is indexed by ``|phi|`` (angles must then be >= 0); beyond
    the table the end values hold.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["tabulated"] = "tabulated"
    angles_deg: tuple[float, ...] = Field(min_length=2)
    loss_db_values: tuple[float, ...] = Field(min_length=2)
    symmetric: bool = True

    @model_validator(mode="after")
    def _check(self) -> TabulatedLoss:
        if len(self.angles_deg) != len(self.loss_db_values):
            raise ValueError("angles_deg and loss_db_values must have the same length")
        if np.any(np.diff(self.angles_deg) <= 0):
            raise ValueError("angles_deg must be strictly increasing")
        if self.symmetric and self.angles_deg[0] < 0:
            raise ValueError("angles_deg must be >= 0 when symmetric")
        return self

    def loss_db(self, phi_rad: ArrayLike) -> FloatArray:
        """Angle-dependent loss in dB, interpolated from the table."""
        phi_deg = np.degrees(np.asarray(phi_rad, dtype=float))
        if self.symmetric:
            phi_deg = np.abs(phi_deg)
        return np.interp(phi_deg, self.angles_deg, self.loss_db_values)


AngleLoss = Annotated[QuadraticLoss | PiecewiseLoss | TabulatedLoss, Field(discriminator="kind")]


class Reflector(BaseModel):
    """A plane reflector in the antenna's frame (Deyle et al.'s image method, Fig. 3).

    The plane lies ``distance_m`` from the antenna with its normal at ``normal_azimuth_deg``
    from boresight (in the floor plane, positive to the left) and ``normal_elevation_deg``
    above it (-90: a floor or table below the antenna and the tag, 0: a wall). The reflected
    field is scaled by ``reflection_coeff * exp(j reflection_phase_rad)``
    (:func:`rfidloc.core.rf.coherent_multipath_db`). A plane fixed to the antenna's frame is
    exact for fixed antennas, and for a moving antenna for planes its motion keeps at the
    same place (the floor; a wall parallel to a straight track).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    distance_m: float = Field(
        gt=0.0, allow_inf_nan=False, description="distance of the plane from the antenna, m"
    )
    normal_azimuth_deg: float = Field(
        0.0, ge=-180.0, le=180.0, description="plane normal from boresight, deg (left +)"
    )
    normal_elevation_deg: float = Field(
        0.0, ge=-90.0, le=90.0, description="plane normal above horizontal, deg (-90: floor)"
    )
    reflection_coeff: float = Field(ge=0.0, le=1.0, description="|Gamma| of the plane")
    reflection_phase_rad: float = Field(
        0.0, allow_inf_nan=False, description="arg Gamma (with the fixed path phases), rad"
    )

    def path_length_m(self, d_m: FloatArray, phi_rad: FloatArray) -> FloatArray:
        """Length of the reflected path to tags at distance ``d`` and angle ``phi``."""
        return rf.image_path_length_m(
            d_m * np.cos(phi_rad),
            d_m * np.sin(phi_rad),
            plane_distance_m=self.distance_m,
            normal_azimuth_rad=float(np.radians(self.normal_azimuth_deg)),
            normal_elevation_rad=float(np.radians(self.normal_elevation_deg)),
        )

    @property
    def gamma(self) -> complex:
        """The complex reflection coefficient."""
        return complex(self.reflection_coeff * np.exp(1j * self.reflection_phase_rad))


class PathLossModel(BaseModel):
    """Parameters of eq. 4: ``P_r(d0)`` [dBm], ``d0`` [m], exponent ``q``, ``L_D`` model, and
    optional plane reflectors whose paths add to the direct one coherently (multipath)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    p_r_d0_dbm: float = -40.0
    d0_m: float = Field(1.0, gt=0.0)
    q: float = Field(2.0, gt=0.0)
    angle_loss: AngleLoss = Field(default_factory=QuadraticLoss)
    reflectors: tuple[Reflector, ...] = Field(
        default=(), description="plane reflectors (multipath); empty: eq. 4 alone"
    )
    frequency_mhz: float = Field(
        915.0, gt=0.0, description="carrier for the multipath term when a read has no channel"
    )

    def multipath_db(
        self, d_m: ArrayLike, phi_rad: ArrayLike, channel_mhz: ArrayLike | None = None
    ) -> FloatArray:
        """The reflectors' coherent gain (0 without reflectors); a missing or NaN channel is
        ``frequency_mhz``."""
        d = np.maximum(np.asarray(d_m, dtype=float), _MIN_DISTANCE_M)
        phi = np.asarray(phi_rad, dtype=float)
        if not self.reflectors:
            return np.zeros(np.broadcast_shapes(d.shape, phi.shape))
        f = np.asarray(self.frequency_mhz if channel_mhz is None else channel_mhz, dtype=float)
        f = np.where(np.isfinite(f), f, self.frequency_mhz) * 1e6
        lengths = [r.path_length_m(d, phi) for r in self.reflectors]
        return rf.coherent_multipath_db(d, lengths, [r.gamma for r in self.reflectors], f)

    def mean_rss_dbm(self, d_m: ArrayLike, phi_rad: ArrayLike) -> FloatArray:
        """Eq. 4 (the mean of eq. 3), with ``L_D`` subtracted as a loss (module docstring),
        plus the multipath term at ``frequency_mhz``."""
        return self._mean(d_m, phi_rad, None)

    def _mean(
        self, d_m: ArrayLike, phi_rad: ArrayLike, channel_mhz: ArrayLike | None
    ) -> FloatArray:
        d = np.maximum(np.asarray(d_m, dtype=float), _MIN_DISTANCE_M)
        return (
            self.p_r_d0_dbm
            - 10.0 * self.q * np.log10(d / self.d0_m)
            - self.angle_loss.loss_db(phi_rad)
            + self.multipath_db(d, phi_rad, channel_mhz)
        )


class TagPattern(BaseModel):
    """A passive tag's own gain pattern, counted twice (forward and backscatter link).

    A UHF tag is a (bent) dipole; its power gain at angle ``a`` from its axis is the
    half-wave dipole's ``G(a) = [cos(pi/2 cos a) / sin a]^2`` (Balanis, *Antenna Theory*,
    3rd ed., Sec. 4.6), 0 dB broadside (``a = 90 deg``) and a null along the axis. In the
    backscatter link the tag's gain enters once on the way in (the power it harvests) and
    once on the way out (the field it re-radiates), so the received power carries
    ``G_tag^2`` (the monostatic link budget of Griffin & Durgin 2009, "Complete link budgets
    for backscatter-radio and RFID systems", IEEE Antennas Propag. Mag. 51(2):11; Nikitin &
    Rao 2006, "Theory and measurement of backscattering from RFID tags", ibid. 48(6):212). The
    loss subtracted from eq. 3 is

        L_tag(a) = - scale x 2 x 10 log10 G(a),   capped at ``max_loss_db``,

    with ``a`` the angle in the floor plane between the tag's axis (``yaw_deg``, world
    frame, modulo 180 deg) and the direction from the tag to the antenna. ``scale`` is 1 for
    the ideal dipole; a calibrated ``scale`` < 1 stands for a pattern filled in by bending,
    the antenna's height above the tag plane and depolarisation, and the cap for the null
    that a real tag never reaches. Linear in ``scale`` given the axis.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["dipole"] = "dipole"
    yaw_deg: float = Field(
        0.0, allow_inf_nan=False, description="the tag's axis in the world frame, deg"
    )
    scale: float = Field(1.0, ge=0.0, allow_inf_nan=False, description="1: the ideal dipole")
    max_loss_db: float = Field(
        20.0, gt=0.0, allow_inf_nan=False, description="cap of the two-way loss, dB"
    )

    def loss_db(self, bearing_rad: ArrayLike) -> FloatArray:
        """``L_tag`` (dB, >= 0) for the world direction ``bearing_rad`` from the tag to the
        antenna (:func:`tag_bearing_rad`)."""
        return self.scale * dipole_two_way_loss_db(
            np.asarray(bearing_rad, dtype=float) - np.radians(self.yaw_deg), self.max_loss_db
        )


def dipole_two_way_loss_db(a_rad: ArrayLike, max_loss_db: float = 20.0) -> FloatArray:
    """``-2 x 10 log10 G(a)`` of a half-wave dipole at ``a`` from its axis (TagPattern),
    capped at ``max_loss_db``."""
    a = np.asarray(a_rad, dtype=float)
    s = np.abs(np.sin(a))
    field = np.abs(np.cos(0.5 * np.pi * np.cos(a))) / np.maximum(s, 1e-12)
    loss = -40.0 * np.log10(np.maximum(field, 1e-12))  # 2 x 10 log10 of field^2
    return np.minimum(np.maximum(loss, 0.0), max_loss_db)


def tag_bearing_rad(tag_xy: ArrayLike, antenna_xy: ArrayLike) -> FloatArray:
    """World direction from each tag to the antenna (the argument of TagPattern.loss_db)."""
    t = np.asarray(tag_xy, dtype=float)
    a = np.asarray(antenna_xy, dtype=float)
    return np.arctan2(a[..., 1] - t[..., 1], a[..., 0] - t[..., 0])


CHANNEL_MATCH_MHZ = 1e-3
"""Channels closer than this (1 kHz) are the same channel when offsets are looked up."""


class RssiModel(PathLossModel):
    """A reader's calibrated RSSI model: eq. 3 with the terms a real installation adds.

    The mean RSSI of tag ``t`` read by antenna ``a`` on channel ``f`` is eq. 4 plus the
    multipath term and three offsets,

        E[P_r] = P_r(d0) - 10 q log10(d / d0) - L_D(phi) + M_f(d, phi) + g_a + tau_t + c_f,

    with ``M_f`` the reflectors' coherent multipath gain at the read's channel
    (:meth:`PathLossModel.multipath_db`, 0 without reflectors), ``g_a`` the antenna's gain
    offset (``AntennaSpec.gain_offset_db``), ``tau_t`` the tag's sensitivity offset
    (``Site.tag_offsets_db``) and ``c_f`` the channel offset
    (``channel_offsets_db``, MHz -> dB; a channel not listed is 0 dB, the average channel when
    the offsets were fitted with zero mean). ``sigma_db`` is the std of ``X_sigma`` in eq. 3.
    """

    sigma_db: float = Field(1.0, ge=0.0, allow_inf_nan=False, description="shadowing std, dB")
    channel_offsets_db: dict[float, Annotated[float, Field(allow_inf_nan=False)]] = Field(
        default_factory=dict, description="channel (MHz) -> offset (dB); missing channels 0"
    )

    def channel_offset_db(self, channel_mhz: ArrayLike | None) -> FloatArray:
        """``c_f`` per channel (0 for unknown channels, NaN entries and ``None``)."""
        if channel_mhz is None:
            return np.zeros(())
        f = np.asarray(channel_mhz, dtype=float)
        if not self.channel_offsets_db:
            return np.zeros(f.shape)
        if f.ndim == 1:  # every channel a listed one (the usual case): looked up directly
            exact = [self.channel_offsets_db.get(x) for x in f.tolist()]
            if None not in exact:
                return np.array(exact, dtype=float)
        keys = np.array(sorted(self.channel_offsets_db))
        values = np.array([self.channel_offsets_db[k] for k in keys])
        above = np.clip(np.searchsorted(keys, f), 0, len(keys) - 1)
        below = np.maximum(above - 1, 0)
        nearest = np.where(np.abs(keys[below] - f) < np.abs(keys[above] - f), below, above)
        hit = np.abs(keys[nearest] - f) <= CHANNEL_MATCH_MHZ  # False for NaN
        return np.where(hit, values[nearest], 0.0)

    def mean_rss_dbm(
        self,
        d_m: ArrayLike,
        phi_rad: ArrayLike,
        *,
        antenna_offset_db: ArrayLike = 0.0,
        tag_offset_db: ArrayLike = 0.0,
        channel_mhz: ArrayLike | None = None,
    ) -> FloatArray:
        """Eq. 4 plus the multipath term (at the read's channel) and the antenna, tag and
        channel offsets (class docstring)."""
        return (
            self._mean(d_m, phi_rad, channel_mhz)
            + np.asarray(antenna_offset_db, dtype=float)
            + np.asarray(tag_offset_db, dtype=float)
            + self.channel_offset_db(channel_mhz)
        )

    def path_loss(self, antenna_offset_db: float = 0.0) -> PathLossModel:
        """Eq. 4 alone for one antenna (its gain offset folded into ``P_r(d0)``), for
        estimators that model neither channels nor tag offsets."""
        return PathLossModel(
            p_r_d0_dbm=self.p_r_d0_dbm + antenna_offset_db,
            d0_m=self.d0_m,
            q=self.q,
            angle_loss=self.angle_loss,
            reflectors=self.reflectors,
            frequency_mhz=self.frequency_mhz,
        )


def quantise_power(p_dbm: ArrayLike, delta_p_db: float) -> FloatArray:
    """Reader output: nearest multiple of ``delta_p_db`` (0 means no quantisation)."""
    p = np.asarray(p_dbm, dtype=float)
    if delta_p_db < 0:
        raise ValueError("delta_p_db must be >= 0")
    if delta_p_db == 0:
        return p.copy()
    return np.round(p / delta_p_db) * delta_p_db


def simulate_rss(
    model: PathLossModel,
    d_m: ArrayLike,
    phi_rad: ArrayLike,
    *,
    sigma_db: float,
    delta_p_db: float,
    rng: np.random.Generator,
) -> FloatArray:
    """One noisy, quantised RSSI sample per tag: eq. 3 followed by the reader's PQE."""
    mean = model.mean_rss_dbm(d_m, phi_rad)
    noisy = mean + sigma_db * rng.standard_normal(mean.shape)
    return quantise_power(noisy, delta_p_db)


def polar_from_antenna(
    xy: ArrayLike, antenna_xy: tuple[float, float], boresight_rad: float
) -> tuple[FloatArray, FloatArray]:
    """Distance and off-boresight angle (wrapped to [-pi, pi)) of points from an antenna."""
    p = np.asarray(xy, dtype=float)
    dx = p[..., 0] - antenna_xy[0]
    dy = p[..., 1] - antenna_xy[1]
    d = np.hypot(dx, dy)
    phi = (np.arctan2(dy, dx) - boresight_rad + np.pi) % (2.0 * np.pi) - np.pi
    return d, phi
