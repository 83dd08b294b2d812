"""The ``steps`` phase model of the phase tag locator (eq. 8): the phase steps between
successive apertures fitted in place of the phase levels, on a synthetic straight track with
a different offset on every channel, and a model mismatch that is a random walk along the
track (the shape of the residuals of real tracks: lag-1 autocorrelation near 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfidloc.core.estimators.phase_track import C_M_S, PhaseTagLocator, PhaseTrackConfig
from rfidloc.core.estimators.phase_track_rigid import rigid_fit
from rfidloc.core.types import Status
from rfidloc.estimation.phase_track import COMPOSED, VARIANTS
from rfidloc.scoring import POSITION_CHI2_95

CHANNELS_MHZ = [920.625 + 0.5 * i for i in range(8)]


def _track(
    seed: int, config: PhaseTrackConfig, tag: tuple[float, float] = (0.5, 0.8), walk: float = 0.0
) -> PhaseTagLocator:
    """50 apertures 0.02 m apart on y = 0 facing +y, 3 reads per channel; the mismatch a
    random walk of ``walk`` rad per aperture, common to the channels."""
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(0.0, 2.0 * math.pi, len(CHANNELS_MHZ))
    loc = PhaseTagLocator(config, seed)
    mismatch = 0.0
    for k in range(50):
        ax = 0.02 * (k + 1)
        d = math.hypot(tag[0] - ax, tag[1])
        mismatch += float(rng.normal(0.0, walk)) if walk else 0.0
        for c, f in enumerate(CHANNELS_MHZ):
            mean = 4.0 * math.pi * d * f * 1e6 / C_M_S + offsets[c] + mismatch
            phases = (mean + rng.vonmises(0.0, 400.0, size=3)) % (2.0 * math.pi)
            loc.add_reads((ax, 0.0, math.pi / 2), 0, f, phases.tolist(), t=float(k))
    return loc


def _error(loc: PhaseTagLocator, tag: tuple[float, float]) -> tuple[float, bool]:
    """The final fit's error, and whether a converged fit holds the truth in its ellipse
    (True when not converged)."""
    x, y, cov, status, _ = loc.world_estimate()
    err = np.array([x - tag[0], y - tag[1]])
    honest = status is not Status.CONVERGED or err @ np.linalg.solve(cov, err) <= POSITION_CHI2_95
    return float(np.hypot(*err)), bool(honest)


def test_the_steps_find_a_clean_track_converged_and_inside_their_ellipse() -> None:
    loc = _track(3, PhaseTrackConfig(max_range_m=2.0, phase_model="steps"))
    err, honest = _error(loc, (0.5, 0.8))
    assert err < 0.02 and honest
    assert loc.status is Status.CONVERGED
    # the steps' floor is the levels' (eq. 5 in its Laplace form): the same order of spread
    lev = _track(3, PhaseTrackConfig(max_range_m=2.0))
    sd_steps, sd_levels = (t.world_estimate()[4]["std_m"] for t in (loc, lev))
    assert 0.3 < sd_steps / sd_levels < 3.0


def _mean_errors(seeds: range) -> tuple[float, float]:
    out = []
    for model in ("levels", "steps"):
        errs = []
        for seed in seeds:
            cfg = PhaseTrackConfig(max_range_m=2.0, phase_model=model)
            err, honest = _error(_track(seed, cfg, walk=0.08), (0.5, 0.8))
            assert honest, (model, seed, err)
            errs.append(err)
        out.append(float(np.mean(errs)))
    return out[0], out[1]


def test_under_a_random_walk_mismatch_the_steps_beat_the_levels() -> None:
    levels, steps = _mean_errors(range(4))
    assert steps < levels, (levels, steps)


@pytest.mark.slow
def test_under_a_random_walk_mismatch_the_steps_beat_the_levels_over_seeds() -> None:
    levels, steps = _mean_errors(range(4, 16))
    assert steps < 0.9 * levels, (levels, steps)


def test_the_rigid_strip_from_the_steps_holds_the_truth() -> None:
    cfg = PhaseTrackConfig(max_range_m=1.5, rigid=True, phase_model="steps")
    offsets = [(-0.4, 0.0), (-0.2, 0.0), (0.0, 0.0), (0.2, 0.0), (0.4, 0.0)]
    locs = [
        _track(s, cfg, tag=(0.5 + ox, 0.7 + oy), walk=0.05) for s, (ox, oy) in enumerate(offsets)
    ]
    fit = rigid_fit([(loc, np.array(o)) for loc, o in zip(locs, offsets, strict=True)], cfg)
    assert fit is not None
    err = fit.t - np.array([0.5, 0.7])
    assert float(np.hypot(*err)) < 0.03, err
    assert fit.quality["model_error_inflation"] == 1.0  # eq. 8's floor is added, not eq. 5's
    if fit.status is Status.CONVERGED:
        assert err @ np.linalg.solve(fit.cov, err) <= POSITION_CHI2_95


def test_the_sandwich_concentration_of_the_steps_is_finite_and_honest() -> None:
    # eq. 6 over the apertures that end a step: a concentration of the order of the AR(1)
    # one, and on a random-walk track a fit whose converged ellipse holds the truth
    # (the steps of a random walk are independent, so the two agree within a factor)
    for seed in (1,):
        ar1 = _track(seed, PhaseTrackConfig(max_range_m=2.0, phase_model="steps"), walk=0.08)
        cfg = PhaseTrackConfig(max_range_m=2.0, phase_model="steps", concentration="sandwich")
        sw = _track(seed, cfg, walk=0.08)
        err, honest = _error(sw, (0.5, 0.8))
        assert honest and err < 0.06, (seed, err)
        k_ar1, k_sw = (t.world_estimate()[4]["kappa_eff"] for t in (ar1, sw))
        assert 0.0 < k_sw < cfg.kappa_max and 0.5 < k_sw / k_ar1 < 3.0, (k_ar1, k_sw)
        # the peak is the same: the concentration changes the spread only
        assert np.allclose(sw.world_estimate()[:2], ar1.world_estimate()[:2])


def test_the_composed_variants_lay_their_parts_over_one_another() -> None:
    for name in COMPOSED:
        parts = name.split("+")
        want: dict[str, object] = {}
        for part in parts:
            want |= VARIANTS[part]
        assert VARIANTS[name] == want, name
        PhaseTrackConfig(**VARIANTS[name])  # every composition is a valid config
    assert VARIANTS["rigid+steps"] == {"rigid": True, "phase_model": "steps"}


def test_the_strip_from_the_steps_with_sandwich_weights_holds_the_truth() -> None:
    # rigid+sandwich+steps: one member with a strong random-walk mismatch fits worst, so
    # its sandwich concentration (its weight in eq. R1) is the smallest; the strip holds
    cfg = PhaseTrackConfig(max_range_m=1.5, **VARIANTS["rigid+sandwich+steps"])
    offsets = [(-0.4, 0.0), (-0.2, 0.0), (0.0, 0.0), (0.2, 0.0), (0.4, 0.0)]
    walks = [0.3, 0.05, 0.05, 0.05, 0.05]
    locs = [
        _track(s, cfg, tag=(0.5 + ox, 0.7 + oy), walk=w)
        for s, ((ox, oy), w) in enumerate(zip(offsets, walks, strict=True))
    ]
    kappas = [loc.world_estimate()[4]["kappa_eff"] for loc in locs]
    assert int(np.argmin(kappas)) == 0, kappas
    fit = rigid_fit([(loc, np.array(o)) for loc, o in zip(locs, offsets, strict=True)], cfg)
    assert fit is not None
    err = fit.t - np.array([0.5, 0.7])
    assert float(np.hypot(*err)) < 0.03, err
    if fit.status is Status.CONVERGED:
        assert err @ np.linalg.solve(fit.cov, err) <= POSITION_CHI2_95


def _strip_errors(variant: str, seeds: range) -> list[float]:
    """The strip's error at 0.9 m off the track, five members with random-walk mismatches of
    0.03-0.25 rad per aperture (a different one per member)."""
    offsets = [(-0.4, 0.0), (-0.2, 0.0), (0.0, 0.0), (0.2, 0.0), (0.4, 0.0)]
    cfg = PhaseTrackConfig(max_range_m=1.5, **VARIANTS[variant])
    out = []
    for seed in seeds:
        walks = np.random.default_rng(100 + seed).uniform(0.03, 0.25, len(offsets))
        locs = [
            _track(100 * seed + j, cfg, tag=(0.5 + o[0], 0.9), walk=float(w))
            for j, (o, w) in enumerate(zip(offsets, walks, strict=True))
        ]
        fit = rigid_fit([(loc, np.array(o)) for loc, o in zip(locs, offsets, strict=True)], cfg)
        assert fit is not None
        err = fit.t - np.array([0.5, 0.9])
        if fit.status is Status.CONVERGED:
            assert err @ np.linalg.solve(fit.cov, err) <= POSITION_CHI2_95, (variant, seed)
        out.append(float(np.hypot(*err)))
    return out


@pytest.mark.long
def test_under_random_walk_mismatches_the_strips_from_the_steps_beat_the_levels_strip() -> None:
    levels = float(np.mean(_strip_errors("rigid", range(8))))
    for variant in ("rigid+steps", "rigid+sandwich+steps"):
        steps = float(np.mean(_strip_errors(variant, range(8))))
        assert steps < 0.7 * levels, (variant, levels, steps)
