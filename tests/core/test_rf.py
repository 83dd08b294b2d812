"""UHF forward-link physics against values worked by hand (Deyle et al. eqs. 3-5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rfidloc.core import rf
from rfidloc.core.antenna import PatchPattern, TabulatedPattern


def test_db_helpers_round_trip_and_known_values() -> None:
    assert math.isclose(float(rf.db_to_linear(3.0)), 1.9952623, rel_tol=1e-7)
    assert math.isclose(float(rf.dbm_to_watts(30.0)), 1.0)
    assert math.isclose(float(rf.dbm_to_watts(-13.0)), 50.12e-6, rel_tol=1e-3)  # paper: 50 uW
    assert math.isclose(float(rf.watts_to_dbm(3.1e-3)), 4.91, abs_tol=0.01)  # paper: 5 dBm
    assert math.isclose(float(rf.linear_to_db(rf.db_to_linear(-2.5))), -2.5)


@given(st.floats(-100.0, 100.0))
def test_db_linear_inverse(x: float) -> None:
    assert math.isclose(float(rf.linear_to_db(rf.db_to_linear(x))), x, abs_tol=1e-9)


def test_friis_at_1_and_10_m() -> None:
    # lambda = 3e8 / 915e6 = 0.32787 m; PL(1 m) = (lambda / 4 pi)^2 = 6.807e-4 = -31.67 dB
    assert math.isclose(float(rf.friis_path_loss(1.0)), 6.8072e-4, rel_tol=1e-4)
    assert math.isclose(float(rf.friis_path_loss_db(1.0)), -31.670, abs_tol=1e-3)
    # ten times further: 20 dB more loss
    assert math.isclose(float(rf.friis_path_loss_db(10.0)), -51.670, abs_tol=1e-3)
    assert math.isclose(
        float(rf.friis_path_loss(10.0)), float(rf.db_to_linear(rf.friis_path_loss_db(10.0)))
    )


def test_max_direct_read_range_at_30_dbm() -> None:
    # margin = 30 - 2.5 + 1 + 8.5 - (-13) = 50 dB -> d = lambda / (4 pi) * 10^(50/20) = 8.25 m
    d = rf.direct_read_range_m(30.0, 8.5)
    assert math.isclose(d, 0.327869 / (4 * math.pi) * 10**2.5, rel_tol=1e-5)
    assert 8.2 < d < 8.3
    # and the threshold test agrees on either side of that distance
    for dist, powered in ((0.99 * d, True), (1.01 * d, False)):
        p_inc = rf.incident_power_dbm(30.0, 8.5 + rf.friis_path_loss_db(dist))
        assert bool(rf.tag_powers_up(p_inc)) is powered


def test_paper_constants() -> None:
    assert rf.POWER_LEVELS_DBM[0] == 5.0 and rf.POWER_LEVELS_DBM[-1] == 30.0
    assert len(rf.POWER_LEVELS_DBM) == 9
    assert np.allclose(np.degrees(rf.antenna_azimuths_rad()), [0, 60, 120, 180, 240, 300])
    assert (rf.TAG_THRESHOLD_DBM, rf.TAG_GAIN_DBI, rf.CABLE_LOSS_DB) == (-13.0, 1.0, -2.5)


def test_image_path_lengths_and_angles() -> None:
    # antenna 1 m, tag 1 m high, 4 m away, ceiling 3 m: direct 4, ground image at z=-1
    # (dz=-2), ceiling image at z=5 (dz=4)
    p = rf.image_paths(4.0, 0.0, antenna_height_m=1.0, tag_height_m=1.0, ceiling_height_m=3.0)
    assert np.allclose(p.length_m, [4.0, math.hypot(4, 2), math.hypot(4, 4)])
    assert np.allclose(p.elevation_rad, [0.0, math.atan2(-2, 4), math.pi / 4])
    assert np.allclose(p.azimuth_rad, 0.0)
    assert list(p.bounces) == [0, 1, 1]
    los = rf.image_paths(
        4.0, 0.0, antenna_height_m=1.0, tag_height_m=1.0, ceiling_height_m=3.0, model="los"
    )
    assert los.length_m.shape == (1,)
    # azimuth is relative to boresight and wrapped
    q = rf.image_paths(
        0.0,
        2.0,
        antenna_height_m=1.0,
        tag_height_m=1.0,
        ceiling_height_m=3.0,
        boresight_azimuth_rad=math.radians(-120.0),
    )
    assert np.allclose(np.degrees(q.azimuth_rad), -150.0)


def test_channel_gain_is_a_linear_power_sum() -> None:
    iso = PatchPattern(
        boresight_gain_dbi=0.0, hpbw_h_deg=360.0, hpbw_v_deg=180.0, front_back_db=0.0
    )
    p = rf.image_paths(4.0, 0.0, antenna_height_m=1.0, tag_height_m=1.0, ceiling_height_m=3.0)
    expect = sum(float(rf.friis_path_loss(d)) for d in p.length_m)
    got = rf.channel_gain_db(p, iso)
    assert math.isclose(float(got), 10 * math.log10(expect), abs_tol=1e-9)
    # 3 dB per bounce lowers each bounce path's power by half
    lossy = rf.channel_gain_db(p, iso, reflection_loss_db=10 * math.log10(2))
    expect2 = float(rf.friis_path_loss(p.length_m[0])) + 0.5 * sum(
        float(rf.friis_path_loss(d)) for d in p.length_m[1:]
    )
    assert math.isclose(float(lossy), 10 * math.log10(expect2), abs_tol=1e-9)
    # multipath only ever adds power
    los = rf.channel_gain_db(
        rf.image_paths(
            4.0, 0.0, antenna_height_m=1.0, tag_height_m=1.0, ceiling_height_m=3.0, model="los"
        ),
        iso,
    )
    assert float(got) > float(los)


def test_vectorised_over_positions() -> None:
    pat = PatchPattern()
    xy = np.random.default_rng(0).uniform(-8, 8, size=(50, 2))
    p = rf.image_paths(
        xy[:, 0], xy[:, 1], antenna_height_m=1.0, tag_height_m=0.8, ceiling_height_m=2.85
    )
    g = rf.channel_gain_db(p, pat)
    assert g.shape == (50,)
    one = [
        float(
            rf.channel_gain_db(
                rf.image_paths(x, y, antenna_height_m=1.0, tag_height_m=0.8, ceiling_height_m=2.85),
                pat,
            )
        )
        for x, y in xy
    ]
    assert np.allclose(g, one)


def test_tabulated_pattern_works_in_the_channel() -> None:
    tab = TabulatedPattern.from_pattern(PatchPattern())
    p = rf.image_paths(3.0, 1.0, antenna_height_m=1.0, tag_height_m=1.0, ceiling_height_m=2.85)
    assert (
        abs(float(rf.channel_gain_db(p, tab)) - float(rf.channel_gain_db(p, PatchPattern()))) < 0.5
    )


def test_unknown_model_rejected() -> None:
    with pytest.raises(ValueError, match="propagation model"):
        rf.image_paths(
            1.0, 0.0, antenna_height_m=1.0, tag_height_m=1.0, ceiling_height_m=3.0, model="coherent"
        )  # type: ignore[arg-type]
