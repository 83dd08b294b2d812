"""Saab & Msheik's power-map matcher: eq. 14, exact fast search, validity, state, accuracy."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from rfidloc.core.estimators.map_match import (
    MapMatchConfig,
    MapMatcher,
    PowerMap,
    PowerMapCache,
    refine_cell,
    squared_match_error,
    tag_powers,
)
from rfidloc.core.pathloss import PathLossModel, QuadraticLoss, simulate_rss
from rfidloc.core.types import Status
from rfidloc.estimation.map_match import PLUGIN as MAP_MATCH

TRIANGLE = ((0.0, 0.0), (0.8, 0.0), (0.0, 0.8))
SQUARE = ((0.0, 0.0), (0.8, 0.0), (0.8, 0.8), (0.0, 0.8))
MODEL = PathLossModel(p_r_d0_dbm=-40.0, q=2.0, angle_loss=QuadraticLoss(coeff_db_per_deg2=5e-3))


def small_config(variant: str = "faithful", **kw: object) -> MapMatchConfig:
    """A small matcher config; ``variant`` names one of the estimation layer's overlays."""
    base: dict[str, object] = {
        "tags_xy": TRIANGLE,
        "path_loss": MODEL,
        "q_levels": 30,
        "sigma_db": 1.0,
        "delta_p_db": 1.0,
    }
    base.update(MAP_MATCH.variants[variant])
    base.update(kw)
    return MapMatchConfig.model_validate(base)


@pytest.fixture(scope="module")
def cache() -> PowerMapCache:
    return PowerMapCache(max_entries=8)


def reading_for(m: MapMatcher, pose: np.ndarray, rng: np.random.Generator, sigma: float = 1.0):
    d, phi = m.polar_of_tags(pose)
    return simulate_rss(m.config.path_loss, d, phi, sigma_db=sigma, delta_p_db=1.0, rng=rng)


def test_match_error_by_hand_on_tiny_table() -> None:
    """A 2 x 2 x 4 table: E(k) of eq. 14 computed by hand, argmin is the scan's answer."""
    cfg = small_config(q_d=1, q_phi=1, q_theta=4, d_min_m=1.0, d_max_m=2.0)
    pm = PowerMap(cfg.geometry())
    assert pm.n_cells == 16
    # cell k = ((i_d * 2) + i_phi) * 4 + i_theta; take i_d = 1 (d = 2), i_phi = 0, i_theta = 1
    k = (1 * 2 + 0) * 4 + 1
    d, phi, theta = (float(v) for v in pm.cell_params(k))
    assert (d, phi, theta) == pytest.approx((2.0, math.radians(-50.0), math.pi / 2))
    pivot = np.array([d * math.cos(phi), d * math.sin(phi)])
    hand = []
    for rx, ry in TRIANGLE:  # rotation by 90°: (rx, ry) -> (-ry, rx)
        x, y = pivot + np.array([-ry, rx])
        dist, ang = math.hypot(x, y), math.atan2(y, x)
        hand.append(-40.0 - 20.0 * math.log10(dist) - 5e-3 * math.degrees(ang) ** 2)
    np.testing.assert_allclose(pm.powers[:, k], hand, atol=1e-9)
    reading = np.array(hand) + np.array([0.3, -0.4, 0.0])
    e_all = np.sqrt([sum((pm.powers[j, c] - reading[j]) ** 2 for j in range(3)) for c in range(16)])
    assert e_all[k] == pytest.approx(0.5)
    best, e = pm.match_scan(reading)
    assert best == int(np.argmin(e_all))
    assert e == pytest.approx(e_all.min())


def test_kdtree_equals_scan_on_10000_noisy_queries(cache: PowerMapCache) -> None:
    """Same cell and bit-identical E on 10,000 random noisy (and quantised) readings."""
    cfg = small_config(tags_xy=SQUARE)
    pm = cache.get(cfg.geometry())
    rng = np.random.default_rng(11)
    cells = rng.integers(0, pm.n_cells, 10_000)
    noise = rng.normal(0.0, 1.5, (10_000, 4))
    readings = pm.powers[:, cells].T + noise
    readings[::2] = np.round(readings[::2])  # reader quantisation, dP = 1
    readings[:50] = pm.powers[:, cells[:50]].T  # exact table entries (E = 0)
    k_kd, e_kd = pm.match_batch(readings, "kdtree")
    k_sc, e_sc = pm.match_batch(readings, "scan")
    np.testing.assert_array_equal(k_kd, k_sc)
    np.testing.assert_array_equal(e_kd, e_sc)
    single = [pm.match_kdtree(r) for r in readings[:200]]
    assert [s[0] for s in single] == list(k_sc[:200])


def test_kdtree_tie_handling_picks_lowest_cell() -> None:
    """Duplicated table columns: both searches return the lowest index of the tie."""
    cfg = small_config(q_levels=12)
    pm = PowerMap(cfg.geometry())
    rng = np.random.default_rng(5)
    for lo, hi in ((3, 700), (10, 11), (40, 1500)):
        pm.powers[:, hi] = pm.powers[:, lo]
    pm.powers[:, 900:920] = pm.powers[:, 800:801]  # 21 identical cells: more than k = 8
    pm.powers[:, 1200] = pm.powers[:, 1100] + 1e-13  # distinct, but within the tie band
    pm._tree = pm._distinct = None
    queries = [pm.powers[:, c] for c in (700, 3, 11, 1500, 915, 800, 1100, 1200)]
    queries += [pm.powers[:, 1100] + rng.normal(0, 0.2, 3) for _ in range(50)]
    queries += [pm.powers[:, 800] + rng.normal(0, 0.2, 3) for _ in range(200)]
    queries += [pm.powers[:, 700] + rng.normal(0, 0.2, 3) for _ in range(200)]
    r = np.array(queries)
    k_kd, e_kd = pm.match_batch(r, "kdtree")
    k_sc, e_sc = pm.match_batch(r, "scan")
    np.testing.assert_array_equal(k_kd, k_sc)
    np.testing.assert_array_equal(e_kd, e_sc)
    assert list(k_kd[:6]) == [3, 3, 10, 40, 800, 800]
    assert len(pm.distinct_tree[1]) < pm.n_cells  # the search went by distinct vectors
    vectors, first = np.unique(pm.powers.T, axis=0, return_index=True)
    tree, smallest = pm.distinct_tree
    np.testing.assert_array_equal(smallest, first)  # each distinct vector's smallest cell
    np.testing.assert_array_equal(tree.data, vectors)


def test_a_map_of_distinct_vectors_searches_the_cells_tree() -> None:
    """With no two cells alike, the distinct vectors' search is the cells' tree itself (no
    second tree), every cell its own vector, and the batched search still equals the scan."""
    pm = PowerMap(small_config(q_levels=12).geometry())
    assert len(np.unique(pm.powers.T, axis=0)) == pm.n_cells
    tree, smallest = pm.distinct_tree
    assert tree is pm.tree
    np.testing.assert_array_equal(smallest, np.arange(pm.n_cells))
    rng = np.random.default_rng(8)
    r = pm.powers[:, rng.integers(0, pm.n_cells, 300)].T + rng.normal(0.0, 0.5, (300, 3))
    k_kd, e_kd = pm.match_batch(r, "kdtree")
    k_sc, e_sc = pm.match_batch(r, "scan")
    np.testing.assert_array_equal(k_kd, k_sc)
    np.testing.assert_array_equal(e_kd, e_sc)


def test_squared_error_is_eq14_squared() -> None:
    p = np.array([[1.0, 2.0], [3.0, 5.0], [0.0, -1.0]])
    np.testing.assert_allclose(squared_match_error(p, np.array([1.0, 1.0, 1.0])), [5.0, 21.0])


def test_cache_builds_once_and_is_bounded() -> None:
    c = PowerMapCache(max_entries=2)
    a = small_config(q_levels=8)
    MapMatcher(a, 0, c)
    MapMatcher(a.model_copy(update={"refine": True}), 1, c)
    assert c.builds == 1
    for q in (9, 10, 11):
        MapMatcher(small_config(q_levels=q), 0, c)
    assert len(c) == 2 and c.builds == 4
    MapMatcher(a, 0, c)
    assert c.builds == 5  # evicted, rebuilt


def test_noise_free_reading_recovers_pose(cache: PowerMapCache) -> None:
    cfg = small_config(antenna_xy=(1.0, -2.0), antenna_boresight_rad=0.7)
    m = MapMatcher(cfg, 0, cache)
    pm = m.power_map
    k = 12_345
    true = m.poses_of_cells(np.array([k]))[0]
    d, phi = m.polar_of_tags(true)
    m.update_observation(list(cfg.path_loss.mean_rss_dbm(d, phi)), t=3.5)
    est = m.estimate()
    assert (est.x, est.y, est.theta) == pytest.approx(tuple(true), abs=1e-9)
    assert m.last_valid and est.t == 3.5
    assert est.quality["match_error_db"] == pytest.approx(0.0, abs=1e-9)
    assert pm.match_scan(cfg.path_loss.mean_rss_dbm(d, phi))[0] == k
    cov = est.cov
    np.testing.assert_allclose(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


@pytest.mark.parametrize(
    ("boresight", "pivot"), [(0.0, TRIANGLE), (2.3, ((0.3, -0.2), *TRIANGLE[1:]))]
)
def test_validity_set_covariance_is_the_world_frame_covariance_of_its_cells(
    boresight: float, pivot: tuple[tuple[float, float], ...], cache: PowerMapCache
) -> None:
    """The covariance, evaluated in the antenna frame on cached origin frames and rotated,
    equals the covariance of the world poses of the coarse table's cells within C (as
    ``weighted_pose_stats`` computes it) plus the search table's quantisation variance."""
    from rfidloc.core.particles import weighted_pose_stats

    cfg = small_config(
        tags_xy=pivot,
        antenna_xy=(1.0, -2.0),
        antenna_boresight_rad=boresight,
        cov_q_levels=12,
        cov_of="set",
    )
    m = MapMatcher(cfg, 0, cache)
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(20):
        pose = m.poses_of_cells(np.array([int(rng.integers(m.power_map.n_cells))]))[0]
        m._cov_memo = None  # evaluate afresh for this reading
        m.update_observation(list(reading_for(m, pose, rng)), t=0.0)
        if not m.last_valid:
            continue
        cov = m.estimate().cov
        pm = m._cov_map
        cells = pm.cells_within(m._valid_reading, m._c)
        if cells.size < 32:
            pm = m.power_map
            cells = pm.cells_within(m._valid_reading, m._c)
        poses = m.poses_of_cells(cells, pm)
        _, ref = weighted_pose_stats(poses[:, :2], poses[:, 2], np.ones(cells.size))
        g = m.power_map.geometry
        dd, dphi, dth = g.steps()
        ref = ref + np.diag([(dd**2 + (g.d_max_m * dphi) ** 2) / 12.0] * 2 + [dth**2 / 12.0])
        np.testing.assert_allclose(cov, ref, rtol=1e-9, atol=1e-12)
        checked += 1
    assert checked >= 10


@pytest.mark.parametrize(("variant", "factor"), [("faithful", 2.0), ("posterior", 1.0)])
def test_estimate_covariance_is_twice_the_sets_for_one_cell_and_the_sets_for_its_mean(
    variant: str, factor: float, cache: PowerMapCache
) -> None:
    """``cov_of="estimate"`` (default): the error of one cell of the set has twice the set's
    covariance; the posterior mean's has the set's; both plus the model's own error. The
    same readings for both settings."""
    rng = np.random.default_rng(8)
    by: dict[str, MapMatcher] = {
        c: MapMatcher(small_config(variant=variant, cov_of=c), 0, cache)
        for c in ("estimate", "set")
    }
    pose = by["set"].poses_of_cells(np.array([20_000]))[0]
    compared = 0
    for _ in range(5):
        reading = list(reading_for(by["set"], pose, rng))
        for m in by.values():
            m.update_observation(reading, t=0.0)
        if by["set"].last_valid:
            est, ref = by["estimate"].estimate(), by["set"].estimate()
            cfg = by["estimate"].config
            model = np.diag([cfg.model_xy_error_m**2] * 2 + [cfg.model_theta_error_rad**2])
            np.testing.assert_allclose(est.cov - model, factor * ref.cov, rtol=1e-9, atol=1e-15)
            assert (est.x, est.y, est.theta) == (ref.x, ref.y, ref.theta)
            compared += 1
    assert compared >= 3


def test_validity_threshold_status_and_lost(cache: PowerMapCache) -> None:
    cfg = small_config(lost_after_invalid=3)
    m = MapMatcher(cfg, 0, cache)
    assert m.status is Status.INITIALISING
    m.update_observation([-200.0, -200.0, -200.0])  # nothing in the map is that weak
    est = m.estimate()
    assert est.status is Status.INITIALISING
    assert est.quality["last_valid"] == 0.0 and est.quality["n_invalid"] == 1.0
    assert est.quality["match_error_db"] > cfg.threshold_db
    pose = m.poses_of_cells(np.array([5000]))[0]
    d, phi = m.polar_of_tags(pose)
    good = list(cfg.path_loss.mean_rss_dbm(d, phi))
    m.update_observation(good)
    assert m.last_valid
    found = m.status
    assert found is not Status.LOST
    before = m.current_pose()
    for i in range(3):
        m.update_observation([-200.0, -200.0, -200.0])
        np.testing.assert_array_equal(m.current_pose(), before)  # invalid: pose unchanged
        assert m.status is (Status.LOST if i == 2 else found)
    m.update_observation({0: good[0], 1: good[1]})  # tag 2 not read: incomplete round
    assert m.estimate().quality["n_incomplete"] == 1.0
    m.update_observation(good)
    assert m.last_valid and m.status is found


def test_explicit_threshold_is_used(cache: PowerMapCache) -> None:
    cfg = small_config(match_threshold_db=0.5)
    m = MapMatcher(cfg, 0, cache)
    pose = m.poses_of_cells(np.array([777]))[0]
    d, phi = m.polar_of_tags(pose)
    clean = cfg.path_loss.mean_rss_dbm(d, phi)
    m.update_observation(list(clean + np.array([2.0, 0.0, 0.0])))
    _k, e = m.power_map.match_scan(clean + np.array([2.0, 0.0, 0.0]))
    assert m.last_valid == (e <= 0.5)
    m.update_observation(list(clean))
    assert m.last_valid


def test_epc_keys_and_averaging_window(cache: PowerMapCache) -> None:
    cfg = small_config(tag_epcs=("A", "B", "C"), averaging_window=2)
    m = MapMatcher(cfg, 0, cache)
    pose = m.poses_of_cells(np.array([4321]))[0]
    d, phi = m.polar_of_tags(pose)
    clean = cfg.path_loss.mean_rss_dbm(d, phi)
    m.update_observation({"A": clean[0] + 1, "B": clean[1] - 1, "C": clean[2] + 0.5})
    m.update_observation({"A": clean[0] - 1, "B": clean[1] + 1, "C": clean[2] - 0.5})
    np.testing.assert_allclose(m._last_reading, clean)  # the window's mean
    assert m.estimate().quality["match_error_db"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(KeyError):
        m.update_observation({"Z": -50.0})
    with pytest.raises(ValueError):
        m.update_observation([-50.0, -50.0])


def test_refine_never_worse_and_closer_off_grid(cache: PowerMapCache) -> None:
    cfg = small_config()
    pm = cache.get(cfg.geometry())
    rng = np.random.default_rng(3)
    improved = 0
    for _ in range(30):
        d, phi, th = rng.uniform(1.0, 3.0), rng.uniform(-0.6, 0.6), rng.uniform(-3, 3)
        reading = tag_powers(pm.geometry, np.array(d), np.array(phi), np.array(th))
        k, e_cell = pm.match_scan(reading)
        start = tuple(float(v) for v in pm.cell_params(k))
        (d2, _p2, _t2), e_ref = refine_cell(pm.geometry, reading, start)
        assert e_ref <= e_cell + 1e-12
        assert pm.geometry.d_min_m <= d2 <= pm.geometry.d_max_m
        improved += e_ref < 0.5 * e_cell
    assert improved >= 20


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValidationError, match="tags_xy"):
        MapMatchConfig(tags_xy=((0.0, 0.0), (1.0, 0.0)))
    with pytest.raises(ValidationError, match="d_min_m"):
        small_config(d_min_m=4.0, d_max_m=3.0)
    with pytest.raises(ValidationError, match="tag_epcs"):
        small_config(tag_epcs=("A", "B"))
    with pytest.raises(ValidationError, match="bogus"):
        small_config(bogus=1)
    with pytest.raises(ValidationError, match="point"):
        small_config(point="magic")
    with pytest.raises(ValidationError, match="refine: polishes the best cell"):
        small_config(refine=True, point="posterior")
    with pytest.raises(ValidationError, match="q_levels"):
        small_config(q_levels=1)
    with pytest.raises(ValidationError, match="tags_xy"):
        small_config(tags_xy=((0.0, 0.0), (0.0, 0.0), (1.0, 0.0)))
    # the coarser tables are bounded like the search table (2000 levels: 8e9 cells)
    for name in ("cov_q_levels", "posterior_q_levels"):
        with pytest.raises(ValidationError, match=f"{name}: 2000 gives 8,008,002,000 cells"):
            small_config(**{name: 2000})


def _run(m: MapMatcher, readings: np.ndarray, start: int = 0) -> list[tuple]:
    out = []
    for i, r in enumerate(readings):
        vals = [None if np.isnan(v) else float(v) for v in r]
        m.update_observation(vals, t=float(start + i))
        e = m.estimate()
        out.append((e.x, e.y, e.theta, e.cov.tobytes(), e.status, e.t, tuple(e.quality.items())))
    return out


@pytest.mark.parametrize(
    "variant", ["faithful", "refine+temporal", "posterior+temporal", "temporal"]
)
@given(split=st.integers(min_value=0, max_value=12))
@settings(max_examples=6, deadline=None)
def test_snapshot_restore_continues_bit_exactly(variant: str, split: int) -> None:
    c = PowerMapCache(max_entries=4)
    cfg = small_config(variant=variant, averaging_window=3, confine_search=variant == "temporal")
    m = MapMatcher(cfg, 7, c)
    rng = np.random.default_rng(21)
    pose = m.poses_of_cells(np.array([9000]))[0]
    readings = np.array([reading_for(m, pose, rng) for _ in range(12)])
    readings[4, 1] = np.nan  # a missed read
    readings[7] = -200.0  # an invalid round
    ref = _run(MapMatcher(cfg, 7, c), readings)
    _run(m, readings[:split])
    snap = json.loads(json.dumps(m.snapshot()))
    restored = MapMatcher.restore(snap, c)
    assert _run(restored, readings[split:], split) == ref[split:]


def test_determinism_same_seed_same_outputs(cache: PowerMapCache) -> None:
    cfg = small_config(variant="refine")
    rng = np.random.default_rng(8)
    a, b = MapMatcher(cfg, 3, cache), MapMatcher(cfg, 3, cache)
    pose = a.poses_of_cells(np.array([20_000]))[0]
    readings = np.array([reading_for(a, pose, rng) for _ in range(8)])
    assert _run(a, readings) == _run(b, readings)


def test_scan_and_kdtree_matchers_agree(cache: PowerMapCache) -> None:
    rng = np.random.default_rng(9)
    a = MapMatcher(small_config(search="scan"), 0, cache)
    b = MapMatcher(small_config(search="kdtree"), 0, cache)
    pose = a.poses_of_cells(np.array([15_000]))[0]
    readings = np.array([reading_for(a, pose, rng, sigma=1.5) for _ in range(40)])
    assert _run(a, readings) == _run(b, readings)


def test_statistical_convergence_random_objects(cache: PowerMapCache) -> None:
    """Objects at random in the lobe, sigma = 0.3 dB: faithful single-shot error is small.

    Random placements spread ~0.6 m about their mean; the matcher must do much better.
    """
    model = MODEL
    cfg = MapMatchConfig(tags_xy=SQUARE, path_loss=model, q_levels=40, sigma_db=0.3, delta_p_db=0.0)
    m = MapMatcher(cfg, 0, cache)
    rng = np.random.default_rng(5)
    errs = []
    for _ in range(200):
        pose = m.pose_of(rng.uniform(1.0, 2.5), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3))
        d, phi = m.polar_of_tags(pose)
        r = simulate_rss(model, d, phi, sigma_db=0.3, delta_p_db=0.0, rng=rng)
        k, _ = m.power_map.match_kdtree(r)
        est = m.poses_of_cells(np.array([k]))[0]
        errs.append(math.hypot(est[0] - pose[0], est[1] - pose[1]))
    assert np.mean(errs) < 0.3


def test_posterior_and_temporal_reduce_error_on_static_object(cache: PowerMapCache) -> None:
    """Same readings of a static object: the improved variants beat the faithful one."""
    rng = np.random.default_rng(12)
    variants = ("faithful", "temporal", "posterior+temporal")
    errs: dict[str, list[float]] = {v: [] for v in variants}
    base = small_config()
    probe = MapMatcher(base, 0, cache)
    for _ in range(25):
        pose = probe.pose_of(rng.uniform(1.2, 2.8), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3))
        readings = [reading_for(probe, pose, rng) for _ in range(10)]
        for v in variants:
            m = MapMatcher(MAP_MATCH.with_variant(base, v), 0, cache)
            for r in readings:
                m.update_observation(list(r))
            est = m.current_pose()
            errs[v].append(math.hypot(est[0] - pose[0], est[1] - pose[1]))
    assert np.mean(errs["temporal"]) < np.mean(errs["faithful"])
    assert np.mean(errs["posterior+temporal"]) < np.mean(errs["faithful"])


@pytest.mark.parametrize("variant", ["faithful", "refine+temporal", "posterior"])
def test_update_many_equals_one_search_each_bit_for_bit(variant: str) -> None:
    """Batched k-d search over several objects sharing a table (the service's fixed-antenna
    path) leaves each matcher exactly as sequential updates do, missing tags included."""
    c = PowerMapCache(max_entries=4)
    cfgs = [
        small_config(variant=variant, averaging_window=w, confine_search=conf)
        for w, conf in ((1, False), (2, False), (1, True), (3, False))
    ]
    one = [MapMatcher(cfg, 3, c) for cfg in cfgs]
    many = [MapMatcher(cfg, 3, c) for cfg in cfgs]
    rng = np.random.default_rng(5)
    poses = [one[0].poses_of_cells(np.array([k]))[0] for k in (900, 4000, 12000, 20000)]
    for step in range(15):
        rounds = []
        for m, pose in zip(one, poses, strict=True):
            r = [float(v) for v in reading_for(m, pose, rng)]
            if step % 5 == 2:
                r[1] = None  # type: ignore[call-overload]
            rounds.append(r)
        for m, r in zip(one, rounds, strict=True):
            m.update_observation(r, t=float(step))
        MapMatcher.update_many(many, rounds, [float(step)] * len(many))
        for a, b in zip(one, many, strict=True):
            ea, eb = a.estimate(), b.estimate()
            assert (ea.x, ea.y, ea.theta, ea.status) == (eb.x, eb.y, eb.theta, eb.status)
            assert ea.cov.tobytes() == eb.cov.tobytes()
            assert ea.quality == eb.quality
    assert any(m.estimate().quality["n_valid"] > 0 for m in many)


@pytest.mark.parametrize("stagger", [True, False])
def test_covariance_refreshes_of_different_seeds_are_spread_when_staggered(
    cache: PowerMapCache, stagger: bool
) -> None:
    """Objects of one reader start together; unstaggered, every matcher recomputes its
    covariance in the same round (the 1 s latency spike of the object shards)."""
    cfg = small_config(cov_refresh_valid=10, cov_refresh_stagger=stagger)
    probe = MapMatcher(cfg, 0, cache)
    true = probe.poses_of_cells(np.array([12_345]))[0]
    reading = list(cfg.path_loss.mean_rss_dbm(*probe.polar_of_tags(true)))
    refresh_rounds: dict[int, list[int]] = {}
    for seed in range(10):
        m = MapMatcher(cfg, seed, cache)
        memos: list[int] = []
        for k in range(25):
            m.update_observation(reading, t=float(k))
            m.estimate()
            assert m._cov_memo is not None
            if not memos or m._cov_memo[0] != memos[-1]:
                memos.append(m._cov_memo[0])
                refresh_rounds.setdefault(seed, []).append(k)
    later = {b - a for rounds in refresh_rounds.values() for a, b in itertools.pairwise(rounds[1:])}
    assert later == {10}  # after the first, every matcher refreshes every 10 valid rounds
    first_gap = {rounds[1] - rounds[0] for rounds in refresh_rounds.values()}
    assert first_gap <= set(range(1, 11))  # the first sooner, never later
    second = {rounds[1] for rounds in refresh_rounds.values()}
    assert len(second) == (10 if stagger else 1)


def test_a_second_distant_set_of_cells_within_c_is_ambiguous(cache: PowerMapCache) -> None:
    """A noise-free reading of this triangle is also matched within C by a set of cells
    about 1.3 m and half a turn away: the matcher cannot tell the two apart."""
    from rfidloc.core.angles import angle_diff

    cfg = small_config(antenna_xy=(1.0, -2.0), antenna_boresight_rad=0.7)
    m = MapMatcher(cfg, 0, cache)
    true = m.poses_of_cells(np.array([12_345]))[0]
    d, phi = m.polar_of_tags(true)
    m.update_observation(list(cfg.path_loss.mean_rss_dbm(d, phi)))
    e = m.estimate()
    assert e.status is Status.AMBIGUOUS
    assert e.quality["second_mode_share"] >= cfg.ambiguous_min_weight
    assert e.quality["mode_separation"] >= cfg.ambiguous_min_separation
    # the two parts: cells near the truth and cells far from it
    pm = m._cov_map
    poses = m.poses_of_cells(pm.cells_within(m._valid_reading, cfg.threshold_db), pm)
    far = np.hypot(poses[:, 0] - true[0], poses[:, 1] - true[1]) > 0.8
    turned = np.abs(np.asarray(angle_diff(poses[:, 2], true[2]))) > 2.0
    assert far.any() and (~far).any() and (far == turned).mean() > 0.9


LINE = ((0.0, 0.0), (0.4, 0.0), (0.8, 0.0))


def test_a_collinear_layout_leaves_the_heading_open(cache: PowerMapCache) -> None:
    """Three tags on a line: the mirror pose about the antenna's ray keeps every tag's
    distance; the status says ambiguous, the quality says why, and theta's variance holds
    half the squared heading difference to the mirror."""
    cfg = small_config(tags_xy=LINE)
    assert cfg.collinear and not small_config().collinear
    m = MapMatcher(cfg, 0, cache)
    pose = m.poses_of_cells(np.array([3007]))[0]
    d, phi = m.polar_of_tags(pose)
    m.update_observation(list(cfg.path_loss.mean_rss_dbm(d, phi)))
    e = m.estimate()
    published = m.current_pose()
    mirror = m.mirror_pose(published)
    assert mirror is not None
    np.testing.assert_allclose(m.polar_of_tags(mirror)[0], m.polar_of_tags(published)[0])
    dtheta = float(np.remainder(mirror[2] - published[2] + np.pi, 2 * np.pi) - np.pi)
    assert abs(dtheta) > 1.0
    assert e.quality["heading_ambiguous"] == 1.0
    assert e.quality["mirror_heading_rad"] == pytest.approx(mirror[2])
    assert e.quality["mirror_separation"] >= cfg.ambiguous_min_separation
    assert e.status is Status.AMBIGUOUS
    assert e.cov[2, 2] >= 0.5 * dtheta**2
    assert np.all(np.linalg.eigvalsh(e.cov) > 0)
    # a triangle's mirror image is no pose of the triangle: no such term
    tri = MapMatcher(small_config(), 0, cache)
    assert tri.mirror_pose(published) is None


def test_converged_matches_of_a_square_lie_in_their_2sigma_ellipse(cache: PowerMapCache) -> None:
    """Noisy single readings of a square anywhere on the map: many converge, and at least
    90 % of those have the true pose inside the published 95 % ellipse."""
    from rfidloc.scoring import StatusScore

    cfg = small_config(tags_xy=SQUARE)
    rng = np.random.default_rng(1)
    score = StatusScore()
    for _ in range(60):
        m = MapMatcher(cfg, 0, cache)
        pose = m.poses_of_cells(np.array([int(rng.integers(m.power_map.n_cells))]))[0]
        m.update_observation(list(reading_for(m, pose, rng)))
        if m.last_valid:
            e = m.estimate()
            dtheta = float(np.remainder(e.theta - pose[2] + np.pi, 2 * np.pi) - np.pi)
            score.add(str(e.status), (e.x - pose[0], e.y - pose[1]), e.cov, dtheta)
    assert score.n_converged >= 10
    assert score.converged_in_2sigma >= 0.9
    assert np.mean(score.error_converged) < np.mean(score.error_not_converged)
