"""Shared particle-filter utilities: resampling, weights, KLD, recovery, pose statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydantic import ValidationError

from rfidloc.core.angles import angle_diff, circular_mean, wrap_angle
from rfidloc.core.particles import (
    ParticleFilterConfig,
    RecentMean,
    RecoveryMonitor,
    best_cluster_mask,
    effective_sample_size,
    kld_resample,
    kld_sample_count,
    low_variance_resample,
    mode_split,
    normalise_log_weights,
    weighted_pose_stats,
)
from rfidloc.core.types import decode_array, encode_array, rng_from_state, rng_state

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@given(st.floats(-1e9, 1e9, allow_nan=False))
def test_wrap_angle_range_and_identity(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)


def test_circular_mean_across_the_seam() -> None:
    m = circular_mean([math.pi - 0.1, -math.pi + 0.1])
    assert abs(abs(m) - math.pi) < 1e-12
    assert math.isclose(float(angle_diff(0.1, -0.1)), 0.2)
    assert math.isclose(float(angle_diff(-math.pi + 0.05, math.pi - 0.05)), 0.1)


@given(arrays(np.float64, st.integers(1, 200), elements=st.floats(-700, 700)))
def test_normalised_weights_sum_to_one(log_w: np.ndarray) -> None:
    w = normalise_log_weights(log_w)
    assert np.all(w >= 0)
    assert math.isclose(float(w.sum()), 1.0, rel_tol=1e-9)
    assert 1.0 - 1e-9 <= effective_sample_size(w) <= log_w.size + 1e-9


def test_all_minus_infinity_weights_become_uniform() -> None:
    w = normalise_log_weights(np.full(4, -np.inf))
    assert np.allclose(w, 0.25)


@settings(max_examples=60)
@given(
    arrays(np.float64, st.integers(1, 100), elements=st.floats(0.0, 1.0)),
    st.integers(1, 500),
    st.integers(0, 2**32 - 1),
)
def test_low_variance_resampling_counts(raw: np.ndarray, n: int, seed: int) -> None:
    if raw.sum() <= 0:
        raw = np.ones_like(raw)
    w = raw / raw.sum()
    idx = low_variance_resample(np.random.default_rng(seed), w, n)
    assert idx.shape == (n,)
    assert idx.min() >= 0 and idx.max() < w.size
    counts = np.bincount(idx, minlength=w.size)
    # systematic resampling: each count is within one of n * w
    assert np.all(np.abs(counts - n * w) <= 1.0 + 1e-9)
    assert np.all(counts[w == 0] == 0)


def test_kld_bound_grows_with_bins_and_matches_fox() -> None:
    # Fox (2003): k=2 bins, eps=0.01 -> ~ chi2(1) quantile / (2 eps); ppf(0.99, 1) = 6.63
    assert abs(kld_sample_count(2, 0.01, 0.99) - 6.63 / 0.02) < 5
    counts = [kld_sample_count(k, 0.05, 0.99) for k in (1, 2, 5, 20, 100)]
    assert counts == sorted(counts) and counts[0] == 1


def test_kld_resample_adapts_to_spread() -> None:
    rng = np.random.default_rng(3)
    cfg = ParticleFilterConfig(min_particles=10, max_particles=5000, pf_err=0.05)
    w = np.full(5000, 1 / 5000)
    tight = rng.normal(scale=0.05, size=(5000, 2))
    wide = rng.uniform(-10, 10, size=(5000, 2))
    n_tight = kld_resample(rng, w, tight, None, cfg).size
    n_wide = kld_resample(rng, w, wide, None, cfg).size
    assert 10 <= n_tight < 200 < n_wide <= 5000


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValidationError, match="min_particles"):
        ParticleFilterConfig(min_particles=600, max_particles=500)
    with pytest.raises(ValidationError, match="recovery_alpha_slow"):
        ParticleFilterConfig(recovery_alpha_slow=0.5, recovery_alpha_fast=0.1)


def test_recovery_monitor_injects_after_likelihood_drop() -> None:
    mon = RecoveryMonitor(alpha_slow=0.001, alpha_fast=0.1)
    for _ in range(50):
        assert mon.update(1.0) == pytest.approx(0.0, abs=1e-9)
    rates = [mon.update(0.01) for _ in range(20)]
    assert rates[-1] > 0.5
    assert RecoveryMonitor(0.0, 0.0).update(0.0) == 0.0


def test_weighted_pose_stats_against_numpy() -> None:
    rng = np.random.default_rng(1)
    xy = rng.normal([1.0, -2.0], [0.3, 0.1], size=(20000, 2))
    th = wrap_angle(rng.normal(math.pi, 0.05, size=20000))
    w = np.full(20000, 1.0)
    mean, cov = weighted_pose_stats(xy, th, w)
    assert np.allclose(mean[:2], [1.0, -2.0], atol=0.01)
    assert abs(angle_diff(mean[2], math.pi)) < 0.005
    assert np.allclose(np.diag(cov), [0.09, 0.01, 0.0025], rtol=0.05)
    assert np.allclose(cov, cov.T)


def test_best_cluster_picks_heavier_mode() -> None:
    rng = np.random.default_rng(2)
    a = rng.normal([0, 0], 0.05, size=(300, 2))
    b = rng.normal([5, 5], 0.05, size=(100, 2))
    xy = np.vstack([a, b])
    w = np.concatenate([np.full(300, 1.0), np.full(100, 5.0)])
    mask = best_cluster_mask(xy, w, cell=0.25)
    assert mask.sum() == 100 and mask[300:].all()


def _blobs(rng: np.random.Generator, centres: list[tuple[float, float]], n: int, std: float):
    return np.vstack([rng.normal(c, std, size=(n, 2)) for c in centres])


def test_mode_split_sees_two_separated_blobs_and_one_blob_as_one() -> None:
    rng = np.random.default_rng(3)
    xy = _blobs(rng, [(0.0, 0.0), (3.0, 0.0)], 200, 0.2)
    w = np.r_[np.full(200, 0.7), np.full(200, 0.3)]
    split = mode_split(xy, w, 0.5)
    assert split.second_weight == pytest.approx(0.3, abs=0.01)
    # Ashman's D of two 0.2 m blobs 3 m apart: sqrt(2) 3 / sqrt(2 (0.04 + 0.25^2 / 12)) ~ 14
    assert 12.0 < split.separation < 16.0
    assert split.spread < 0.3
    assert split.ambiguous(0.05, 2.0, 1.0)
    assert not split.ambiguous(0.35, 2.0, 1.0)  # the second mode is too light
    assert not split.ambiguous(0.05, 2.0, 0.1)  # each mode wider than a converged one
    one = mode_split(_blobs(rng, [(0.0, 0.0)], 400, 0.2), np.ones(400), 0.5)
    assert one.second_weight < 0.05 or one.separation < 2.0


def test_recent_mean_is_cumulative_until_it_spans_one_over_alpha() -> None:
    m = RecentMean(alpha=0.1)
    for v in (1.0, 2.0, 3.0):
        m.update(v)
    assert m.mean == pytest.approx(2.0) and not m.spans  # the plain mean of three
    for _ in range(7):
        m.update(2.0)
    assert m.spans and m.mean == pytest.approx(2.0)
    m.update(12.0)  # now exponential: a tenth of the step
    assert m.mean == pytest.approx(3.0)


@settings(max_examples=30)
@given(arrays(np.float64, st.tuples(st.integers(0, 20), st.integers(1, 4)), elements=finite))
def test_array_encoding_is_bit_exact(a: np.ndarray) -> None:
    b = decode_array(encode_array(a))
    assert b.dtype == a.dtype and b.shape == a.shape and a.tobytes() == b.tobytes()


def test_rng_state_round_trip() -> None:
    rng = np.random.default_rng(42)
    rng.random(7)
    clone = rng_from_state(rng_state(rng))
    assert np.array_equal(rng.random(100), clone.random(100))
