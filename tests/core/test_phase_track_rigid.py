"""The ``rigid`` variant of the phase tag locator: five simulated tags on one strip parallel
to a straight track, each with round-trip phase (eq. 1) through
:func:`rfidloc.sim.phase.reported_phase` (a channel offset per tag and channel, the reader's
phase noise) plus its own smooth phase error along the track (a multipath-like ripple that
the single-tag fit takes up into its range)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfidloc.core.estimators.phase_track import C_M_S, PhaseTagLocator, PhaseTrackConfig
from rfidloc.core.estimators.phase_track_rigid import rigid_fit
from rfidloc.core.types import Status
from rfidloc.scoring import POSITION_CHI2_95
from rfidloc.sim.phase import offsets_rad, reported_phase

CHANNELS_MHZ = [920.625 + 0.5 * i for i in range(8)]
OFFSETS = [(-0.4, 0.0), (-0.2, 0.0), (0.0, 0.0), (0.2, 0.0), (0.4, 0.0)]
CENTRE = (0.5, 0.7)


def _strip(seed: int, ripple_rad: float, config: PhaseTrackConfig) -> list[PhaseTagLocator]:
    """One locator per tag, fed from 50 apertures 0.02 m apart on y = 0."""
    rng = np.random.default_rng(seed)
    locs = []
    for ox, oy in OFFSETS:
        tag = (CENTRE[0] + ox, CENTRE[1] + oy)
        offs = offsets_rad(rng, len(CHANNELS_MHZ))
        # the tag's own smooth mismatch: a ripple of random period (0.3-0.6 m) and phase
        period, shift = rng.uniform(0.3, 0.6), rng.uniform(0.0, 2.0 * math.pi)
        loc = PhaseTagLocator(config, seed)
        for k in range(50):
            ax = 0.02 * (k + 1)
            d = math.hypot(tag[0] - ax, tag[1])
            err = ripple_rad * math.sin(2.0 * math.pi * ax / period + shift)
            for c, f in enumerate(CHANNELS_MHZ):
                true = np.full(3, 4.0 * math.pi * d * f * 1e6 / C_M_S + err)
                phases = reported_phase(rng, true, offs[c])
                loc.add_reads((ax, 0.0, math.pi / 2), 0, f, phases.tolist(), t=float(k))
        locs.append(loc)
    return locs


def _errors(points: np.ndarray) -> np.ndarray:
    truth = np.array(OFFSETS) + np.array(CENTRE)
    diff = np.asarray(points - truth, dtype=float)
    return np.asarray(np.hypot(diff[:, 0], diff[:, 1]), dtype=float)


def _joint_against_alone(seeds: range) -> int:
    """Per seed: the joint fit within 0.05 m median and honest; how many seeds it beats the
    tags' own fits on."""
    cfg = PhaseTrackConfig(max_range_m=1.5, rigid=True)
    better = 0
    for seed in seeds:
        locs = _strip(seed, 0.5, cfg)
        alone = _errors(np.array([loc.world_estimate()[:2] for loc in locs]))
        fit = rigid_fit([(loc, np.array(o)) for loc, o in zip(locs, OFFSETS, strict=True)], cfg)
        assert fit is not None
        joint = _errors(fit.t + np.array(OFFSETS))
        assert float(np.median(joint)) < 0.05, (seed, joint)
        better += float(np.median(joint)) < float(np.median(alone))
        if fit.status is Status.CONVERGED:
            err = fit.t - np.array(CENTRE)
            assert err @ np.linalg.solve(fit.cov, err) <= POSITION_CHI2_95
        assert fit.quality["rigid_members"] == 5.0
    return better


def test_the_joint_fit_places_the_strip_closer_than_each_tag_alone_and_honestly() -> None:
    assert _joint_against_alone(range(1)) == 1


@pytest.mark.slow
def test_the_joint_fit_beats_the_tags_alone_over_seeds() -> None:
    # the ripple goes into each tag's range; the tags' ripples differ and partly cancel
    assert _joint_against_alone(range(1, 5)) >= 3


def test_without_the_ripple_the_strip_converges_within_two_centimetres() -> None:
    cfg = PhaseTrackConfig(max_range_m=1.5, rigid=True)
    locs = _strip(5, 0.0, cfg)
    fit = rigid_fit([(loc, np.array(o)) for loc, o in zip(locs, OFFSETS, strict=True)], cfg)
    assert fit is not None and fit.status is Status.CONVERGED
    assert float(np.max(_errors(fit.t + np.array(OFFSETS)))) < 0.02


def test_one_member_with_apertures_is_not_a_body() -> None:
    cfg = PhaseTrackConfig(max_range_m=1.5, rigid=True)
    locs = _strip(1, 0.0, cfg)
    empty = PhaseTagLocator(cfg)
    assert rigid_fit([(locs[0], np.zeros(2)), (empty, np.array([0.2, 0.0]))], cfg) is None
