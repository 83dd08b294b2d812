"""HfMcl: likelihoods (eq. 6), reinitialisation (eq. 4), eq. 3 ordering, state, convergence."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from rfidloc.core.angles import angle_diff
from rfidloc.core.estimators.hf_mcl import HfMcl, HfMclConfig, log_likelihood
from rfidloc.core.hf import TagField, cross_layout_8, reader_positions_world, tag_lattice
from rfidloc.core.particles import ParticleFilterConfig, weighted_pose_stats
from rfidloc.core.types import Status, encode_array

LAYOUT = cross_layout_8()
TAGS_100 = tag_lattice(100, 3.0, 3.0)


def _with_particles(mcl: HfMcl, xy: np.ndarray, theta: np.ndarray) -> HfMcl:
    """The same estimator with the given particle set (uniform weights)."""
    snap = mcl.snapshot()
    snap["xy"] = encode_array(np.asarray(xy, dtype=float))
    snap["theta"] = encode_array(np.asarray(theta, dtype=float))
    snap["w"] = encode_array(np.full(len(theta), 1.0 / len(theta)))
    snap["cached"] = None
    return HfMcl.restore(snap)


def _odometry(prev: np.ndarray, cur: np.ndarray) -> tuple[float, float, float]:
    c, s = math.cos(prev[2]), math.sin(prev[2])
    gx, gy = cur[0] - prev[0], cur[1] - prev[1]
    return c * gx + s * gy, -s * gx + c * gy, float(angle_diff(cur[2], prev[2]))


def _drive(mcl: HfMcl, poses: np.ndarray, field: TagField, rng: np.random.Generator) -> None:
    for k in range(1, poses.shape[0]):
        dx, dy, dth = _odometry(poses[k - 1], poses[k])
        n = rng.normal(0.0, 1.0, 3) * np.array([0.001, 0.001, 0.0025])
        mcl.update_motion(dx + n[0], dy + n[1], dth + n[2])
        mcl.update_observation(field.detect(poses[k], LAYOUT), t=0.05 * k)


def _route(n: int, start=(0.93, 1.07, 0.3), step=0.005, turn=0.004) -> np.ndarray:
    poses = [np.array(start, dtype=float)]
    for _ in range(n):
        p = poses[-1]
        poses.append(
            np.array([p[0] + step * math.cos(p[2]), p[1] + step * math.sin(p[2]), p[2] + turn])
        )
    return np.array(poses)


def test_likelihood_eq6_by_hand() -> None:
    sigma, beta = 0.03, 0.7
    d = np.array([0.0, 0.029, 0.031, 0.06])
    comb = np.exp(log_likelihood(d**2, "combination", sigma, beta))
    np.testing.assert_allclose(comb[:2], 1.0)
    np.testing.assert_allclose(comb[2:], beta * np.exp(-0.5 * d[2:] ** 2 / sigma**2))
    gauss = np.exp(log_likelihood(d**2, "gaussian", sigma, beta))
    np.testing.assert_allclose(gauss, np.exp(-0.5 * d**2 / sigma**2))


def test_config_defaults_are_the_paper_8_reader_system() -> None:
    cfg = HfMclConfig()
    assert cfg.filter.min_particles == cfg.filter.max_particles == 500
    assert len(cfg.reader_positions_m) == 8
    assert math.isclose(cfg.horizontal_radius_m, 0.030)
    assert math.isclose(cfg.sigma_m, 0.030)
    assert cfg.likelihood == "combination" and cfg.reinit
    assert cfg.estimate_type == "weighted_mean" and not cfg.negative_information


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"reinit_alpha": 1.5}, "reinit_alpha"),
        ({"motion_sigma": (0.01, -0.01, 0.0)}, "motion_sigma"),
        ({"likelihood": "laplace"}, "likelihood"),
        ({"reader_positions_m": ()}, "reader_positions_m"),
        ({"detection_radius_m": 0.01, "detection_centre_depth_m": 0.0}, "detection_radius_m"),
        ({"bogus": 1}, "bogus"),
        ({"filter": {"min_particles": 10, "max_particles": 5}}, "min_particles"),
    ],
)
def test_config_errors_name_the_field(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        HfMclConfig(**kwargs)


def test_bad_tag_map_and_detections_are_rejected() -> None:
    with pytest.raises(ValueError, match="tag_map_xy"):
        HfMcl(HfMclConfig(), np.zeros((3, 3)), seed=0)
    mcl = HfMcl(HfMclConfig(), TAGS_100, seed=0)
    with pytest.raises(ValueError, match="out of range"):
        mcl.update_observation([(8, 0)])
    with pytest.raises(ValueError, match="out of range"):
        mcl.update_observation([(0, TAGS_100.shape[0])])


def test_no_detection_skips_the_update() -> None:
    mcl = HfMcl(HfMclConfig(), TAGS_100, seed=4)
    before = mcl.snapshot()
    mcl.update_observation([], t=1.5)
    after = mcl.snapshot()
    assert after["xy"] == before["xy"] and after["w"] == before["w"]
    assert after["rng"] == before["rng"]
    assert mcl.estimate().t == 1.5


def test_eq4_reinitialisation_puts_the_reader_over_the_tag() -> None:
    # Known start far from the detected tag: every particle's likelihood is below alpha.
    cfg = HfMclConfig(initial_pose=(0.3, 0.3, 0.0))
    mcl = HfMcl(cfg, TAGS_100, seed=5)
    tag = 250
    mcl.update_observation([(3, tag)])
    xy, theta, _ = mcl.particles()
    assert theta is not None
    poses = np.column_stack([xy, theta])
    reader = reader_positions_world(poses, LAYOUT.positions_xy[3:4])[:, 0, :]
    np.testing.assert_allclose(reader, np.broadcast_to(TAGS_100[tag], reader.shape), atol=1e-12)
    # Headings uniform over the circle.
    assert np.ptp(theta) > 5.5
    assert mcl.estimate().quality["reinit_fraction"] == 1.0


def test_without_reinit_particles_stay_put() -> None:
    cfg = HfMclConfig(initial_pose=(0.3, 0.3, 0.0), reinit=False)
    mcl = HfMcl(cfg, TAGS_100, seed=5)
    mcl.update_observation([(3, 250)])
    xy, _, _ = mcl.particles()
    assert np.all(np.hypot(xy[:, 0] - 0.3, xy[:, 1] - 0.3) < 0.1)


def test_estimate_uses_the_weights_before_resampling() -> None:
    # Two particles: one with reader 0 over the tag, one 45 mm off (outside sigma).
    cfg = HfMclConfig(likelihood="gaussian", reinit=True, reinit_alpha=0.5)
    base = HfMcl(cfg, TAGS_100, seed=9)
    tag = TAGS_100[120]
    xy = np.array([tag - LAYOUT.positions_xy[0], tag - LAYOUT.positions_xy[0] + [0.045, 0.0]])
    theta = np.zeros(2)
    mcl = _with_particles(base, xy, theta)
    mcl.update_observation([(0, 120)])
    w = np.exp(-0.5 * np.array([0.0, 0.045**2]) / 0.03**2)
    mean, _ = weighted_pose_stats(xy, theta, w / w.sum())
    e = mcl.estimate()
    assert math.isclose(e.x, mean[0], abs_tol=1e-12)
    assert math.isclose(e.y, mean[1], abs_tol=1e-12)


def test_negative_information_downweights_particles_that_should_have_read() -> None:
    cfg = HfMclConfig(negative_information=True, miss_probability=0.05)
    base = HfMcl(cfg, TAGS_100, seed=2)
    # Particle A: reader 0 right over tag 120 (all readers over tags: the 8 readers sit on
    # multiples of the 100 mm pitch). Particle B: shifted half a pitch diagonally, no tag
    # within 30 mm of any reader.
    a = TAGS_100[120] - LAYOUT.positions_xy[0]
    b = a + np.array([0.05, 0.05])
    mcl = _with_particles(base, np.array([a, b]), np.zeros(2))
    mcl.update_observation([])  # nothing read: evidence against A
    e = mcl.estimate()
    w_a = 0.05**8 / (0.05**8 + 1.0)
    assert math.isclose(e.x, w_a * a[0] + (1 - w_a) * b[0], rel_tol=1e-9)
    # The faithful filter ignores the silent period.
    plain = _with_particles(HfMcl(HfMclConfig(), TAGS_100, seed=2), np.array([a, b]), np.zeros(2))
    plain.update_observation([])
    assert math.isclose(plain.estimate().x, 0.5 * (a[0] + b[0]), rel_tol=1e-12)


def _sequence(cfg: HfMclConfig, seed: int, steps: int) -> tuple[HfMcl, np.ndarray, TagField]:
    field = TagField(TAGS_100)
    mcl = HfMcl(cfg, TAGS_100, seed=seed)
    return mcl, _route(steps), field


VARIANT_CONFIGS = {
    "faithful": HfMclConfig(),
    "all": HfMclConfig(
        negative_information=True,
        estimate_type="best_cluster",
        filter=ParticleFilterConfig(
            min_particles=100,
            max_particles=1500,
            pf_err=0.05,
            kld_bin_xy=0.02,
            kld_bin_theta=0.1,
            recovery_alpha_slow=0.001,
            recovery_alpha_fast=0.1,
        ),
    ),
}


@pytest.mark.parametrize("name", list(VARIANT_CONFIGS))
def test_snapshot_restore_continues_bit_exactly(name: str) -> None:
    cfg = VARIANT_CONFIGS[name]
    mcl, poses, field = _sequence(cfg, seed=21, steps=160)
    _drive(mcl, poses[:80], field, np.random.default_rng(1))
    snap = json.loads(json.dumps(mcl.snapshot()))
    twin = HfMcl.restore(snap)
    rest = poses[79:]
    _drive(mcl, rest, field, np.random.default_rng(2))
    _drive(twin, rest, field, np.random.default_rng(2))
    a, b = mcl.particles(), twin.particles()
    for u, v in zip(a, b, strict=True):
        np.testing.assert_array_equal(u, v)
    ea, eb = mcl.estimate(), twin.estimate()
    assert (ea.x, ea.y, ea.theta, ea.status) == (eb.x, eb.y, eb.theta, eb.status)
    np.testing.assert_array_equal(ea.cov, eb.cov)


def test_determinism_by_seed() -> None:
    runs = []
    for seed in (3, 3, 4):
        mcl, poses, field = _sequence(HfMclConfig(), seed=seed, steps=60)
        _drive(mcl, poses, field, np.random.default_rng(0))
        runs.append(mcl.particles()[0])
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_particles_downsampling_is_deterministic() -> None:
    mcl = HfMcl(HfMclConfig(), TAGS_100, seed=1)
    xy, theta, w = mcl.particles(max_n=50)
    assert xy.shape == (50, 2) and theta is not None and theta.shape == (50,)
    assert math.isclose(float(w.sum()), 1.0)
    np.testing.assert_array_equal(xy, mcl.particles(max_n=50)[0])


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_converges_from_an_unknown_start(seed: int) -> None:
    """8 readers, 100 tags/m², particles uniform over 9 m², 8 s of driving (0.8 m)."""
    mcl, poses, field = _sequence(HfMclConfig(), seed=seed, steps=160)
    assert mcl.status is Status.INITIALISING
    _drive(mcl, poses, field, np.random.default_rng(seed + 100))
    e = mcl.estimate()
    truth = poses[-1]
    assert math.hypot(e.x - truth[0], e.y - truth[1]) < 0.03
    assert abs(float(angle_diff(e.theta, truth[2]))) < 0.1
    assert mcl.status is Status.CONVERGED


def test_kidnapping_is_reported_as_lost_and_recovered() -> None:
    mcl, poses, field = _sequence(HfMclConfig(), seed=7, steps=160)
    _drive(mcl, poses, field, np.random.default_rng(5))
    assert mcl.status is Status.CONVERGED
    # Carry the robot 1 m away without odometry, then keep driving.
    elsewhere = _route(200, start=(2.1, 2.0, -2.0))
    seen: list[Status] = []
    rng = np.random.default_rng(6)
    for k in range(1, elsewhere.shape[0]):
        dx, dy, dth = _odometry(elsewhere[k - 1], elsewhere[k])
        mcl.update_motion(dx, dy, dth + rng.normal(0.0, 0.002))
        mcl.update_observation(field.detect(elsewhere[k], LAYOUT))
        seen.append(mcl.status)
    assert Status.LOST in seen
    e = mcl.estimate()
    assert math.hypot(e.x - elsewhere[-1, 0], e.y - elsewhere[-1, 1]) < 0.05
    assert seen[-1] is Status.CONVERGED


def test_kld_shrinks_the_particle_set_once_converged() -> None:
    cfg = VARIANT_CONFIGS["all"]
    mcl, poses, field = _sequence(cfg, seed=3, steps=160)
    _drive(mcl, poses, field, np.random.default_rng(3))
    n = mcl.particles()[0].shape[0]
    assert 100 <= n < 500


def test_a_tight_cloud_split_between_two_places_is_ambiguous_not_converged() -> None:
    """Two clusters 5.2 cm apart, both inside the one detection's disc (r_h = 3 cm), each
    1 mm wide: the whole cloud's spread passes the converged thresholds, its weight does
    not sit in one place."""
    cfg = HfMclConfig(reader_positions_m=((0.0, 0.0),), converged_min_tags=1)
    tags = np.array([[1.0, 1.0], [2.0, 2.0]])
    rng = np.random.default_rng(0)
    n = cfg.filter.max_particles
    xy = np.vstack(
        [rng.normal((0.974, 1.0), 0.001, (n // 2, 2)), rng.normal((1.026, 1.0), 0.001, (n // 2, 2))]
    )
    mcl = _with_particles(HfMcl(cfg, tags, seed=3), xy, rng.normal(0.0, 0.01, n))
    mcl.update_observation([(0, 0)])
    e = mcl.estimate()
    _, cov = weighted_pose_stats(xy, None, np.ones(n))
    assert math.sqrt(np.linalg.eigvalsh(cov[:2, :2])[-1]) < cfg.converged_xy_std_m
    assert e.quality["second_mode_weight"] > 0.4 and e.quality["mode_separation"] > 2.0
    assert mcl.status is Status.AMBIGUOUS
    # one of the two clusters alone is a fix
    one = _with_particles(HfMcl(cfg, tags, seed=3), xy[: n // 2], rng.normal(0.0, 0.01, n // 2))
    one.update_observation([(0, 0)])
    assert one.status is Status.CONVERGED


def test_a_fix_whose_cloud_spreads_is_no_longer_converged() -> None:
    """A converged filter whose particles are then 10 cm apart (as after a long stretch of
    odometry) and whose detection hardly narrows them (a wide likelihood): the spread says
    initialising, the fix is not lost (the read fits)."""
    mcl, poses, field = _sequence(HfMclConfig(), seed=2, steps=160)
    _drive(mcl, poses, field, np.random.default_rng(3))
    assert mcl.status is Status.CONVERGED
    e = mcl.estimate()
    rng = np.random.default_rng(4)
    n = mcl.config.filter.max_particles
    wide = _with_particles(mcl, rng.normal((e.x, e.y), 0.1, (n, 2)), rng.normal(e.theta, 0.02, n))
    snap = wide.snapshot()
    snap["config"]["likelihood_sigma_m"] = 1.0
    wide = HfMcl.restore(snap)
    near = int(np.argmin(np.hypot(TAGS_100[:, 0] - e.x, TAGS_100[:, 1] - e.y)))
    wide.update_observation([(0, near)])
    assert math.sqrt(np.linalg.eigvalsh(wide.estimate().cov[:2, :2])[-1]) > 0.05
    assert wide.status is Status.INITIALISING


def test_published_covariance_adds_the_detection_disc() -> None:
    """``cov_of="estimate"`` (default) = the particles' covariance + r_h^2/4 per axis and
    2 (r_h/2)^2 / b^2 on heading (b = 0.4 m across the 8-reader cross); same estimate."""
    runs = {}
    for cov_of in ("estimate", "particles"):
        mcl, poses, field = _sequence(HfMclConfig(cov_of=cov_of), seed=5, steps=60)
        _drive(mcl, poses, field, np.random.default_rng(6))
        runs[cov_of] = mcl.estimate()
    a, b = runs["estimate"], runs["particles"]
    assert (a.x, a.y, a.theta, a.status) == (b.x, b.y, b.theta, b.status)
    r_h = HfMclConfig().horizontal_radius_m
    disc = np.diag([r_h**2 / 4, r_h**2 / 4, 2 * (r_h / 2) ** 2 / 0.4**2])
    np.testing.assert_allclose(a.cov - b.cov, disc, rtol=1e-9, atol=1e-15)


def test_converged_poses_lie_in_their_2sigma_ellipse_on_a_seeded_sim_run() -> None:
    """Mi & Takahashi's real-environment setting (8 readers, 100 tags/m², tags installed
    with 5 mm error), one edge of the loop: at least 90 % of the converged poses have
    their true error inside the published 95 % ellipse."""
    from rfidloc.reproduce.mi import Case, make_route, simulate

    trace = simulate(Case("Table 6", 8, 100, "combination", real=True), make_route(2, None), 11)
    score = trace.score
    assert score.n_converged > 100
    assert score.converged_in_2sigma >= 0.9
    assert score.converged_heading_in_2sigma >= 0.9


def test_detections_as_an_array_update_as_the_pairs_do() -> None:
    """A period's detections handed as the (D, 2) index array (the feeder's form) move the
    filter bit for bit as the same pairs in a list."""
    runs = []
    for as_array in (False, True):
        mcl, poses, field = _sequence(HfMclConfig(), seed=5, steps=40)
        rng = np.random.default_rng(0)
        for k in range(1, poses.shape[0]):
            dx, dy, dth = _odometry(poses[k - 1], poses[k])
            mcl.update_motion(dx, dy, dth)
            pairs = sorted(field.detect(poses[k], LAYOUT))
            dets: Any = np.array(pairs, dtype=np.intp).reshape(-1, 2) if as_array else pairs
            mcl.update_observation(dets, t=0.05 * k)
            rng.random()
        e = mcl.estimate()
        runs.append((mcl.particles(), e.x, e.y, e.theta, e.status, e.cov.tolist(), e.quality))
    (pa, *ea), (pb, *eb) = runs
    for u, v in zip(pa, pb, strict=True):
        np.testing.assert_array_equal(u, v)
    assert ea == eb
