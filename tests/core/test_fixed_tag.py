"""The fixed-antenna tag localiser on a synthetic world drawn from its own model."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from rfidloc.core.estimators.fixed_tag import (
    FixedAntenna,
    FixedTagConfig,
    FixedTagLocaliser,
    GridTables,
    fit_random_effects,
    localise,
    observe,
)
from rfidloc.core.pathloss import QuadraticLoss, RssiModel
from rfidloc.core.types import Status
from rfidloc.scoring import position_mahalanobis2

SIDE = 3.0
MODEL = RssiModel(
    p_r_d0_dbm=-50.0, q=2.5, angle_loss=QuadraticLoss(coeff_db_per_deg2=1e-3), sigma_db=0.6
)
GAINS = (0.0, 2.0, -1.5, 1.0)


def corners(model: RssiModel = MODEL, **extra: object) -> FixedTagConfig:
    """Four antennas at the corners of a square, each aimed at its centre."""
    xy = [(0.0, 0.0), (SIDE, 0.0), (SIDE, SIDE), (0.0, SIDE)]
    antennas = tuple(
        FixedAntenna(
            reader="r",
            port=i + 1,
            x=x,
            y=y,
            boresight_rad=math.atan2(SIDE / 2 - y, SIDE / 2 - x),
            gain_offset_db=g,
        )
        for i, ((x, y), g) in enumerate(zip(xy, GAINS, strict=True))
    )
    fields: dict[str, object] = {
        "antennas": antennas,
        "models": {"r": model},
        "bounds": (0.0, 0.0, SIDE, SIDE),
    } | extra
    return FixedTagConfig.model_validate(fields)


def draw(
    config: FixedTagConfig,
    xy: tuple[float, float],
    rng: np.random.Generator,
    *,
    n: int = 40,
    noise_db: float = 0.6,
    offset_db: float = 0.0,
    skip: tuple[int, ...] = (),
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` reads per antenna of a tag at ``xy``: eq. 1 plus Gaussian noise."""
    ant, rssi = [], []
    for i, a in enumerate(config.antennas):
        if i in skip:
            continue
        d = math.hypot(xy[0] - a.x, xy[1] - a.y)
        phi = math.atan2(xy[1] - a.y, xy[0] - a.x) - a.boresight_rad
        mu = float(MODEL.mean_rss_dbm(d, phi, antenna_offset_db=a.gain_offset_db)) + offset_db
        ant += [i] * n
        rssi += list(mu + noise_db * rng.standard_normal(n))
    return np.array(ant), np.array(rssi)


@pytest.mark.parametrize("true_xy", [(0.9, 2.1), (1.6, 0.7), (2.4, 2.5)])
def test_recovers_the_position_within_a_few_cm_and_claims_it_honestly(
    true_xy: tuple[float, float],
) -> None:
    config = corners()
    ant, rssi = draw(config, true_xy, np.random.default_rng(7))
    est = localise(config, observe(config, ant, rssi))
    err = (est.x - true_xy[0], est.y - true_xy[1])
    assert math.hypot(*err) < 0.05
    assert est.status is Status.CONVERGED
    assert position_mahalanobis2(err, est.cov) < 9.21  # inside the 99 % ellipse
    assert est.theta is None and est.quality["antennas_read"] == 4


def test_same_seed_same_estimate_and_snapshot_restores_it() -> None:
    config = corners()
    out = []
    for _ in range(2):
        ant, rssi = draw(config, (1.2, 1.9), np.random.default_rng(3))
        loc = FixedTagLocaliser(config, seed=11)
        out.append(loc.update(ant, rssi, t=5.0))
    assert (out[0].x, out[0].y) == (out[1].x, out[1].y)
    assert np.array_equal(out[0].cov, out[1].cov)
    again = FixedTagLocaliser.restore(loc.snapshot())
    assert again.estimate().x == out[1].x and again.estimate().t == 5.0


def test_a_localiser_reuses_its_coarse_grid_and_gives_the_uncached_estimate() -> None:
    config = corners()
    loc = FixedTagLocaliser(config)
    for k, xy in enumerate([(0.9, 2.1), (2.4, 0.5), (1.5, 1.5)]):
        ant, rssi = draw(config, xy, np.random.default_rng(k))
        est = loc.update(ant, rssi)
        alone = localise(config, observe(config, ant, rssi))
        assert (est.x, est.y, est.status) == (alone.x, alone.y, alone.status)
        assert np.array_equal(est.cov, alone.cov)
        assert math.hypot(est.x - xy[0], est.y - xy[1]) < 0.05


def _bits(est: Any) -> tuple[Any, ...]:
    return (est.x, est.y, est.status, np.asarray(est.cov).tobytes(), est.quality)


def test_localisers_sharing_grid_tables_give_the_estimates_of_their_own_tables() -> None:
    """Shared tables filled by other observations, in another order and from two threads at
    once, give every estimate of a localiser with tables of its own, to the bit."""
    import threading

    config = corners(MODEL.model_copy(update={"sigma_db": 2.0}))  # wide windows: many cells
    rng = np.random.default_rng(21)
    spots = [(float(x), float(y)) for x, y in rng.uniform(0.2, SIDE - 0.2, size=(12, 2))]
    observations = [draw(config, xy, rng, n=6, noise_db=2.0) for xy in spots]
    own = FixedTagLocaliser(config)
    expected = [_bits(own.update(a, r)) for a, r in observations]
    tables = GridTables()
    results: dict[int, list[tuple[Any, ...]]] = {}

    def run(k: int, order: list[int]) -> None:
        loc = FixedTagLocaliser(config, tables=tables)
        results[k] = [_bits(loc.update(*observations[i])) for i in order]

    forward = list(range(len(observations)))
    threads = [
        threading.Thread(target=run, args=(0, forward)),
        threading.Thread(target=run, args=(1, forward[::-1])),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results[0] == expected
    assert results[1] == expected[::-1]
    run(2, forward)  # every cell now filled by the others
    assert results[2] == expected
    assert len(tables) == 1  # one config, one set of tables
    assert FixedTagLocaliser(corners(), tables=tables).update(*observations[0])
    assert len(tables) == 2


def test_grid_tables_drop_the_least_recently_used_beyond_their_budget() -> None:
    tables = GridTables(max_bytes=1)  # every fine table is over it: only the newest stays
    first = tables.get(corners())
    assert tables.get(corners()) is first
    tables.get(corners(grid_step_m=0.1))
    assert len(tables) == 1
    assert tables.get(corners()) is not first  # made anew


def test_covariance_keeps_the_model_error_however_many_reads() -> None:
    """Eq. 2: more reads shrink only the within part; the model's sigma stays."""
    config = corners(MODEL.model_copy(update={"sigma_db": 3.0}))
    rng = np.random.default_rng(5)
    few = localise(config, observe(config, *draw(config, (1.5, 1.5), rng, n=5)))
    many = localise(config, observe(config, *draw(config, (1.5, 1.5), rng, n=500)))
    assert many.quality["spread_std_m"] > 0.7 * few.quality["spread_std_m"]


def test_profile_offset_absorbs_an_unknown_common_offset() -> None:
    rng = np.random.default_rng(9)
    faithful = corners()
    profiled = corners(profile_offset=True)
    true_xy = (0.8, 1.1)
    ant, rssi = draw(faithful, true_xy, rng, offset_db=8.0)
    biased = localise(faithful, observe(faithful, ant, rssi))
    fixed = localise(profiled, observe(profiled, ant, rssi))
    e_biased = math.hypot(biased.x - true_xy[0], biased.y - true_xy[1])
    e_fixed = math.hypot(fixed.x - true_xy[0], fixed.y - true_xy[1])
    assert e_fixed < 0.1 < e_biased


def test_channel_offsets_are_removed_from_each_read() -> None:
    model = MODEL.model_copy(update={"channel_offsets_db": {902.75: 6.0, 903.25: -6.0}})
    config = corners(model)
    ant, rssi = draw(config, (2.0, 1.0), np.random.default_rng(2))
    chan = np.where(np.arange(ant.size) % 2 == 0, 902.75, 903.25)
    rssi = rssi + np.where(chan == 902.75, 6.0, -6.0)
    est = localise(config, observe(config, ant, rssi, chan))
    assert math.hypot(est.x - 2.0, est.y - 1.0) < 0.05
    assert est.quality["within_std_db"] < 1.0  # the hopping spread is gone


def _mirror_pair() -> tuple[FixedTagConfig, NDArray[np.int64], NDArray[np.float64]]:
    """Two antennas on the x axis and the reads of a tag at (1, 1.2), which its mirror image
    (1, -1.2) explains as well: (config, antenna indices, RSSI)."""
    flat = RssiModel(p_r_d0_dbm=-50.0, q=2.5, angle_loss=QuadraticLoss(coeff_db_per_deg2=0.0))
    two = FixedTagConfig(
        antennas=(
            FixedAntenna(reader="r", port=1, x=0.0, y=0.0),
            FixedAntenna(reader="r", port=2, x=3.0, y=0.0),
        ),
        models={"r": flat.model_copy(update={"sigma_db": 0.3})},
        bounds=(0.0, -2.0, 3.0, 2.0),
        min_antennas=2,
    )
    ant = np.repeat([0, 1], 30)
    d = np.array([math.hypot(1.0, 1.2), math.hypot(2.0, 1.2)])
    rssi = flat.mean_rss_dbm(d[ant], 0.0) + 0.3 * np.random.default_rng(4).standard_normal(60)
    return two, ant, rssi


def test_mirror_modes_are_ambiguous_and_too_few_antennas_initialising() -> None:
    two, ant, rssi = _mirror_pair()
    est = localise(two, observe(two, ant, rssi))
    assert est.status is Status.AMBIGUOUS
    assert est.quality["second_mode_weight"] > 0.3
    one = two.model_copy(update={"min_antennas": 3})
    assert localise(one, observe(one, ant, rssi)).status is Status.INITIALISING


def test_an_unread_antenna_is_censored_below_the_threshold() -> None:
    rng = np.random.default_rng(6)
    true_xy = (0.4, 0.5)  # far from antenna 3 (the opposite corner)
    plain = corners()
    ant, rssi = draw(plain, true_xy, rng, skip=(2,))
    without = localise(plain, observe(plain, ant, rssi))
    censored = corners(read_threshold_dbm=-55.0)
    with_threshold = localise(censored, observe(censored, ant, rssi))
    # the missing read says "far from antenna 3": the posterior cannot drift towards it
    d3 = [math.hypot(e.x - SIDE, e.y - SIDE) for e in (without, with_threshold)]
    assert d3[1] >= d3[0] - 1e-9
    assert math.hypot(with_threshold.x - true_xy[0], with_threshold.y - true_xy[1]) < 0.1


def test_without_a_calibrated_model_no_pose_is_converged() -> None:
    """The same reads, the reader with no model of its own (the default's 1 dB says nothing
    of a real reader's error): the estimate is made, the claim is not."""
    calibrated = corners()
    config = calibrated.model_copy(update={"models": {}})
    assert calibrated.calibrated() and not config.calibrated()
    ant, rssi = draw(calibrated, (1.6, 0.7), np.random.default_rng(7))
    assert localise(calibrated, observe(calibrated, ant, rssi)).status is Status.CONVERGED
    est = localise(config, observe(config, ant, rssi))
    assert est.status is Status.INITIALISING and math.isfinite(est.x)


def _faded(rng: np.random.Generator, n_cases: int) -> list[tuple[tuple[float, float], Any]]:
    """Tags at random points, 3 dB of position-specific error per antenna (the model's
    ``sigma_db``) and one antenna in a 12 dB multipath fade: (truth, reads)."""
    config = corners(MODEL.model_copy(update={"sigma_db": 3.0}))
    out = []
    for _ in range(n_cases):
        xy = (float(rng.uniform(0.4, SIDE - 0.4)), float(rng.uniform(0.4, SIDE - 0.4)))
        ant, rssi = draw(config, xy, rng, noise_db=0.5)
        shadow = rng.normal(0.0, 1.0, len(config.antennas))
        shadow[rng.integers(len(config.antennas))] -= 12.0
        out.append((xy, (ant, rssi + shadow[ant])))
    return out


def test_student_t_weighs_an_antenna_in_a_fade_less() -> None:
    """Eq. 3t: one antenna 12 dB low pulls the Gaussian pose towards far from it; the t
    likelihood of the same variance lets it go, so its errors are clearly smaller."""
    gauss = corners(MODEL.model_copy(update={"sigma_db": 3.0}))
    robust = gauss.model_copy(update={"student_nu": 4.0})
    errors: dict[str, list[float]] = {"gauss": [], "t": []}
    for xy, (ant, rssi) in _faded(np.random.default_rng(21), 24):
        for name, config in (("gauss", gauss), ("t", robust)):
            est = localise(config, observe(config, ant, rssi))
            errors[name].append(math.hypot(est.x - xy[0], est.y - xy[1]))
    assert np.median(errors["t"]) < 0.8 * np.median(errors["gauss"])
    assert np.mean(errors["t"]) < np.mean(errors["gauss"])


def test_student_t_is_as_good_on_gaussian_reads_and_its_ellipse_honest() -> None:
    """Without a fade the t variant recovers the position about as well as the Gaussian, and the
    position-specific error stays inside its 95 % ellipse about as often as claimed."""
    config = corners(MODEL.model_copy(update={"sigma_db": 2.0}), student_nu=4.0)
    gauss = config.model_copy(update={"student_nu": None})
    rng = np.random.default_rng(13)
    inside, err_t, err_g = [], [], []
    for _ in range(40):
        xy = (float(rng.uniform(0.4, SIDE - 0.4)), float(rng.uniform(0.4, SIDE - 0.4)))
        ant, rssi = draw(config, xy, rng, noise_db=0.5)
        rssi = rssi + rng.normal(0.0, 2.0, len(config.antennas))[ant]
        est = localise(config, observe(config, ant, rssi))
        ref = localise(gauss, observe(gauss, ant, rssi))
        err = (est.x - xy[0], est.y - xy[1])
        inside.append(position_mahalanobis2(err, est.cov) < 5.991)
        err_t.append(math.hypot(*err))
        err_g.append(math.hypot(ref.x - xy[0], ref.y - xy[1]))
    assert np.mean(inside) >= 0.8
    assert np.mean(err_t) < 1.25 * np.mean(err_g)  # t's efficiency at the normal: ~0.9


def test_student_t_needs_more_than_two_degrees_of_freedom() -> None:
    with pytest.raises(ValueError, match="student_nu"):
        corners(student_nu=2.0)


SIGMA_A = (1.0, 1.0, 1.0, 5.0)  # the last antenna's model fits far worse than the others'


def _random_effect_reads(
    config: FixedTagConfig, xy: tuple[float, float], rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """40 reads per antenna: eq. 1, one random effect per antenna (std ``SIGMA_A``) shared by
    the position's reads, and 0.5 dB within-position noise."""
    ant, rssi = draw(config, xy, rng, noise_db=0.5)
    return ant, rssi + (rng.standard_normal(len(SIGMA_A)) * np.array(SIGMA_A))[ant]


def test_fit_random_effects_recovers_each_antennas_std() -> None:
    """Eq. 2r's moment estimator on residuals drawn from the random-effects model: each
    antenna's std within 25 %, whatever its within-position noise (removed by the estimator)."""
    rng = np.random.default_rng(5)
    truth = np.array([0.5, 1.5, 3.0])
    ant, pos, res = [], [], []
    for j in range(200):
        for a, s in enumerate(truth):
            n = 30
            ant += [a] * n
            pos += [j] * n
            res += list(s * rng.standard_normal() + 2.0 * rng.standard_normal(n))
    sigma, count = fit_random_effects(ant, pos, res, 4)
    assert np.all(np.abs(sigma[:3] / truth - 1.0) < 0.25)
    assert math.isnan(sigma[3]) and list(count) == [200, 200, 200, 0]


def test_random_effects_weighs_a_badly_modelled_antenna_less_and_stays_honest() -> None:
    """Eq. 2r against eq. 2 with the same overall model error (the reader's sigma_r the rms of
    the antennas' stds): the variant's errors are clearly smaller, and its converged poses'
    95 % ellipses hold the truth about as often as claimed."""
    rms = math.sqrt(np.mean(np.square(SIGMA_A)) + 0.25)
    faithful = corners(MODEL.model_copy(update={"sigma_db": rms}), converged_xy_std_m=0.6)
    variant = faithful.model_copy(update={"random_effects": True, "antenna_sigma_sys_db": SIGMA_A})
    rng = np.random.default_rng(17)
    errors: dict[str, list[float]] = {"faithful": [], "variant": []}
    inside = []
    for _ in range(40):
        xy = (float(rng.uniform(0.4, SIDE - 0.4)), float(rng.uniform(0.4, SIDE - 0.4)))
        ant, rssi = _random_effect_reads(faithful, xy, rng)
        for name, config in (("faithful", faithful), ("variant", variant)):
            est = localise(config, observe(config, ant, rssi))
            err = (est.x - xy[0], est.y - xy[1])
            errors[name].append(math.hypot(*err))
            if name == "variant" and est.status is Status.CONVERGED:
                inside.append(position_mahalanobis2(err, est.cov) < 5.991)
    assert np.mean(errors["variant"]) < 0.85 * np.mean(errors["faithful"])
    assert len(inside) >= 20 and np.mean(inside) >= 0.8


def test_random_effects_without_fitted_stds_is_eq_2() -> None:
    config = corners()
    variant = config.model_copy(update={"random_effects": True})
    ant, rssi = draw(config, (1.1, 1.9), np.random.default_rng(3))
    a = localise(config, observe(config, ant, rssi))
    b = localise(variant, observe(variant, ant, rssi))
    assert (a.x, a.y) == (b.x, b.y) and np.array_equal(a.cov, b.cov)


def test_random_effect_stds_need_one_per_antenna() -> None:
    with pytest.raises(ValueError, match="antenna_sigma_sys_db"):
        corners(antenna_sigma_sys_db=(1.0, 2.0))
    with pytest.raises(ValueError, match="antenna_sigma_sys_db"):
        corners(antenna_sigma_sys_db=(1.0, 2.0, -1.0, 1.0))


_SHARP = {
    "grid_step_m": 0.5,
    "sigma_min_db": 0.01,
    "model": MODEL.model_copy(update={"sigma_db": 0.05}),
}


@pytest.mark.parametrize("extra", [{}, {"profile_offset": True}, {"student_nu": 4.0}, _SHARP])
def test_the_compiled_coarse_pass_gives_the_array_codes_posterior_and_poses(
    extra: dict[str, object],
) -> None:
    """The coarse grid's eq. 3, weights, moments and HPD cells in one compiled pass
    (``kernel: numba``) against the array code (``kernel: numpy``): the same HPD cells, the
    weights and moments to rounding, and the same poses (a sharp likelihood on cells of 0.5 m
    puts a one-cell posterior's window edges on fine cells' centres, where the array code's
    moments decide)."""
    from rfidloc.core import kernels
    from rfidloc.core.estimators import fixed_tag as ft

    sharp = extra is _SHARP
    model = extra.get("model", MODEL)
    assert isinstance(model, RssiModel)
    config = corners(model, **{k: v for k, v in extra.items() if k != "model"})
    ref = config.model_copy(update={"kernel": "numpy"})
    coarse = ft.coarse_grid(config)
    rng = np.random.default_rng(5)
    near = 0
    for xy in [(0.9, 2.1), (1.6, 0.7), (2.4, 2.5), (0.3, 0.4), (1.5, 1.5)]:
        ant, rssi = draw(config, xy, rng, n=400, noise_db=0.02 if sharp else 0.2)
        obs = observe(config, ant, rssi)
        read = obs.read
        w = 1.0 / ft.variances(config, obs)[read]
        grid, hpd, mean, cov = ft._coarse_compiled(config, obs, coarse, kernels.compiled(), w)
        post = ft.posterior(ref, obs, coarse=coarse)
        np.testing.assert_allclose(grid.weight, post.weight, rtol=1e-9, atol=1e-15)
        assert np.array_equal(hpd, ft.hpd_mask(post.weight))
        m_ref, c_ref = ft.moments(post)
        np.testing.assert_allclose(mean, m_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(cov, c_ref, rtol=1e-9, atol=1e-15)
        near += ft.FineGrid(config).near_edge(ft._window(config, mean, cov, grid.step))
        fast, slow = localise(config, obs, coarse), localise(ref, obs, coarse)
        assert fast.status == slow.status
        assert math.hypot(fast.x - slow.x, fast.y - slow.y) < 1e-9
        np.testing.assert_allclose(fast.cov, slow.cov, rtol=1e-8, atol=1e-15)
    if sharp:
        assert near > 0  # the guarded case was exercised


def test_an_ambiguous_pose_is_the_array_codes_to_rounding() -> None:
    """An ambiguous pose is the coarse moments, the compiled pass's: the array code's to
    rounding (positions within 1e-12 m), the same status."""
    two, ant, rssi = _mirror_pair()
    obs = observe(two, ant, rssi)
    loc = FixedTagLocaliser(two)
    fast = loc.update(ant, rssi)
    slow = localise(two.model_copy(update={"kernel": "numpy"}), obs)
    assert fast.status is slow.status is Status.AMBIGUOUS
    assert math.hypot(fast.x - slow.x, fast.y - slow.y) < 1e-12
    np.testing.assert_allclose(fast.cov, slow.cov, rtol=1e-9, atol=1e-15)
