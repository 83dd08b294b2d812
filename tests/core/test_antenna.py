"""Antenna patterns: boresight, half-power and back gains; tables; the MP8906PTNF preset."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from rfidloc.core.antenna import PatchPattern, TabulatedPattern, maxrad_mp8906ptnf


def test_preset_matches_the_paper() -> None:
    p = maxrad_mp8906ptnf()
    assert (p.hpbw_h_deg, p.hpbw_v_deg) == (70.0, 50.0)
    assert p.boresight_gain_dbi == 8.5


def test_patch_gain_at_boresight_half_power_and_back() -> None:
    p = maxrad_mp8906ptnf()
    g0 = p.boresight_gain_dbi
    assert math.isclose(float(p.gain_db(0.0, 0.0)), g0)
    assert math.isclose(float(p.gain_db(math.radians(35.0), 0.0)), g0 - 3.0)
    assert math.isclose(float(p.gain_db(math.radians(-35.0), 0.0)), g0 - 3.0)
    assert math.isclose(float(p.gain_db(0.0, math.radians(25.0))), g0 - 3.0)
    assert math.isclose(float(p.gain_db(math.pi, 0.0)), g0 - p.front_back_db)
    assert math.isclose(float(p.gain_db(-math.pi, 0.0)), g0 - p.front_back_db)


@given(st.floats(-10.0, 10.0), st.floats(-1.5, 1.5))
def test_patch_gain_bounded_and_periodic(az: float, el: float) -> None:
    p = maxrad_mp8906ptnf()
    g = float(p.gain_db(az, el))
    assert p.boresight_gain_dbi - p.front_back_db - 1e-9 <= g <= p.boresight_gain_dbi + 1e-9
    assert math.isclose(g, float(p.gain_db(az + 2 * math.pi, el)), abs_tol=1e-6)


def test_tabulated_interpolates_and_wraps() -> None:
    t = TabulatedPattern(
        azimuth_deg=[-90.0, 0.0, 90.0, 180.0], azimuth_gain_db=[0.0, 8.0, 0.0, -12.0]
    )
    assert math.isclose(float(t.gain_db(0.0, 0.3)), 8.0)  # no vertical table: no el dependence
    assert math.isclose(float(t.gain_db(math.radians(45.0), 0.0)), 4.0)
    # periodic: -135 deg lies between 180 (-12 dB) and -90 (0 dB)
    assert math.isclose(float(t.gain_db(math.radians(-135.0), 0.0)), -6.0)
    assert math.isclose(float(t.gain_db(math.radians(225.0), 0.0)), -6.0)


def test_tabulated_with_vertical_cut_is_separable() -> None:
    t = TabulatedPattern(
        azimuth_deg=[-180.0, 0.0],
        azimuth_gain_db=[-10.0, 6.0],
        elevation_deg=[-90.0, 0.0, 90.0],
        elevation_gain_db=[-4.0, 6.0, -4.0],
    )
    assert math.isclose(float(t.gain_db(0.0, math.radians(45.0))), 6.0 - 5.0)
    assert np.allclose(t.gain_db(np.zeros(3), np.zeros(3)), 6.0)


def test_from_pattern_reproduces_the_cuts() -> None:
    p = maxrad_mp8906ptnf()
    t = TabulatedPattern.from_pattern(p, step_deg=5.0)
    az = np.radians([0.0, 35.0, -60.0, 180.0])
    assert np.allclose(t.gain_db(az, 0.0), p.gain_db(az, 0.0), atol=0.2)
    ripple = np.ones(72)
    t2 = TabulatedPattern.from_pattern(p, azimuth_ripple_db=ripple)
    assert math.isclose(float(t2.gain_db(0.0, 0.0)), p.boresight_gain_dbi + 1.0)


def test_validation_names_the_problem() -> None:
    with pytest.raises(ValidationError, match="hpbw_h_deg"):
        PatchPattern(hpbw_h_deg=0.0)
    with pytest.raises(ValidationError, match="differ in length"):
        TabulatedPattern(azimuth_deg=[0.0, 10.0, 20.0], azimuth_gain_db=[1.0, 2.0])
    with pytest.raises(ValidationError, match="increasing"):
        TabulatedPattern(azimuth_deg=[10.0, 0.0], azimuth_gain_db=[1.0, 2.0])
    with pytest.raises(ValidationError, match="extra"):
        PatchPattern(gain=3.0)  # type: ignore[call-arg]
