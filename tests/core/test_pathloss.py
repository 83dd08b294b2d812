"""Log-distance path loss, angle-dependent loss models and reader quantisation (Saab eqs. 1-4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from rfidloc.core.pathloss import (
    PathLossModel,
    PiecewiseLoss,
    QuadraticLoss,
    Reflector,
    RssiModel,
    TabulatedLoss,
    polar_from_antenna,
    quantise_power,
    simulate_rss,
)


def test_mean_rss_at_reference_and_per_decade() -> None:
    m = PathLossModel(p_r_d0_dbm=-40.0, d0_m=1.0, q=3.0, angle_loss=QuadraticLoss())
    assert m.mean_rss_dbm(1.0, 0.0) == pytest.approx(-40.0)
    # eq. 4: 10 q dB per decade of distance
    assert m.mean_rss_dbm(10.0, 0.0) == pytest.approx(-70.0)
    assert m.mean_rss_dbm(2.0, 0.0) - m.mean_rss_dbm(4.0, 0.0) == pytest.approx(30 * math.log10(2))


def test_angle_loss_is_subtracted() -> None:
    """Received power falls off boresight (the documented sign decision)."""
    m = PathLossModel(q=2.0, angle_loss=QuadraticLoss(coeff_db_per_deg2=2e-3))
    on = m.mean_rss_dbm(3.0, 0.0)
    off = m.mean_rss_dbm(3.0, math.radians(40.0))
    assert off == pytest.approx(on - 2e-3 * 40.0**2)
    assert off < on


def test_piecewise_loss_section_vi() -> None:
    loss = PiecewiseLoss()
    phis = np.radians([0.0, 20.0, 30.0, -30.0, 31.0, -45.0])
    expected = [0.0, 0.0, 0.0, 0.0, 2.2e-3 * 31**2, 2.2e-3 * 45**2]
    np.testing.assert_allclose(loss.loss_db(phis), expected)


def test_tabulated_loss_interpolates_and_is_symmetric() -> None:
    loss = TabulatedLoss(angles_deg=(0.0, 30.0, 60.0), loss_db_values=(0.0, 1.0, 4.0))
    np.testing.assert_allclose(
        loss.loss_db(np.radians([15.0, -15.0, 45.0, 90.0])), [0.5, 0.5, 2.5, 4.0]
    )
    asym = TabulatedLoss(
        angles_deg=(-60.0, 0.0, 60.0), loss_db_values=(6.0, 0.0, 2.0), symmetric=False
    )
    np.testing.assert_allclose(asym.loss_db(np.radians([-30.0, 30.0])), [3.0, 1.0])


def test_tabulated_loss_validation_names_fields() -> None:
    with pytest.raises(ValidationError, match="angles_deg"):
        TabulatedLoss(angles_deg=(0.0, 30.0, 20.0), loss_db_values=(0.0, 1.0, 2.0))
    with pytest.raises(ValidationError, match="loss_db_values"):
        TabulatedLoss(angles_deg=(0.0, 30.0), loss_db_values=(0.0, 1.0, 2.0))


def test_model_discriminates_loss_kind_from_json() -> None:
    m = PathLossModel.model_validate(
        {"q": 2.0, "angle_loss": {"kind": "piecewise", "flat_half_width_deg": 25.0}}
    )
    assert isinstance(m.angle_loss, PiecewiseLoss)
    assert m.angle_loss.flat_half_width_deg == 25.0
    with pytest.raises(ValidationError, match="q"):
        PathLossModel(q=-1.0)


def test_quantise_nearest_multiple() -> None:
    np.testing.assert_allclose(quantise_power([-40.4, -40.6, -40.5001], 1.0), [-40.0, -41.0, -41.0])
    np.testing.assert_allclose(quantise_power([-40.04, -40.06], 0.1), [-40.0, -40.1])
    x = np.array([-55.123, -61.9])
    np.testing.assert_array_equal(quantise_power(x, 0.0), x)
    with pytest.raises(ValueError):
        quantise_power(x, -1.0)


@given(
    p=st.floats(min_value=-120.0, max_value=0.0, allow_nan=False),
    dp=st.floats(min_value=0.01, max_value=3.0),
)
@settings(max_examples=200, deadline=None)
def test_quantisation_error_within_half_step(p: float, dp: float) -> None:
    q = float(quantise_power(p, dp))
    assert abs(q - p) <= dp / 2 + 1e-9
    assert abs(q / dp - round(q / dp)) < 1e-6


def test_simulate_rss_seeded_noise_and_quantisation() -> None:
    m = PathLossModel(p_r_d0_dbm=-40.0, q=2.0, angle_loss=PiecewiseLoss())
    d = np.full(20_000, 2.0)
    phi = np.zeros_like(d)
    a = simulate_rss(m, d, phi, sigma_db=1.0, delta_p_db=0.0, rng=np.random.default_rng(3))
    b = simulate_rss(m, d, phi, sigma_db=1.0, delta_p_db=0.0, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert np.mean(a) == pytest.approx(float(m.mean_rss_dbm(2.0, 0.0)), abs=0.05)
    assert np.std(a) == pytest.approx(1.0, rel=0.03)
    q = simulate_rss(m, d, phi, sigma_db=1.0, delta_p_db=1.0, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(q, np.round(q))


def test_polar_from_antenna_uses_boresight() -> None:
    d, phi = polar_from_antenna(np.array([[0.0, 2.0], [1.0, 1.0]]), (0.0, 0.0), math.pi / 2)
    np.testing.assert_allclose(d, [2.0, math.sqrt(2.0)])
    np.testing.assert_allclose(phi, [0.0, -math.pi / 4], atol=1e-12)


def test_rssi_model_adds_antenna_tag_and_channel_offsets() -> None:

    m = RssiModel(
        p_r_d0_dbm=-45.0,
        q=2.0,
        angle_loss=QuadraticLoss(coeff_db_per_deg2=1e-3),
        sigma_db=1.5,
        channel_offsets_db={920.625: 0.7, 921.125: -0.7},
    )
    base = PathLossModel(p_r_d0_dbm=-45.0, q=2.0, angle_loss=QuadraticLoss(coeff_db_per_deg2=1e-3))
    d, phi = np.array([0.5, 1.0, 2.0]), np.radians([0.0, 20.0, -40.0])
    plain = base.mean_rss_dbm(d, phi)
    np.testing.assert_allclose(m.mean_rss_dbm(d, phi), plain)
    got = m.mean_rss_dbm(
        d,
        phi,
        antenna_offset_db=np.array([1.0, 0.0, -2.0]),
        tag_offset_db=0.5,
        channel_mhz=np.array([920.6251, 921.125, 999.0]),  # within 1 kHz, exact, unknown
    )
    np.testing.assert_allclose(got, plain + np.array([1.0 + 0.5 + 0.7, 0.5 - 0.7, -2.0 + 0.5]))
    assert m.channel_offset_db(np.array([np.nan])).tolist() == [0.0]
    folded = m.path_loss(antenna_offset_db=-4.0)
    assert type(folded) is PathLossModel
    np.testing.assert_allclose(folded.mean_rss_dbm(d, phi), plain - 4.0)


def test_rssi_model_rejects_non_finite_offsets() -> None:

    with pytest.raises(ValidationError, match="channel_offsets_db"):
        RssiModel(channel_offsets_db={920.0: float("nan")})
    with pytest.raises(ValidationError, match="sigma_db"):
        RssiModel(sigma_db=-1.0)


def test_reflectors_add_the_coherent_two_ray_term_at_the_reads_channel() -> None:
    """A floor 0.5 m below antenna and tag: image path sqrt(d^2 + 1), field sum squared twice
    (out and back); a channel changes the term, a read without one uses ``frequency_mhz``;
    ``path_loss`` keeps the reflectors for estimators that model no channels."""
    floor = Reflector(
        distance_m=0.5, normal_elevation_deg=-90.0, reflection_coeff=0.4, reflection_phase_rad=1.0
    )
    m = RssiModel(p_r_d0_dbm=-40.0, q=2.0, reflectors=(floor,), frequency_mhz=920.0)
    plain = RssiModel(p_r_d0_dbm=-40.0, q=2.0)
    d = np.array([0.6, 1.1, 1.7])
    phi = np.array([0.0, 0.4, -0.7])
    d1 = np.sqrt(d**2 + 1.0)
    for f_mhz in (920.0, 926.0):
        k = 2 * math.pi * f_mhz * 1e6 / 3.0e8
        h = 1 + 0.4 * np.exp(1j * 1.0) * (d / d1) * np.exp(-1j * k * (d1 - d))
        expected = plain.mean_rss_dbm(d, phi) + 40 * np.log10(np.abs(h))
        got = m.mean_rss_dbm(d, phi, channel_mhz=np.full(3, f_mhz))
        np.testing.assert_allclose(got, expected, atol=1e-9)
    at_920 = m.mean_rss_dbm(d, phi, channel_mhz=np.full(3, 920.0))
    np.testing.assert_allclose(m.mean_rss_dbm(d, phi, channel_mhz=np.full(3, np.nan)), at_920)
    np.testing.assert_allclose(m.path_loss().mean_rss_dbm(d, phi), at_920)
    assert not np.allclose(at_920, m.mean_rss_dbm(d, phi, channel_mhz=np.full(3, 926.0)))
    # the site document round-trips the reflectors
    assert RssiModel.model_validate(m.model_dump(mode="json")) == m


def test_wall_image_path_is_antenna_to_wall_to_tag() -> None:
    """A wall 2 m ahead (normal along boresight): a tag 1 m ahead sees a 3 m bounce; one 1 m
    to the side of the boresight, a path to its image at (3, 1)."""
    wall = Reflector(distance_m=2.0, reflection_coeff=0.5)
    got = wall.path_length_m(np.array([1.0, math.hypot(1.0, 1.0)]), np.array([0.0, math.pi / 4]))
    np.testing.assert_allclose(got, [3.0, math.hypot(3.0, 1.0)])
    with pytest.raises(ValidationError):
        Reflector(distance_m=1.0, reflection_coeff=1.5)
