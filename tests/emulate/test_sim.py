"""The simulated world against the estimators' models: equal without mismatch, not with it."""

from __future__ import annotations

import numpy as np

from rfidloc.core import rf
from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter, UhfTagFilterConfig
from rfidloc.core.pathloss import PathLossModel, PiecewiseLoss
from rfidloc.sim.motion import noisy_odometry, relative_motion, to_robot_frame, to_world_frame
from rfidloc.sim.rssi import Channel
from rfidloc.sim.uhf import sweep_reads, true_antennas


def _world(rng: np.random.Generator, ripple: float, pointing: float):
    return true_antennas(
        rng,
        rf.antenna_azimuths_rad(6),
        heights_m=[1.0] * 6,
        ripple_db=ripple,
        gain_offset_db=ripple,
        pointing_error_deg=pointing,
    )


def test_uhf_world_without_mismatch_is_the_filter_model() -> None:
    rng = np.random.default_rng(5)
    tags = rng.uniform(-6.0, 6.0, size=(40, 2))
    hw = _world(rng, 0.0, 0.0)
    ant, tx, read = sweep_reads(
        rng,
        hw,
        tags,
        1.0,
        rf.TAG_THRESHOLD_DBM,
        ceiling_m=2.85,
        shadowing_db=0.0,
        reflection_loss_db=0.0,
    )
    need = UhfTagFilter(UhfTagFilterConfig(), seed=0).required_tx_dbm(tags)  # (T, A)
    margin = tx[:, None] - need[:, ant].T  # (N, T)
    clear = np.abs(margin) > 0.5  # the world samples the pattern every 5 deg
    assert clear.mean() > 0.9
    assert np.array_equal(read[clear], (margin >= 0)[clear])


def test_uhf_mismatch_changes_reads_and_is_seeded() -> None:
    tags = np.random.default_rng(1).uniform(-6.0, 6.0, size=(40, 2))

    def sweep(seed: int, ripple: float) -> np.ndarray:
        rng = np.random.default_rng(seed)
        hw = _world(rng, ripple, 3.0 if ripple else 0.0)
        return sweep_reads(
            rng,
            hw,
            tags,
            1.0,
            rf.TAG_THRESHOLD_DBM,
            ceiling_m=2.85,
            shadowing_db=2.0 if ripple else 0.0,
            reflection_loss_db=2.0,
        )[2]

    assert np.array_equal(sweep(3, 1.0), sweep(3, 1.0))
    assert not np.array_equal(sweep(3, 1.0), sweep(3, 0.0))


def test_rssi_is_quantised_and_noisy_around_eq4() -> None:
    model = PathLossModel(q=2.0, angle_loss=PiecewiseLoss())
    ch = Channel(model=model, sigma_db=1.0, delta_p_db=1.0, boresight_rad=np.pi / 2)
    xy = np.array([[0.3, 1.5], [-0.4, 2.2], [0.0, 3.0]])
    mean = ch.mean_rss(xy)
    draws = np.array([ch.sample(mean, np.random.default_rng(i)) for i in range(400)])
    assert np.all(draws == np.round(draws))
    assert np.allclose(draws.mean(axis=0), mean, atol=0.2)
    assert np.allclose(draws.std(axis=0), np.sqrt(1.0 + 1.0 / 12.0), atol=0.15)


def test_frames_and_odometry() -> None:
    pose = np.array([1.0, 2.0, 0.7])
    pts = np.array([[3.0, -1.0], [0.5, 0.5]])
    assert np.allclose(to_world_frame(pose, to_robot_frame(pose, pts)), pts)
    step = relative_motion(pose, np.array([1.0 + np.cos(0.7), 2.0 + np.sin(0.7), 0.9]))
    assert np.allclose(step, (1.0, 0.0, 0.2))
    rng = np.random.default_rng(0)
    noisy = np.array(
        [
            noisy_odometry(rng, step, 0.05, trans_std_per_s=0.02, rot_std_per_s=0.05)
            for _ in range(4000)
        ]
    )
    assert np.allclose(noisy.mean(axis=0), step, atol=2e-4)
    assert np.allclose(noisy.std(axis=0), (0.001, 0.001, 0.0025), rtol=0.1)
