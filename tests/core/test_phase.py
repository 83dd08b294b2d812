"""Phase: the simulated reader's round-trip phase, and the estimators' phase variants."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rfidloc.core import rf
from rfidloc.core.antenna import PatchPattern
from rfidloc.core.estimators.map_match import MapMatchConfig, MapMatcher, PowerMapCache
from rfidloc.core.estimators.uhf_tag_pf import AntennaMount, UhfTagFilter, UhfTagFilterConfig
from rfidloc.core.particles import ParticleFilterConfig
from rfidloc.core.pathloss import PathLossModel, PiecewiseLoss
from rfidloc.core.types import decode_array
from rfidloc.estimation.map_match import PLUGIN as MAP_MATCH
from rfidloc.estimation.uhf_tag_pf import PLUGIN as UHF_TAG_PF
from rfidloc.reproduce import deyle, saab
from rfidloc.sim import phase as sim_phase
from rfidloc.sim.rssi import Channel, world_tags
from rfidloc.sim.uhf import TrueAntenna

ISO = PatchPattern(boresight_gain_dbi=0.0, hpbw_h_deg=360, hpbw_v_deg=180, front_back_db=0)
LAM = sim_phase.wavelength_m(rf.FREQUENCY_HZ)


def _wrapped(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * np.asarray(a)))


def test_direct_path_round_trip_is_4_pi_d_over_lambda() -> None:
    dx, dy = np.array([1.0, 2.5, 4.0, 6.3]), np.array([0.0, 1.0, -2.0, 0.5])
    paths = rf.image_paths(
        dx, dy, antenna_height_m=1.0, tag_height_m=1.4, ceiling_height_m=3.0, model="los"
    )
    d = np.sqrt(dx**2 + dy**2 + 0.4**2)
    got = sim_phase.round_trip_phase(paths, ISO)
    assert np.all((got >= 0.0) & (got < 2 * np.pi))
    assert np.allclose(_wrapped(got - 4 * np.pi * d / LAM), 0.0, atol=1e-9)
    # multipath: the bounces move the phase away from the direct one, by less than pi
    mp = rf.image_paths(dx, dy, antenna_height_m=1.0, tag_height_m=1.4, ceiling_height_m=3.0)
    err = _wrapped(sim_phase.round_trip_phase(mp, ISO, reflection_loss_db=2.0) - got)
    assert np.all(np.abs(err) > 1e-6) and np.all(np.abs(err) < np.pi)


def test_offsets_and_noise_are_seeded_and_wrapped() -> None:
    a = sim_phase.offsets_rad(np.random.default_rng(3), 6)
    b = sim_phase.offsets_rad(np.random.default_rng(3), 6)
    assert np.array_equal(a, b) and np.all((a >= 0) & (a < 2 * np.pi)) and np.ptp(a) > 0.5
    true = np.full(4000, 1.0)
    phi = sim_phase.reported_phase(np.random.default_rng(1), true, 6.0, noise_std_rad=0.1)
    res = _wrapped(phi - 7.0)  # offset adds, the result wraps into [0, 2 pi)
    assert np.all((phi >= 0) & (phi < 2 * np.pi))
    assert abs(res.mean()) < 0.01 and 0.09 < res.std() < 0.11


def test_sweep_phases_nan_where_unread_and_draws_independent_of_reads() -> None:
    hw = [TrueAntenna(azimuth_rad=a, pattern=ISO, height_m=1.0) for a in (0.0, math.pi / 2)]
    kw = dict(antenna_offsets_rad=[0.3, 2.0], channel_offset_rad=1.0, ceiling_m=2.85)
    ant = np.array([0, 1, 0, 1])
    all_read = np.ones((4, 2), bool)
    some = all_read.copy()
    some[1, 0] = some[2, 1] = False
    xy, h = np.array([[3.0, 1.0], [-1.0, 4.0]]), np.array([1.0, 1.2])
    full = sim_phase.sweep_phases(
        np.random.default_rng(5), hw, xy, h, ant, all_read, reflection_loss_db=2.0, **kw
    )
    part = sim_phase.sweep_phases(
        np.random.default_rng(5), hw, xy, h, ant, some, reflection_loss_db=2.0, **kw
    )
    assert np.isnan(part[~some]).all()
    assert np.array_equal(part[some], full[some])
    # same antenna, same tag, same sweep: the offsets agree, only the noise differs
    assert abs(_wrapped(full[0, 0] - full[2, 0])) < 0.6


def test_deyle_phases_leave_reads_and_odometry_unchanged() -> None:
    sc = deyle.Scenario()
    hw = deyle.true_antennas(np.random.default_rng([1, 0, 0]), sc)
    poses = deyle.route_poses(sc.routes["west_north"], sc.step_m, 6)
    runs = []
    for phase_seed in (10, 11):
        rng = np.random.default_rng(42)
        log = deyle.run_trial(
            sc,
            poses,
            sc.tags[0],
            hw,
            0.0,
            rng,
            filter_seed=3,
            phase_rng=np.random.default_rng(phase_seed),
        )
        runs.append((log, rng.random()))
    (a, ra), (b, rb) = runs
    assert ra == rb  # the reads/odometry generator drew the same numbers
    assert np.array_equal(a.d_est["faithful/multipath"], b.d_est["faithful/multipath"], True)
    assert "phase/multipath" in a.d_est


def _two_looks_filter() -> tuple[UhfTagFilter, np.ndarray]:
    """One isotropic antenna that moves 0.2 m along +x between two looks at a tag."""
    cfg = UhfTagFilterConfig(
        particles=ParticleFilterConfig(min_particles=50, max_particles=50),
        antennas=(AntennaMount(azimuth_rad=0.0, height_m=1.0, pattern=ISO),),
        tag_height_m=1.0,
        **UHF_TAG_PF.variants["phase"],
    )
    return UhfTagFilter(cfg, seed=0), np.array([3.0, 2.0])


def test_uhf_phase_difference_likelihood_peaks_at_the_tag() -> None:
    f, tag = _two_looks_filter()
    assert f.config.phase == "difference"
    offset = 1.7  # unknown to the filter; cancels in the difference
    phi0 = (4 * np.pi * np.hypot(*tag) / LAM + offset) % (2 * np.pi)
    first = f.phase_log_likelihood([0], [phi0], xy=tag[None])
    assert np.array_equal(first, [0.0])  # no earlier look yet
    f.update_motion(0.2, 0.0, 0.0)  # the tag is now 0.2 m nearer along x
    now = tag - [0.2, 0.0]
    phi1 = (4 * np.pi * np.hypot(*now) / LAM + offset) % (2 * np.pi)
    # candidates along y: their predicted phase changes differ from the tag's
    ys = np.linspace(-1.0, 5.0, 601)
    cand = np.vstack([now, np.column_stack([np.full_like(ys, now[0]), ys])])
    ll = f.phase_log_likelihood([0], [phi1], xy=cand, remember=False)
    assert ll[0] >= ll.max() - 1e-12
    mu = 4 * np.pi * (np.hypot(*cand.T) - np.hypot(cand[:, 0] + 0.2, cand[:, 1])) / LAM
    anti = np.abs(_wrapped(mu - mu[0]))  # a half-period off: the worst candidates
    assert ll[0] - ll[np.argmax(anti)] > 2.0
    assert np.corrcoef(np.cos(mu - mu[0]), ll)[0, 1] > 0.9


def test_uhf_aperture_likelihood_ranges_along_the_bearing_and_persists() -> None:
    """P4 over a 1.2 m drive: candidates on the true bearing at other ranges score lower."""
    cfg = UhfTagFilterConfig(
        particles=ParticleFilterConfig(min_particles=50, max_particles=50),
        antennas=(AntennaMount(azimuth_rad=0.0, height_m=1.0, pattern=ISO),),
        tag_height_m=1.0,
        **(UHF_TAG_PF.variants["phase+aperture"] | {"phase_particle_spacing": False}),
    )
    f = UhfTagFilter(cfg, seed=0)
    tag = np.array([1.0, 2.0])
    scale = np.linspace(0.5, 1.5, 101)
    cand = scale[:, None] * tag[None, :]  # world frame; the robot starts at the origin
    total = np.zeros(scale.size)
    for k in range(7):
        if k:
            f.update_motion(0.2, 0.0, 0.0)
        here = np.array([0.2 * k, 0.0])
        phi = (4 * np.pi * np.hypot(*(tag - here)) / LAM + 2.3) % (2 * np.pi)
        total += f.phase_log_likelihood([0], [phi], xy=cand - here)
    assert len(f.snapshot()["phase_looks"]) == cfg.phase_window_looks - 1
    assert abs(scale[np.argmax(total)] - 1.0) < 0.05
    assert total.max() - total[-1] > 3.0 and total.max() - total[0] > 3.0
    g = UhfTagFilter.restore(json.loads(json.dumps(f.snapshot())))
    phi = (4 * np.pi * np.hypot(*(tag - [1.4, 0.0])) / LAM + 2.3) % (2 * np.pi)
    for h in (f, g):
        h.update_motion(0.2, 0.0, 0.0)
    a, b = (h.phase_log_likelihood([0], [phi], xy=cand - [1.4, 0.0]) for h in (f, g))
    assert np.array_equal(a, b)


def test_uhf_phase_variant_runs_and_snapshot_keeps_the_looks() -> None:
    f, _ = _two_looks_filter()
    ant, tx, read = [0, 0], [20.0, 30.0], [False, True]
    f.update_observation(ant, tx, read, t=0.0, phase_rad=[np.nan, 1.0])
    snap = json.loads(json.dumps(f.snapshot()))
    assert snap["phase_looks"] and snap["phase_looks"][0][2] == 1.0
    g = UhfTagFilter.restore(snap)
    for h in (f, g):
        h.update_motion(0.2, 0.0, 0.01)
        h.update_observation(ant, tx, read, t=1.0, phase_rad=[np.nan, 2.0])
    assert np.array_equal(f.particles()[2], g.particles()[2])


MODEL = PathLossModel(p_r_d0_dbm=-40.0, d0_m=1.0, q=2.0, angle_loss=PiecewiseLoss())


def _phase_matcher(variant: str, cache: PowerMapCache) -> MapMatcher:
    cfg = MapMatchConfig.model_validate(
        {
            "tags_xy": saab.shape_tags(3, 0.8),
            "path_loss": MODEL,
            "q_levels": 30,
            **MAP_MATCH.variants[variant],
            "posterior_q_levels": 30,
        }
    )
    return MapMatcher(cfg, 0, cache)


def test_map_match_phase_weights_favour_the_true_cell_and_persist() -> None:
    cache = PowerMapCache(max_entries=2)
    m = _phase_matcher("phase", cache)
    assert m.config.phase == "tags" and m.config.point == "posterior"
    pm = m.power_map
    k_true = 12_345
    pose = m.poses_of_cells(np.array([k_true]))[0]
    d, _ = m.polar_of_tags(pose)
    rng = np.random.default_rng(0)
    for _ in range(10):
        phi = (4 * np.pi * d / LAM + 0.9 + rng.normal(0, 0.1, d.size)) % (2 * np.pi)
        m.update_observation(m.config.path_loss.mean_rss_dbm(*m.polar_of_tags(pose)), phase_rad=phi)
    cells = np.arange(pm.n_cells)
    w = m.phase_log_weights(cells, pm)
    assert w[k_true] > np.percentile(w, 90)
    snap = json.loads(json.dumps(m.snapshot()))
    r = MapMatcher.restore(snap, cache)
    assert np.array_equal(r.phase_log_weights(cells, pm), w)
    # the faithful matcher ignores phase
    f = _phase_matcher("faithful", cache)
    f.update_observation([-50.0, -51.0, -52.0], phase_rad=[0.1, 0.2, 0.3])
    assert not f.phase_log_weights(cells[:5], pm).any()
    with pytest.raises(ValueError, match="posterior"):
        MapMatchConfig(tags_xy=saab.shape_tags(3, 0.8), phase="tags")


def test_saab_section6_phases_are_seeded_and_follow_the_distance() -> None:
    channel = Channel(model=MODEL, sigma_db=1.0, delta_p_db=1.0, boresight_rad=math.pi / 2)
    poses, _ = saab.sec6_true_poses(3, 0.8, saab.SEC6_CENTROIDS_POLAR[:2])
    tags = world_tags(saab.shape_tags(3, 0.8), poses)
    a = saab.sec6_phases(channel, tags, [1, 6, 80, 3])
    assert a.shape == (saab.SEC6_ROUNDS, *tags.shape[:2])
    assert np.array_equal(a, saab.sec6_phases(channel, tags, [1, 6, 80, 3]))
    d, _ = channel.polar(tags)
    res = _wrapped(a - 4 * np.pi * d / LAM)
    # one common offset for every tag and round, plus noise of 0.1 rad
    assert np.std(_wrapped(res - res[0, 0, 0])) < 0.2


def _deyle_repeat_errors(
    variants: tuple[str, ...], n_pairs: int | None = None
) -> dict[str, tuple[float, float]]:
    """Mean range (m) and bearing (deg) errors after convergence, multipath model, pooled
    over repeat 0 of the Deyle room (seed 1, the first ``n_pairs`` route and tag pairs, as
    the reproduction draws them)."""
    sc = deyle.Scenario()
    hw_rng = np.random.default_rng([1, 0, 0])
    hardware = deyle.true_antennas(hw_rng, sc)
    offsets = hw_rng.normal(0.0, sc.threshold_spread_db, len(sc.tags))
    phase_hw = deyle.phase_hardware(np.random.default_rng([1, 0, 2]))
    d_err: dict[str, list[np.ndarray]] = {v: [] for v in variants}
    b_err: dict[str, list[np.ndarray]] = {v: [] for v in variants}
    for j, (route, ti) in enumerate(deyle.trial_pairs(sc)[:n_pairs]):
        tag = sc.tags[ti]
        base = UhfTagFilterConfig(tag_height_m=tag[2], ceiling_height_m=sc.ceiling_m)
        rng = np.random.default_rng([1, 0, 1, j])
        log = deyle.run_trial(
            sc,
            deyle.route_poses(sc.routes[route], sc.step_m, sc.n_steps),
            tag,
            hardware,
            float(offsets[ti]),
            rng,
            filter_seed=int(rng.integers(2**31)),
            phase_rng=np.random.default_rng([1, 0, 3, j]),
            phase_hw=phase_hw,
            configs={f"{v}/multipath": UHF_TAG_PF.with_variant(base, v) for v in variants},
        )
        m = log.evaluated(sc.converged_after)
        for v in variants:
            key = f"{v}/multipath"
            d_err[v].append(np.abs(log.d_est[key][m] - log.d_true[m]))
            b_err[v].append(np.abs(_wrapped(log.bearing_est[key][m] - log.bearing_true[m])))
    return {
        v: (
            float(np.mean(np.concatenate(d_err[v]))),
            math.degrees(np.mean(np.concatenate(b_err[v]))),
        )
        for v in variants
    }


def test_uhf_phase_sensitivity_beats_the_faithful_filter_on_one_drive() -> None:
    """Quick form: the five tags of the first route."""
    errs = _deyle_repeat_errors(("faithful", "phase+sensitivity"), n_pairs=5)
    (d_f, b_f), (d_p, b_p) = errs["faithful"], errs["phase+sensitivity"]
    assert d_p < d_f and b_p < b_f, errs


@pytest.mark.slow
def test_uhf_phase_sensitivity_beats_the_faithful_filter_in_the_deyle_room() -> None:
    errs = _deyle_repeat_errors(("faithful", "phase+sensitivity"))
    (d_f, b_f), (d_p, b_p) = errs["faithful"], errs["phase+sensitivity"]
    assert d_p < 0.9 * d_f, errs
    assert b_p < 0.8 * b_f, errs


def test_uhf_phase_sensitivity_4k_is_phase_sensitivity_with_4000_particles() -> None:
    cfg = UHF_TAG_PF.with_variant(UhfTagFilterConfig(), "phase+sensitivity+4k")
    ref = UHF_TAG_PF.with_variant(UhfTagFilterConfig(), "phase+sensitivity")
    assert cfg.particles.max_particles == cfg.particles.min_particles == 4000
    assert cfg.model_copy(update={"particles": ref.particles}) == ref
    assert UhfTagFilter(cfg, seed=0).n_particles == 4000


def test_uhf_phase_sensitivity_4k_beats_the_faithful_filter_on_two_drives() -> None:
    """Quick form of the Deyle room: the first two tags of the first route."""
    errs = _deyle_repeat_errors(("faithful", "phase+sensitivity+4k"), n_pairs=2)
    (d_f, b_f), (d_p, b_p) = errs["faithful"], errs["phase+sensitivity+4k"]
    assert d_p < d_f and b_p < b_f, errs


def test_uhf_sensitivity_offsets_shift_the_power_up_and_persist() -> None:
    cfg = UhfTagFilterConfig(
        particles=ParticleFilterConfig(min_particles=200, max_particles=200),
        **UHF_TAG_PF.variants["phase+sensitivity"],
    )
    f = UhfTagFilter(cfg, seed=4)
    xy = np.array([[3.0, 0.0], [3.0, 0.0]])
    need = f.required_tx_dbm(xy[:1], [0])[0, 0]
    ant, tx, read = [0, 0], [need - 1.0, need + 1.0], [False, True]
    assert np.array_equal(f.sweep_disagreements(xy, ant, tx, read, [0.0, 2.0]), [0, 1])
    f.update_observation(ant, tx, read, t=0.0, phase_rad=[np.nan, 1.0])
    f.update_motion(0.2, 0.0, 0.0)
    snap = json.loads(json.dumps(f.snapshot()))
    off = decode_array(snap["threshold_offset_db"])
    assert off.size == 200 and 1.5 < np.std(off) < 2.5  # the N(0, 2 dB) prior, walked 0.2 m
    g = UhfTagFilter.restore(snap)
    for h in (f, g):
        h.update_observation(ant, tx, read, t=1.0, phase_rad=[np.nan, 2.0])
    assert np.array_equal(f.particles()[0], g.particles()[0])


def test_uhf_phase_sensitivity_disc_starts_where_the_square_leaves_out() -> None:
    """phase+sensitivity+4k but over a 12 m disc: particles start 10-12 m ahead, where a
    tag first read from 10.9 m lies and the 20 m square has none."""
    cfg = UHF_TAG_PF.with_variant(UhfTagFilterConfig(), "phase+sensitivity+disc")
    ref = UHF_TAG_PF.with_variant(UhfTagFilterConfig(), "phase+sensitivity+4k")
    assert cfg.model_copy(update={"init_shape": "square", "init_size_m": 20.0}) == ref
    xy_disc = UhfTagFilter(cfg, seed=0).particles()[0]
    xy_square = UhfTagFilter(ref, seed=0).particles()[0]
    assert np.hypot(xy_disc[:, 0], xy_disc[:, 1]).max() <= 12.0
    assert np.count_nonzero(xy_disc[:, 0] > 10.5) > 10 and not np.any(xy_square[:, 0] > 10.5)


def test_uhf_phase_sensitivity_disc_beats_the_faithful_filter_on_two_drives() -> None:
    """Quick form of the Deyle room: the first two tags of the first route."""
    errs = _deyle_repeat_errors(("faithful", "phase+sensitivity+disc"), n_pairs=2)
    (d_f, b_f), (d_p, b_p) = errs["faithful"], errs["phase+sensitivity+disc"]
    assert d_p < d_f and b_p < b_f, errs
