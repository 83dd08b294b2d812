"""The phase tag locator on a synthetic moving antenna: round-trip phase (eq. 1) with a
different offset on every channel, von Mises read noise, a straight aperture path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfidloc.core.estimators.phase_track import (
    C_M_S,
    PhaseTagLocator,
    PhaseTrackConfig,
    kappa_from_r,
)
from rfidloc.core.types import Status
from rfidloc.scoring import POSITION_CHI2_95

CHANNELS_MHZ = [920.625 + 0.5 * i for i in range(8)]
TAG = (0.43, 0.62)


def _locator(
    seed: int,
    *,
    tag: tuple[float, float] = TAG,
    apertures: int = 50,
    step_m: float = 0.02,
    noise_rad: float = 0.1,
    reads: int = 3,
    config: PhaseTrackConfig | None = None,
) -> tuple[PhaseTagLocator, dict[float, float]]:
    """A locator fed by an antenna at x = step, 2 step, ... on y = 0 facing +y; the
    channel offsets it drew (uniform on the circle)."""
    rng = np.random.default_rng(seed)
    offsets = {f: float(rng.uniform(0.0, 2.0 * math.pi)) for f in CHANNELS_MHZ}
    loc = PhaseTagLocator(config or PhaseTrackConfig(max_range_m=2.0), seed)
    kappa = 1.0 / noise_rad**2
    for k in range(apertures):
        ax = step_m * (k + 1)
        d = math.hypot(tag[0] - ax, tag[1])
        for f in CHANNELS_MHZ:
            mean = 4.0 * math.pi * d * f * 1e6 / C_M_S + offsets[f]
            phases = (mean + rng.vonmises(0.0, kappa, size=reads)) % (2.0 * math.pi)
            loc.add_reads((ax, 0.0, math.pi / 2), 0, f, phases.tolist(), t=float(k))
    return loc, offsets


def test_a_tag_is_found_within_two_centimetres_with_every_channel_offset_unknown() -> None:
    loc, _ = _locator(seed=3)
    x, y, cov, status, quality = loc.world_estimate()
    err = np.array([x - TAG[0], y - TAG[1]])
    assert float(np.hypot(*err)) < 0.02, (x, y)
    assert status is Status.CONVERGED
    assert err @ np.linalg.solve(cov, err) <= POSITION_CHI2_95
    assert quality["apertures"] == 50 and quality["extent_m"] == pytest.approx(0.98)
    assert loc.reads == 50 * 8 * 3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_calibrated_offsets_add_the_channels_coherently_and_also_find_the_tag(seed: int) -> None:
    probe, offsets = _locator(seed, apertures=1)
    del probe
    tag_constant = 1.3  # the tag's own phase: one unknown on top of the channel table
    table = {str(f): (o - tag_constant) % (2.0 * math.pi) for f, o in offsets.items()}
    cfg = PhaseTrackConfig(max_range_m=2.0, phase_offsets_rad={"0": table})
    loc, _ = _locator(seed, config=cfg)
    x, y, _, status, _ = loc.world_estimate()
    assert math.hypot(x - TAG[0], y - TAG[1]) < 0.02 and status is Status.CONVERGED


def test_the_same_seed_gives_the_same_estimate_and_another_seed_another_fit() -> None:
    a = _locator(seed=7)[0].world_estimate()
    b = _locator(seed=7)[0].world_estimate()
    c = _locator(seed=8)[0].world_estimate()
    assert (a[0], a[1]) == (b[0], b[1]) and np.array_equal(a[2], b[2])
    assert not np.array_equal(a[2], c[2])  # other noise: another fitted concentration


def test_a_short_aperture_is_initialising_and_its_covariance_wide() -> None:
    loc, _ = _locator(seed=1, apertures=5)  # 0.08 m of track: far less than a wavelength
    _, _, cov, status, _ = loc.world_estimate()
    assert status is Status.INITIALISING
    assert math.sqrt(float(np.linalg.eigvalsh(cov).max())) > 0.1


def test_estimate_is_in_the_robot_frame_and_snapshot_restores_exactly() -> None:
    loc, _ = _locator(seed=5)
    x, y, _, _, _ = loc.world_estimate()
    est = loc.estimate((1.0, 0.0, math.pi / 2))  # robot at x = 1 facing +y
    assert est.x == pytest.approx(y) and est.y == pytest.approx(1.0 - x)
    assert est.range_m == pytest.approx(math.hypot(x - 1.0, y))
    again = PhaseTagLocator.restore(loc.snapshot())
    assert again.world_estimate()[:2] == (x, y)


def test_kappa_from_r_inverts_the_von_mises_mean_resultant_length() -> None:
    from scipy.special import i0, i1

    for kappa in (0.5, 2.0, 10.0, 100.0):
        r = float(i1(kappa) / i0(kappa))
        assert kappa_from_r(r) == pytest.approx(kappa, rel=0.05)


def _smoothly_mismatched(
    config: PhaseTrackConfig,
    tag: tuple[float, float],
    apertures: int,
    amplitude_rad: float,
    harmonic: float,
    rng: np.random.Generator | None = None,
) -> PhaseTagLocator:
    """A locator fed along x = 0.02, 0.04, ... with the round-trip phase plus a mismatch
    smooth along the path, ``amplitude cos(harmonic * angle of arrival)`` (an antenna's or
    tag's phase pattern), the same on every channel; read noise of 0.02 rad with ``rng``."""
    loc = PhaseTagLocator(config)
    for k in range(apertures):
        ax = 0.02 * (k + 1)
        d = math.hypot(tag[0] - ax, tag[1])
        mismatch = amplitude_rad * math.cos(harmonic * math.atan2(ax - tag[0], tag[1]))
        for f in CHANNELS_MHZ:
            phase = 4.0 * math.pi * d * f * 1e6 / C_M_S + mismatch
            if rng is not None:
                phase += float(rng.normal(0.0, 0.02))
            loc.add_reads((ax, 0.0, math.pi / 2), 0, f, [phase % (2.0 * math.pi)])
    return loc


def _floor_check(
    tags: tuple[tuple[float, float], ...], apertures: tuple[int, ...]
) -> dict[str, list[bool]]:
    """Per configuration, whether each converged pose holds the truth in its 95 % ellipse,
    over tracks with three smooth phase mismatches."""
    rng = np.random.default_rng(7)
    inside: dict[str, list[bool]] = {"default": [], "unfloored": []}
    configs = {
        "default": PhaseTrackConfig(max_range_m=2.0),
        "unfloored": PhaseTrackConfig(max_range_m=2.0, model_error_m=0.0, covariance="posterior"),
    }
    for tag in tags:
        for amplitude, harmonic in ((0.4, 3.0), (0.3, 2.0), (0.2, 4.0)):
            for n in apertures:
                for name, cfg in configs.items():
                    loc = _smoothly_mismatched(cfg, tag, n, amplitude, harmonic, rng)
                    x, y, cov, status, _ = loc.world_estimate()
                    if status is Status.CONVERGED:
                        e = np.array([x - tag[0], y - tag[1]])
                        inside[name].append(float(e @ np.linalg.solve(cov, e)) <= POSITION_CHI2_95)
    return inside


def test_with_the_model_error_floor_converged_poses_of_a_smooth_mismatch_hold_the_truth() -> None:
    """The default (a 1 cm model-error floor, eq. 5, and the block jackknife) against the
    unfloored posterior, on a track with a smooth phase mismatch the fit absorbs: every
    converged pose of the default holds the truth inside its 95 % ellipse, and it converges
    on the whole track; the unfloored posterior claims far too much."""
    inside = _floor_check((TAG,), (50,))
    assert len(inside["default"]) == 3 and all(inside["default"])
    assert np.mean(inside["unfloored"]) < 0.5


@pytest.mark.slow
def test_the_model_error_floor_holds_over_tag_positions_and_aperture_lengths() -> None:
    """The same over three tag positions and two aperture lengths."""
    inside = _floor_check(((0.43, 0.62), (0.30, 0.45), (0.65, 0.90)), (35, 50))
    assert len(inside["default"]) >= 6 and all(inside["default"])
    assert np.mean(inside["unfloored"]) < 0.5


def test_the_block_jackknife_widens_the_covariance_of_a_smoothly_mismatched_fit() -> None:
    """A phase error smooth along the path (as multipath and phase patterns give) biases
    the fit; the posterior of independent apertures does not see it, the jackknife in part."""
    covs, errs = {}, {}
    for kind in ("posterior", "block_jackknife"):
        cfg = PhaseTrackConfig(max_range_m=2.0, covariance=kind, model_error_m=0.0)
        loc = _smoothly_mismatched(cfg, TAG, 50, 0.4, 3.0)
        x, y, covs[kind], _, _ = loc.world_estimate()
        errs[kind] = np.array([x - TAG[0], y - TAG[1]])
    extra = covs["block_jackknife"] - covs["posterior"]
    assert np.all(np.linalg.eigvalsh(extra) >= -1e-12) and np.trace(extra) > 0.0
    assert np.array_equal(errs["posterior"], errs["block_jackknife"])  # the same peak
    e = errs["posterior"]
    # the error, mostly in range, moves towards the ellipse (a mismatch this smooth over the
    # whole path is a bias no delete-a-block spread captures in full)
    m2 = {k: float(e @ np.linalg.solve(c, e)) for k, c in covs.items()}
    assert m2["block_jackknife"] < 0.8 * m2["posterior"]


def _reflected(
    config: PhaseTrackConfig, tag: tuple[float, float], gamma: float, wall_y: float
) -> PhaseTagLocator:
    """A locator fed along x = 0.02 ... 1.00 with the phase of two paths: the direct one and
    the tag's image in a wall at ``y = wall_y`` (reflection coefficient ``gamma``), the same
    on every channel up to its wavelength; read noise 0.02 rad."""
    rng = np.random.default_rng(1)
    loc = PhaseTagLocator(config)
    image = (tag[0], 2.0 * wall_y - tag[1])
    for k in range(50):
        ax = 0.02 * (k + 1)
        d, d_img = math.hypot(tag[0] - ax, tag[1]), math.hypot(image[0] - ax, image[1])
        for f in CHANNELS_MHZ:
            b = 4.0 * math.pi * f * 1e6 / C_M_S
            phase = np.angle(np.exp(1j * b * d) + gamma * np.exp(1j * b * d_img))
            phase += rng.normal(0.0, 0.02)
            loc.add_reads((ax, 0.0, math.pi / 2), 0, f, [float(phase % (2.0 * math.pi))])
    return loc


def test_the_sandwich_covariance_converges_more_tracks_behind_a_reflector_and_honestly() -> None:
    """Two-path multipath gives residuals of a few tenths of a radian, autocorrelated along
    the path; the default's posterior, tempered by their AR(1) discount, spreads over the
    search region, the one tempered to their sandwich covariance (eq. 6) less: it converges
    on more of these tracks, and every converged pose of either holds the truth inside its
    95 % ellipse."""
    converged = {"default": 0, "sandwich": 0}
    configs = {
        "default": PhaseTrackConfig(max_range_m=2.0),
        "sandwich": PhaseTrackConfig(max_range_m=2.0, concentration="sandwich"),
    }
    for tag in ((0.30, 0.45), (0.10, 0.70), (0.90, 0.70)):
        for gamma, wall in ((0.5, 1.2), (0.6, -0.3)):
            for name, cfg in configs.items():
                loc = _reflected(cfg, tag, gamma, wall)
                x, y, cov, status, _ = loc.world_estimate()
                if status is Status.CONVERGED:
                    e = np.array([x - tag[0], y - tag[1]])
                    assert float(e @ np.linalg.solve(cov, e)) <= POSITION_CHI2_95, (name, tag)
                    converged[name] += 1
    assert converged["sandwich"] >= converged["default"] + 2, converged


def test_the_sandwich_covariance_finds_a_clean_track_and_holds_it() -> None:
    loc, _ = _locator(seed=3, config=PhaseTrackConfig(max_range_m=2.0, concentration="sandwich"))
    x, y, cov, status, _ = loc.world_estimate()
    err = np.array([x - TAG[0], y - TAG[1]])
    assert float(np.hypot(*err)) < 0.02 and status is Status.CONVERGED
    assert err @ np.linalg.solve(cov, err) <= POSITION_CHI2_95


@pytest.mark.parametrize("calibrated", [False, True])
@pytest.mark.parametrize("concentration", ["ar1", "sandwich"])
def test_the_compiled_kernel_gives_the_reference_estimates(
    calibrated: bool, concentration: str
) -> None:
    """kernel numba (the default) against numpy (the reference sums): the same peak cell,
    status and quality, the covariance equal to rounding; a channel at an irregular step
    and, calibrated, half the channels with a known offset (eq. 4 beside eq. 3)."""
    table = {str(f): 0.4 * i for i, f in enumerate(CHANNELS_MHZ[:4])} if calibrated else {}
    est = {}
    for kernel in ("numpy", "numba"):
        cfg = PhaseTrackConfig(
            max_range_m=1.5,
            kernel=kernel,
            concentration=concentration,
            phase_offsets_rad={"0": table} if table else {},
        )
        loc, _ = _locator(seed=5, apertures=24, step_m=0.03, noise_rad=0.4, config=cfg)
        loc.add_reads((0.75, 0.0, math.pi / 2), 0, 927.3, [0.1, 2.0], t=30.0)  # off-raster
        est[kernel] = loc.world_estimate()
    ref, fast = est["numpy"], est["numba"]
    assert (fast[0], fast[1]) == pytest.approx((ref[0], ref[1]), abs=1e-12)
    assert fast[3] is ref[3]
    np.testing.assert_allclose(fast[2], ref[2], rtol=1e-9, atol=1e-15)
    assert fast[4].keys() == ref[4].keys()
    for name, value in ref[4].items():
        assert fast[4][name] == pytest.approx(value, rel=1e-9, abs=1e-12), name
