"""The Deyle UHF tag particle filter: likelihood, weights, persistence, convergence."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from rfidloc.core import rf
from rfidloc.core.antenna import PatchPattern
from rfidloc.core.estimators.uhf_tag_pf import (
    AntennaMount,
    UhfTagFilter,
    UhfTagFilterConfig,
)
from rfidloc.core.particles import ParticleFilterConfig
from rfidloc.core.types import Status, encode_array
from rfidloc.estimation.uhf_tag_pf import PLUGIN as UHF_TAG_PF

LEVELS = np.asarray(rf.POWER_LEVELS_DBM)
ANT = np.repeat(np.arange(6), LEVELS.size)
TX = np.tile(LEVELS, 6)


def small_config(**kw: object) -> UhfTagFilterConfig:
    return UhfTagFilterConfig(
        particles=ParticleFilterConfig(min_particles=300, max_particles=300), **kw
    )


def sweep_at(f: UhfTagFilter, tag_xy: np.ndarray) -> np.ndarray:
    """Reads the filter's own model predicts for a tag at tag_xy."""
    return f.required_tx_dbm(tag_xy[None])[0][ANT] <= TX


def test_hand_worked_likelihood_single_antenna() -> None:
    # one isotropic 0 dBi antenna, LOS: required power at d is
    # P_th - CL - G_tag - PL_dB(d) = -13 + 2.5 - 1 + 31.67 + 20 log10(d) = 20.17 + 20 log10 d
    iso = PatchPattern(boresight_gain_dbi=0.0, hpbw_h_deg=360, hpbw_v_deg=180, front_back_db=0)
    cfg = UhfTagFilterConfig(
        particles=ParticleFilterConfig(min_particles=3, max_particles=3),
        propagation="los",
        antennas=(AntennaMount(azimuth_rad=0.0, height_m=1.0, pattern=iso),),
        tag_height_m=1.0,
    )
    f = UhfTagFilter(cfg, seed=0)
    xy = np.array([[1.0, 0.0], [0.0, 2.0], [-4.0, 0.0]])  # need 20.2, 26.2, 32.2 dBm
    req = f.required_tx_dbm(xy)[:, 0]
    assert np.allclose(req, 20.17 + 20 * np.log10([1, 2, 4]), atol=0.01)
    # attempts at 17.5, 23.75 and 30 dBm; only the 23.75 and 30 ones read
    ant, tx, read = [0, 0, 0], [17.5, 23.75, 30.0], [False, True, True]
    wrong = f.sweep_disagreements(xy, ant, tx, read)
    # particle 1: powered at 23.75 and 30 -> agrees everywhere; particle 2: powered at 30 only
    # -> wrong at 23.75; particle 3: never powered -> wrong at 23.75 and 30
    assert list(wrong) == [0, 1, 2]
    ll = f.sweep_log_likelihood(xy, ant, tx, read)
    assert np.allclose(np.exp(ll), [1.0, 0.6, 0.36])


def test_weights_normalised_after_observation_without_resampling() -> None:
    cfg = UhfTagFilterConfig(
        particles=ParticleFilterConfig(min_particles=200, max_particles=200, resample_interval=3)
    )
    f = UhfTagFilter(cfg, seed=3)
    f.update_observation(ANT, TX, sweep_at(f, np.array([2.0, 1.0])))
    xy, theta, w = f.particles()
    assert theta is None and xy.shape == (200, 2)
    assert math.isclose(float(w.sum()), 1.0, rel_tol=1e-12)
    assert np.unique(w).size > 1  # not resampled yet: weights carry the likelihood
    # the weights are eq. 2's products, normalised
    ll = f.sweep_log_likelihood(xy, ANT, TX, sweep_at(f, np.array([2.0, 1.0])))
    assert np.allclose(w, np.exp(ll) / np.exp(ll).sum())
    sub = f.particles(max_n=50)
    assert sub[0].shape == (50, 2) and math.isclose(float(sub[2].sum()), 1.0)


def drive(f: UhfTagFilter, tag_world: np.ndarray, steps: int, rng: np.random.Generator) -> None:
    """Robot drives along +x from the origin; the filter sees noisy odometry and reads
    from its own model with 1.5 dB shadowing."""
    pose_x = 0.0
    for k in range(steps):
        if k:
            pose_x += 0.2
            f.update_motion(0.2 + rng.normal(0, 0.01), rng.normal(0, 0.01), rng.normal(0, 0.01))
        rel = tag_world - np.array([pose_x, 0.0])
        req = f.required_tx_dbm(rel[None])[0][ANT]
        f.update_observation(ANT, TX, req + rng.normal(0, 1.5, req.size) <= TX, t=float(k))


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_converges_on_a_tag_the_robot_drives_past(seed: int) -> None:
    f = UhfTagFilter(UhfTagFilterConfig(), seed=seed)
    tag = np.array([4.0, 2.5])
    drive(f, tag, 36, np.random.default_rng(100 + seed))
    e = f.estimate()
    rel = tag - np.array([0.2 * 35, 0.0])
    assert abs(e.range_m - math.hypot(*rel)) < 1.5
    assert (
        abs(math.degrees(math.remainder(e.bearing_rad - math.atan2(rel[1], rel[0]), 2 * math.pi)))
        < 30
    )
    assert e.status == Status.CONVERGED
    assert e.theta is None and e.cov.shape == (3, 3) and e.t == 35.0
    assert np.all(e.cov[2] == 0) and np.all(e.cov[:, 2] == 0)
    assert math.isclose(e.range_m, math.hypot(e.x, e.y))
    cl = f.estimate(point_estimate="best_cluster")
    assert abs(cl.range_m - math.hypot(*rel)) < 1.5


def test_initialising_before_evidence() -> None:
    f = UhfTagFilter(UhfTagFilterConfig(), seed=0)
    assert f.status == Status.INITIALISING
    assert f.estimate().quality["spread_std_m"] > 5.0


def test_kld_variant_shrinks_the_particle_set() -> None:
    f = UhfTagFilter(UHF_TAG_PF.config({}, "kld"), seed=5)
    assert f.config.particles.adaptive
    drive(f, np.array([3.0, -2.0]), 30, np.random.default_rng(9))
    assert f.config.particles.min_particles <= f.n_particles < 300


def test_lost_when_no_particle_explains_the_reads() -> None:
    f = UhfTagFilter(small_config(), seed=0)
    tag = np.array([2.0, 0.0])
    for _ in range(5):
        f.update_observation(ANT, TX, sweep_at(f, tag))
    assert f.status != Status.LOST
    # contradictory evidence: every antenna reads at every power level, also the back ones
    for _ in range(3):
        f.update_observation(ANT, TX, np.ones(ANT.size, dtype=bool))
    assert f.status == Status.LOST


def run_steps(f: UhfTagFilter, seed: int, steps: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        f.update_motion(*rng.normal([0.2, 0.0, 0.0], [0.02, 0.02, 0.05]))
        f.update_observation(ANT, TX, rng.random(ANT.size) < 0.3, t=float(rng.random()))


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(0, 6), st.booleans())
def test_snapshot_restore_continues_bit_exactly(seed: int, before: int, kld: bool) -> None:
    cfg = UHF_TAG_PF.with_variant(small_config(), "kld") if kld else small_config(propagation="los")
    a = UhfTagFilter(cfg, seed=seed)
    run_steps(a, seed, before)
    snap = json.loads(json.dumps(a.snapshot()))  # must survive strict JSON
    b = UhfTagFilter.restore(snap)
    run_steps(a, seed + 1, 4)
    run_steps(b, seed + 1, 4)
    xa, _, wa = a.particles()
    xb, _, wb = b.particles()
    assert np.array_equal(xa, xb) and np.array_equal(wa, wb)
    assert a.estimate().x == b.estimate().x and a.status == b.status


def test_deterministic_by_seed() -> None:
    runs = []
    for seed in (7, 7, 8):
        f = UhfTagFilter(small_config(), seed=seed)
        run_steps(f, 0, 5)
        runs.append(f.particles()[0])
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_motion_moves_particles_by_the_inverse_motion() -> None:
    cfg = small_config(
        motion_trans_std_frac=0.0,
        motion_trans_std_abs_m=0.0,
        motion_rot_std_frac=0.0,
        motion_rot_std_abs_rad=0.0,
    )
    f = UhfTagFilter(cfg, seed=0)
    before = f.particles()[0]
    f.update_motion(1.0, 0.0, math.pi / 2)
    after = f.particles()[0]
    # tag at (x, y) seen from a robot that moved 1 m forward and turned left by 90 deg
    assert np.allclose(after[:, 0], before[:, 1])
    assert np.allclose(after[:, 1], -(before[:, 0] - 1.0))


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValidationError, match="p_miss"):
        UhfTagFilterConfig(p_miss=0.0)
    with pytest.raises(ValidationError, match="propagation"):
        UhfTagFilterConfig(propagation="coherent")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="tag_height_m"):
        UhfTagFilterConfig(tag_height_m=3.0)
    with pytest.raises(ValidationError, match="antennas"):
        UhfTagFilterConfig(antennas=())
    with pytest.raises(ValidationError, match="max_particles"):
        UhfTagFilterConfig(particles={"min_particles": 10, "max_particles": 5})
    with pytest.raises(ValidationError, match="init_sise_m"):
        UhfTagFilterConfig(init_sise_m=3.0)  # type: ignore[call-arg]


def test_bad_sweep_input_rejected() -> None:
    f = UhfTagFilter(small_config(), seed=0)
    with pytest.raises(ValueError, match="differ in length"):
        f.update_observation([0, 1], [30.0], [True, False])
    with pytest.raises(ValueError, match="antenna indices"):
        f.update_observation([6], [30.0], [True])


def test_grouped_antenna_paths_match_one_antenna_at_a_time() -> None:
    mounts = (
        AntennaMount(azimuth_rad=0.0, height_m=1.0),
        AntennaMount(azimuth_rad=math.pi / 3, height_m=1.0),
        AntennaMount(azimuth_rad=math.pi, height_m=0.5, x_m=-0.2),
        AntennaMount(azimuth_rad=-math.pi / 2, height_m=1.0, pattern=PatchPattern(hpbw_h_deg=90)),
    )
    cfg = small_config(antennas=mounts, tag_height_m=0.7, reflection_loss_db=1.5)
    f = UhfTagFilter(cfg, seed=0)
    xy = np.random.default_rng(2).uniform(-6, 6, size=(40, 2))
    got = f.required_tx_dbm(xy)
    for i, m in enumerate(mounts):
        paths = rf.image_paths(
            xy[:, 0] - m.x_m,
            xy[:, 1] - m.y_m,
            antenna_height_m=m.height_m,
            tag_height_m=0.7,
            ceiling_height_m=cfg.ceiling_height_m,
            boresight_azimuth_rad=m.azimuth_rad,
        )
        g = rf.channel_gain_db(paths, m.pattern, reflection_loss_db=1.5)
        assert np.allclose(got[:, i], -13.0 + 2.5 - 1.0 - g)
    assert np.array_equal(f.required_tx_dbm(xy, [3, 0]), got[:, [3, 0]])


def test_a_moved_tag_is_lost_by_the_likelihood_of_its_reads() -> None:
    """Converged on a tag behind the robot, which is then carried ahead of it: no particle
    disagrees with a quarter of the attempts (the bad-sweep rule stays quiet), but even the
    best particle explains the sweeps less than half as well as it did since converging,
    and the filter says lost (and keeps saying it)."""
    f = UhfTagFilter(UhfTagFilterConfig(), seed=1)
    rng = np.random.default_rng(101)
    drive(f, np.array([4.0, 2.5]), 36, rng)
    assert f.status is Status.CONVERGED
    moved = np.array([3.0, 0.5])  # robot frame; it was about 3 m behind, 2.5 m left
    seen = []
    for k in range(25):
        req = f.required_tx_dbm(moved[None])[0][ANT]
        f.update_observation(ANT, TX, req + rng.normal(0, 1.5, req.size) <= TX, t=float(k))
        q = f.estimate().quality
        seen.append((f.status, q["likelihood_ratio"], q["best_disagreement"]))
    assert all(d <= f.config.lost_disagreement_fraction for _, _, d in seen)
    first = next(i for i, (s, _, _) in enumerate(seen) if s is Status.LOST)
    assert seen[first][1] < f.config.lost_likelihood_ratio <= seen[first - 1][1]
    assert all(s is Status.LOST for s, _, _ in seen[first:])  # kept until it converges again


def test_two_mirror_image_clouds_are_ambiguous() -> None:
    """One forward antenna cannot tell left from right: a belief split between a tag's
    position and its mirror image across the boresight stays split under its reads, each
    half tight, and the status says ambiguous."""
    cfg = UhfTagFilterConfig(
        particles=ParticleFilterConfig(min_particles=400, max_particles=400),
        antennas=(AntennaMount(azimuth_rad=0.0),),
    )
    f = UhfTagFilter(cfg, seed=2)
    rng = np.random.default_rng(3)
    xy = np.vstack(
        [rng.normal((3.0, 1.5), 0.15, (200, 2)), rng.normal((3.0, -1.5), 0.15, (200, 2))]
    )
    snap = f.snapshot()
    snap["xy"] = encode_array(xy)
    snap["log_w"] = encode_array(np.zeros(400))
    f = UhfTagFilter.restore(snap)
    ant, tx = np.zeros(LEVELS.size, dtype=np.intp), LEVELS
    f.update_observation(ant, tx, f.required_tx_dbm(np.array([[3.0, 1.5]]))[0][ant] <= tx)
    e = f.estimate()
    assert e.quality["second_mode_weight"] > 0.3 and e.quality["mode_separation"] > 2.0
    assert f.status is Status.AMBIGUOUS
    assert abs(e.y) < 0.5  # the mean sits between the two, where the tag is not


def test_published_covariance_adds_the_models_own_error() -> None:
    """``cov_of="estimate"`` (default): the particles' covariance plus Table I's model error,
    model_range_error_frac * r along the range and model_bearing_error_rad * r across it."""
    runs = {}
    for cov_of in ("estimate", "particles"):
        f = UhfTagFilter(UhfTagFilterConfig(cov_of=cov_of), seed=4)
        drive(f, np.array([4.0, 2.5]), 20, np.random.default_rng(5))
        runs[cov_of] = f.estimate()
    a, b = runs["estimate"], runs["particles"]
    assert (a.x, a.y, a.status) == (b.x, b.y, b.status)
    u = np.array([a.x, a.y]) / a.range_m
    v = np.array([-u[1], u[0]])
    extra = (a.cov - b.cov)[:2, :2]
    cfg = UhfTagFilterConfig()
    assert u @ extra @ u == pytest.approx((cfg.model_range_error_frac * a.range_m) ** 2)
    assert v @ extra @ v == pytest.approx((cfg.model_bearing_error_rad * a.range_m) ** 2)
    assert u @ extra @ v == pytest.approx(0.0, abs=1e-12)


def test_converged_poses_lie_in_their_2sigma_ellipse_on_a_seeded_sim_run() -> None:
    """The Deyle reproduction's world (threshold spread, fading, pattern errors, 2 dB
    reflection loss), every fourth (route, tag) pair once: at least 90 % of the faithful
    filter's converged poses have the true tag inside the published 95 % ellipse."""
    from rfidloc.reproduce import deyle
    from rfidloc.scoring import StatusScore
    from rfidloc.sim.motion import noisy_odometry, relative_motion, to_robot_frame

    sc = deyle.Scenario()
    hw_rng = np.random.default_rng([21, 0, 0])
    hardware = deyle.true_antennas(hw_rng, sc)
    offsets = hw_rng.normal(0.0, sc.threshold_spread_db, len(sc.tags))
    score = StatusScore()
    for j, (route, ti) in enumerate(deyle.trial_pairs(sc)[::4]):
        poses = deyle.route_poses(sc.routes[route], sc.step_m, sc.n_steps)
        tag = sc.tags[ti]
        rng = np.random.default_rng([21, 1, j])
        cfg = UhfTagFilterConfig(tag_height_m=tag[2], ceiling_height_m=sc.ceiling_m)
        f = None
        for k in range(poses.shape[0]):
            if k and f is not None:
                step = relative_motion(poses[k - 1], poses[k])
                f.update_motion(*noisy_odometry(rng, step, 1.0, trans_std_frac=0.05))
            rel = to_robot_frame(poses[k], np.asarray(tag[:2]))
            sweep = deyle.simulate_sweep(rng, sc, hardware, rel, tag[2], float(offsets[ti]))
            if f is None and np.any(sweep[2]):
                f = UhfTagFilter(cfg, seed=j)
            if f is not None:
                f.update_observation(*sweep)
                e = f.estimate()
                score.add(str(e.status), np.array([e.x, e.y]) - rel, e.cov)
    assert score.n_converged > 50
    assert score.converged_in_2sigma >= 0.9


def test_compiled_estimate_keeps_the_accuracy_on_seeded_drives() -> None:
    """The compiled filter (one-call estimate) against the NumPy reference on the Deyle
    reproduction's world, every fourth (route, tag) pair: the same particles (the compiled
    update's counts are the NumPy ones), so every published estimate agrees to 1e-12 of its
    scale and the mean error and status sequence are the same."""
    from rfidloc.reproduce import deyle
    from rfidloc.sim.motion import noisy_odometry, relative_motion, to_robot_frame

    sc = deyle.Scenario()
    hw_rng = np.random.default_rng([21, 0, 0])
    hardware = deyle.true_antennas(hw_rng, sc)
    offsets = hw_rng.normal(0.0, sc.threshold_spread_db, len(sc.tags))
    errors: dict[str, list[float]] = {"numba": [], "numpy": []}
    statuses: dict[str, list[str]] = {"numba": [], "numpy": []}
    for j, (route, ti) in enumerate(deyle.trial_pairs(sc)[::4]):
        poses = deyle.route_poses(sc.routes[route], sc.step_m, sc.n_steps)
        tag = sc.tags[ti]
        rng = np.random.default_rng([21, 1, j])
        cfg = UhfTagFilterConfig(tag_height_m=tag[2], ceiling_height_m=sc.ceiling_m)
        filters: dict[str, UhfTagFilter] = {}
        for k in range(poses.shape[0]):
            if k and filters:
                step = noisy_odometry(rng, relative_motion(poses[k - 1], poses[k]), 1.0)
                for f in filters.values():
                    f.update_motion(*step)
            rel = to_robot_frame(poses[k], np.asarray(tag[:2]))
            sweep = deyle.simulate_sweep(rng, sc, hardware, rel, tag[2], float(offsets[ti]))
            if not filters and np.any(sweep[2]):
                filters = {
                    kern: UhfTagFilter(cfg.model_copy(update={"kernel": kern}), seed=j)
                    for kern in ("numba", "numpy")
                }
            ests = {}
            for kern, f in filters.items():
                f.update_observation(*sweep)
                ests[kern] = e = f.estimate()
                errors[kern].append(math.hypot(e.x - rel[0], e.y - rel[1]))
                statuses[kern].append(str(e.status))
            if ests:
                a, b = ests["numpy"], ests["numba"]
                scale = math.hypot(a.x, a.y) + a.quality["spread_std_m"]
                assert math.hypot(a.x - b.x, a.y - b.y) <= 1e-12 * scale
                np.testing.assert_allclose(
                    b.cov, a.cov, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(a.cov)))
                )
    assert len(errors["numba"]) > 100 and statuses["numba"] == statuses["numpy"]
    assert np.mean(errors["numba"]) == pytest.approx(np.mean(errors["numpy"]), rel=1e-12)


@pytest.mark.parametrize("shape", ["square", "disc", "polar"])
def test_initial_particles_cover_the_prior_region(shape: str) -> None:
    """square: uniform over the side; disc: uniform in area (median range R / sqrt 2);
    polar: uniform in range (median R / 2), bearings uniform all round."""
    f = UhfTagFilter(
        small_config(init_shape=shape, init_size_m=20.0).model_copy(
            update={"particles": ParticleFilterConfig(min_particles=4000, max_particles=4000)}
        ),
        seed=3,
    )
    xy, _, w = f.particles()
    r = np.hypot(xy[:, 0], xy[:, 1])
    if shape == "square":
        assert np.abs(xy).max() <= 10.0 and r.max() > 10.5  # corners beyond the half side
    else:
        assert r.max() <= 10.0
        expect = 10.0 / math.sqrt(2.0) if shape == "disc" else 5.0
        assert abs(np.median(r) - expect) < 0.3
    quadrants = np.histogram(np.arctan2(xy[:, 1], xy[:, 0]), bins=4, range=(-np.pi, np.pi))[0]
    assert quadrants.min() > 900 and np.allclose(w, 1.0 / 4000)
