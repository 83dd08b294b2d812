"""Reader antenna radiation patterns G_rdr(theta) for the UHF propagation model.

Deyle, Kemp & Reynolds use the manufacturer's pattern of the MaxRad MP8906PTNF patch
antenna (their Fig. 6) for G_rdr in eqs. 3-4. Two pattern kinds share one interface,
``gain_db(azimuth_rad, elevation_rad) -> ndarray`` (angles relative to boresight):

* :class:`PatchPattern`, a parametric main lobe that is Gaussian in dB (the 3GPP TR 36.814
  sector model: ``-12 (phi / HPBW)^2`` per plane, so the loss is 3 dB at half the
  half-power beamwidth), floored at ``boresight - front_back``;
* :class:`TabulatedPattern`, a manufacturer table (degrees -> dB) in the horizontal plane,
  linearly interpolated and periodic in azimuth, optionally with a vertical-plane table
  combined separably.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

FloatArray = NDArray[np.float64]

#: MaxRad MP8906PTNF boresight gain. The datasheet gives about 8.5 dBic (circular
#: polarisation); the paper's model has no polarisation term, so the figure is used as is.
MP8906PTNF_GAIN_DBI = 8.5
#: Horizontal and vertical half-power beamwidths quoted in the paper (Sec. III).
MP8906PTNF_HPBW_H_DEG = 70.0
MP8906PTNF_HPBW_V_DEG = 50.0
#: Front-to-back ratio: not in the paper; 20 dB is typical of a UHF patch on a ground plane
#: of this size (datasheets of comparable patches quote 15-25 dB).
MP8906PTNF_FRONT_BACK_DB = 20.0


def _wrap_rad(a: FloatArray) -> FloatArray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


class PatchPattern(BaseModel):
    """Parametric patch pattern: Gaussian-in-dB main lobe floored at boresight - FB.

    ``G(az, el) = G0 - min(12 (az/HPBW_h)^2 + 12 (el/HPBW_v)^2, FB)`` in dB.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["patch"] = "patch"
    boresight_gain_dbi: float = Field(MP8906PTNF_GAIN_DBI, ge=-20.0, le=40.0)
    hpbw_h_deg: float = Field(MP8906PTNF_HPBW_H_DEG, gt=0.0, le=360.0)
    hpbw_v_deg: float = Field(MP8906PTNF_HPBW_V_DEG, gt=0.0, le=180.0)
    front_back_db: float = Field(MP8906PTNF_FRONT_BACK_DB, ge=0.0, le=80.0)

    def gain_db(self, azimuth_rad: ArrayLike, elevation_rad: ArrayLike) -> FloatArray:
        """Gain in dBi along (azimuth, elevation) relative to boresight."""
        az = np.degrees(_wrap_rad(np.asarray(azimuth_rad, dtype=float)))
        el = np.degrees(np.asarray(elevation_rad, dtype=float))
        loss = 12.0 * ((az / self.hpbw_h_deg) ** 2 + (el / self.hpbw_v_deg) ** 2)
        return self.boresight_gain_dbi - np.minimum(loss, self.front_back_db)


class TabulatedPattern(BaseModel):
    """Manufacturer pattern table, interpolated linearly.

    ``azimuth_deg``/``azimuth_gain_db`` is the horizontal-plane cut (absolute gain, dBi),
    periodic over 360 degrees. With a vertical cut (``elevation_deg``/``elevation_gain_db``)
    the pattern is separable: ``G(az, el) = H(az) + V(el) - V(0)``, clamped at the ends of
    the elevation table; without one the gain does not depend on elevation.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["tabulated"] = "tabulated"
    azimuth_deg: list[float] = Field(min_length=2)
    azimuth_gain_db: list[float] = Field(min_length=2)
    elevation_deg: list[float] | None = None
    elevation_gain_db: list[float] | None = None

    @model_validator(mode="after")
    def _check_tables(self) -> TabulatedPattern:
        if len(self.azimuth_deg) != len(self.azimuth_gain_db):
            raise ValueError("azimuth_deg and azimuth_gain_db differ in length")
        if np.any(np.diff(self.azimuth_deg) <= 0):
            raise ValueError("azimuth_deg must be strictly increasing")
        if self.azimuth_deg[-1] - self.azimuth_deg[0] >= 360.0:
            raise ValueError("azimuth_deg must span less than 360 degrees (it is periodic)")
        if (self.elevation_deg is None) != (self.elevation_gain_db is None):
            raise ValueError("give both elevation_deg and elevation_gain_db or neither")
        if self.elevation_deg is not None and self.elevation_gain_db is not None:
            if len(self.elevation_deg) != len(self.elevation_gain_db):
                raise ValueError("elevation_deg and elevation_gain_db differ in length")
            if len(self.elevation_deg) < 2 or np.any(np.diff(self.elevation_deg) <= 0):
                raise ValueError("elevation_deg must be strictly increasing, 2+ entries")
        return self

    def gain_db(self, azimuth_rad: ArrayLike, elevation_rad: ArrayLike) -> FloatArray:
        """Gain in dBi along (azimuth, elevation) relative to boresight."""
        az = np.degrees(np.asarray(azimuth_rad, dtype=float))
        el = np.degrees(np.asarray(elevation_rad, dtype=float))
        g = np.interp(az, self.azimuth_deg, self.azimuth_gain_db, period=360.0)
        if self.elevation_deg is not None and self.elevation_gain_db is not None:
            v = np.interp(el, self.elevation_deg, self.elevation_gain_db)
            g = g + v - np.interp(0.0, self.elevation_deg, self.elevation_gain_db)
        return np.broadcast_to(g, np.broadcast_shapes(az.shape, el.shape)).astype(float)

    @classmethod
    def from_pattern(
        cls,
        pattern: AntennaPattern,
        step_deg: float = 5.0,
        azimuth_ripple_db: ArrayLike | None = None,
        elevation_ripple_db: ArrayLike | None = None,
    ) -> TabulatedPattern:
        """Sample another pattern's principal cuts into a table, optionally adding ripple.

        Ripple arrays (dB) are added point-wise to the sampled cuts; this is how a
        simulation builds a "true" pattern that departs from the nominal one.
        """
        az = np.arange(-180.0, 180.0, step_deg)
        el = np.arange(-90.0, 90.0 + 0.5 * step_deg, step_deg)
        h = pattern.gain_db(np.radians(az), 0.0)
        v = pattern.gain_db(0.0, np.radians(el))
        if azimuth_ripple_db is not None:
            h = h + np.asarray(azimuth_ripple_db, dtype=float)
        if elevation_ripple_db is not None:
            v = v + np.asarray(elevation_ripple_db, dtype=float)
        return cls(
            azimuth_deg=az.tolist(),
            azimuth_gain_db=h.tolist(),
            elevation_deg=el.tolist(),
            elevation_gain_db=v.tolist(),
        )


AntennaPattern = Annotated[PatchPattern | TabulatedPattern, Field(discriminator="kind")]


def maxrad_mp8906ptnf() -> PatchPattern:
    """The paper's antenna: MaxRad MP8906PTNF, 70 deg x 50 deg beam (gain/FB see constants)."""
    return PatchPattern(
        boresight_gain_dbi=MP8906PTNF_GAIN_DBI,
        hpbw_h_deg=MP8906PTNF_HPBW_H_DEG,
        hpbw_v_deg=MP8906PTNF_HPBW_V_DEG,
        front_back_db=MP8906PTNF_FRONT_BACK_DB,
    )
