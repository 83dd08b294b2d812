"""Calibration of the RSSI model, phase offsets and the read/no-read model, on synthetic
reads drawn from known models (core.calibration)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from rfidloc.core import calibration as cal
from rfidloc.core.pathloss import QuadraticLoss, Reflector, RssiModel

ANTENNAS = (("r", 1), ("r", 2), ("r", 3))
ANTENNA_POSES = ((0.0, 0.0, 0.0), (0.0, 1.6, -0.6), (0.0, -1.6, 0.6))
TAGS = ("E001", "E002", "E003", "E004")
CHANNELS = (902.75, 903.25, 903.75, 904.25)
TRUE = RssiModel(
    p_r_d0_dbm=-48.0,
    q=2.3,
    angle_loss=QuadraticLoss(coeff_db_per_deg2=1.5e-3),
    channel_offsets_db=dict(zip(CHANNELS, (-0.9, -0.3, 0.4, 0.8), strict=True)),
)
ANTENNA_OFF = np.array([1.0, 0.5, -1.5])
TAG_OFF = np.array([1.2, -0.4, 0.3, -1.1])


@pytest.fixture(autouse=True)
def _one_blas_thread() -> Iterator[None]:
    """As ``rfidloc calibrate`` runs the fits (small problems, threads only cost)."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def synthetic(
    seed: int,
    *,
    model: RssiModel = TRUE,
    antenna_off: np.ndarray = ANTENNA_OFF,
    tag_off: np.ndarray = TAG_OFF,
    nx: int = 6,
    ny: int = 4,
    reads: int = 3,
    shadow_db: float = 0.6,
    noise_db: float = 0.5,
    phase_offsets: dict[tuple[int, float], float] | None = None,
    phase_noise_rad: float = 0.05,
) -> cal.Survey:
    """Positions on a grid, every antenna within 70 deg reading every tag on every channel;
    a shadowing draw per (position, antenna, tag) plus noise per read."""
    rng = np.random.default_rng(seed)
    cols: dict[str, list[float]] = {k: [] for k in ["d", "phi", "a", "t", "f", "y", "p", "pos"]}
    pos = 0
    for px in np.linspace(0.4, 2.4, nx):
        for py in np.linspace(-0.9, 0.9, ny):
            for a, (ax, ay, bore) in enumerate(ANTENNA_POSES):
                for t in range(len(TAGS)):
                    tx, ty = px + 0.07 * t, py
                    d = math.hypot(tx - ax, ty - ay)
                    phi = (math.atan2(ty - ay, tx - ax) - bore + math.pi) % (2 * math.pi) - math.pi
                    if abs(phi) > math.radians(70):
                        continue
                    shadow = rng.normal(0.0, shadow_db)
                    for f in CHANNELS:
                        mean = model.mean_rss_dbm(
                            d, phi, antenna_offset_db=antenna_off[a], tag_offset_db=tag_off[t],
                            channel_mhz=f,
                        )  # fmt: skip
                        for _ in range(reads):
                            off = (phase_offsets or {}).get((a, f), 0.0)
                            ph = (4 * math.pi * d * f * 1e6 / 3.0e8 + off) % (2 * math.pi)
                            ph = (ph + rng.normal(0.0, phase_noise_rad)) % (2 * math.pi)
                            row = (d, phi, a, t, f, float(mean) + shadow + rng.normal(0, noise_db))
                            for k, v in zip(["d", "phi", "a", "t", "f", "y"], row, strict=True):
                                cols[k].append(v)
                            cols["p"].append(ph)
                            cols["pos"].append(pos)
            pos += 1
    return cal.Survey(
        distance_m=np.array(cols["d"]),
        angle_rad=np.array(cols["phi"]),
        antenna=np.array(cols["a"], dtype=np.int64),
        tag=np.array(cols["t"], dtype=np.int64),
        channel_mhz=np.array(cols["f"]),
        rssi_dbm=np.array(cols["y"]),
        position=np.array(cols["pos"], dtype=np.int64),
        antennas=ANTENNAS,
        tags=TAGS,
        phase_rad=np.array(cols["p"]) if phase_offsets is not None else None,
    )


def _check_recovered(fit: cal.RssiCalibration, tol_db: float = 0.3) -> None:
    m = fit.models["r"]
    assert m.p_r_d0_dbm == pytest.approx(TRUE.p_r_d0_dbm, abs=tol_db)
    assert m.q == pytest.approx(TRUE.q, abs=0.15)
    assert isinstance(m.angle_loss, QuadraticLoss)
    assert m.angle_loss.coeff_db_per_deg2 == pytest.approx(1.5e-3, rel=0.2)
    # zero-mean offsets: the truth's own are zero-mean, so they come back as they are
    got_ant = np.array([fit.antenna_offsets_db[a] for a in ANTENNAS])
    np.testing.assert_allclose(got_ant, ANTENNA_OFF - ANTENNA_OFF.mean(), atol=tol_db)
    assert abs(got_ant.mean()) < 1e-9
    got_tag = np.array([fit.tag_offsets_db[t] for t in TAGS])
    np.testing.assert_allclose(got_tag, TAG_OFF - TAG_OFF.mean(), atol=tol_db)
    assert abs(got_tag.mean()) < 1e-9
    got_ch = np.array([m.channel_offsets_db[f] for f in CHANNELS])
    np.testing.assert_allclose(got_ch, np.array(list(TRUE.channel_offsets_db.values())), atol=0.15)


def test_fit_recovers_the_model_and_every_offset_group() -> None:
    s = synthetic(1)
    fit = cal.fit_rssi(s, cal.ModelForm("quadratic"))
    _check_recovered(fit)
    assert fit.fitted["r"] == (
        "q", "angle_loss", "antenna_offsets", "channel_offsets", "tag_offsets",
    )  # fmt: skip
    # predictions go through RssiModel.mean_rss_dbm with the fitted offsets
    pred = fit.predict(s)
    m = fit.models["r"]
    i = 17
    expected = m.mean_rss_dbm(
        s.distance_m[i],
        s.angle_rad[i],
        antenna_offset_db=fit.antenna_offsets_db[ANTENNAS[s.antenna[i]]],
        tag_offset_db=fit.tag_offsets_db[TAGS[s.tag[i]]],
        channel_mhz=s.channel_mhz[i],
    )
    assert pred[i] == pytest.approx(float(expected))


def test_calibrate_chooses_a_form_and_beats_the_baseline_on_held_out_positions() -> None:
    s = synthetic(2)
    forms = [
        cal.ModelForm("quadratic"),
        cal.ModelForm("tabulated", step_deg=20.0),
        cal.ModelForm("quadratic", ridge=10.0),
    ]
    res = cal.calibrate(s, candidates=forms, folds=4)
    assert set(res.candidates) == {f.label for f in forms}
    assert res.calibration.form.label == min(res.candidates, key=res.candidates.__getitem__)
    # the noise about the mean is sqrt(0.6^2 + 0.5^2) = 0.78 dB: held out comes close to it
    assert 0.6 < res.nested_rmse_db < 1.0
    assert res.heldout.rmse_db < 1.0
    assert res.baseline.rmse_db > 2.5 * res.nested_rmse_db
    assert res.fit_rmse_db <= res.heldout.rmse_db
    # every offset group is real here: dropping one makes held-out worse
    for group in cal.OFFSET_GROUPS:
        assert res.without_group_rmse_db[group] > res.heldout.rmse_db + 0.1, group
    # sigma of the model is its held-out error; reads, positions and folds as given
    assert res.calibration.models["r"].sigma_db == pytest.approx(res.heldout.rmse_db)
    assert res.n_folds == 4 and res.n_positions == 24 and res.n_reads == s.n_reads
    assert {b.reader for b in res.angle_bins} == {"r"}
    assert sum(b.reads for b in res.angle_bins) == s.n_reads


def test_folds_keep_positions_whole_and_contiguous() -> None:
    position = np.array([5, 5, 9, 9, 9, 2, 7, 7, 1, 1])
    fold = cal.position_folds(position, 3)
    for p in np.unique(position):
        assert np.unique(fold[position == p]).size == 1
    # log order 5, 9, 2, 7, 1 in 3 contiguous blocks
    assert fold.tolist() == [0, 0, 0, 0, 0, 1, 1, 1, 2, 2]
    assert cal.position_folds(position, 3, "interleaved").tolist() == [0, 0, 1, 1, 1, 2, 0, 0, 1, 1]
    assert cal.position_folds(np.array([3, 4]), 10).tolist() == [0, 1]
    with pytest.raises(ValueError, match="at least 2 positions"):
        cal.position_folds(np.array([1, 1, 1]), 5)


def test_one_distance_and_no_angle_keep_q_and_angle_loss() -> None:
    s = synthetic(3)
    m = s.subset((s.antenna == 0) & (np.abs(s.distance_m - s.distance_m[0]) < 1e-12))
    flat = replace(m, angle_rad=np.zeros(m.n_reads))
    previous = {"r": RssiModel(q=3.1, angle_loss=QuadraticLoss(coeff_db_per_deg2=4e-3))}
    fit = cal.fit_rssi(flat, cal.ModelForm("tabulated"), previous=previous)
    assert fit.models["r"].q == 3.1
    assert fit.models["r"].angle_loss == previous["r"].angle_loss
    assert "q" not in fit.fitted["r"] and "angle_loss" not in fit.fitted["r"]


def test_offsets_only_refit_keeps_the_rest_and_follows_a_drift() -> None:
    first = cal.fit_rssi(synthetic(4), cal.ModelForm("quadratic"))
    first = first.with_sigma({"r": 0.8})
    # a new day: every antenna 2 dB weaker, antenna 3 recabled, tags re-stuck
    new_ant = ANTENNA_OFF - 2.0 + np.array([0.0, 0.0, 1.0])
    new_tag = TAG_OFF + np.array([0.5, -0.5, 0.0, 0.0])
    short = synthetic(5, antenna_off=new_ant, tag_off=new_tag, nx=3, ny=2, reads=1)
    again = cal.refit_offsets(short, first)
    for rid, m in again.models.items():
        old = first.models[rid]
        assert (m.p_r_d0_dbm, m.q, m.angle_loss, m.sigma_db, m.d0_m) == (
            old.p_r_d0_dbm, old.q, old.angle_loss, old.sigma_db, old.d0_m,
        )  # fmt: skip
    drift = np.array([again.antenna_offsets_db[a] - first.antenna_offsets_db[a] for a in ANTENNAS])
    np.testing.assert_allclose(drift, [-2.0, -2.0, -1.0], atol=0.4)
    # the tags' mean is kept: the common level went to the antennas
    old_tags = np.array([first.tag_offsets_db[t] for t in TAGS])
    new_tags = np.array([again.tag_offsets_db[t] for t in TAGS])
    assert new_tags.mean() == pytest.approx(old_tags.mean())
    res = cal.calibrate_offsets(short, first, folds=3)  # the antennas alone by default
    assert list(res.candidates) == ["refit=antenna,ridge=0"]
    assert res.calibration.tag_offsets_db == first.tag_offsets_db
    assert res.heldout.rmse_db < res.previous_rmse_db - 0.5
    assert res.heldout.rmse_db < res.baseline.rmse_db
    candidates = cal.offsets_candidates(["tag", "channel"])
    assert len(candidates) == 1 + 3 * 3
    res = cal.calibrate_offsets(short, first, folds=3, candidates=candidates)
    assert set(res.candidates) == {f.label for f in candidates}
    assert res.form.label == min(res.candidates, key=res.candidates.__getitem__)
    assert res.nested_rmse_db < res.previous_rmse_db - 0.5
    # a strong ridge keeps the tags where they were; the antennas still take the drift
    stiff = cal.refit_offsets(short, first, cal.OffsetsForm(ridge=1e6))
    stiff_tags = np.array([stiff.tag_offsets_db[t] for t in TAGS])
    np.testing.assert_allclose(stiff_tags, old_tags, atol=0.02)
    assert stiff.antenna_offsets_db[ANTENNAS[0]] - first.antenna_offsets_db[ANTENNAS[0]] < -1.0
    # antennas alone: tags and channels untouched
    alone = cal.refit_offsets(short, first, cal.OffsetsForm(frozenset({"antenna"})))
    assert alone.tag_offsets_db == first.tag_offsets_db
    assert alone.models["r"].channel_offsets_db == first.models["r"].channel_offsets_db


def test_offsets_only_needs_a_previous_model() -> None:
    s = synthetic(6, nx=2, ny=2, reads=1)
    empty = cal.RssiCalibration(
        models={}, antenna_offsets_db={}, tag_offsets_db={}, form=cal.ModelForm()
    )
    with pytest.raises(ValueError, match="no previous RSSI model for reader 'r'"):
        cal.refit_offsets(s, empty)


def test_truncated_fit_undoes_the_flattening_of_a_floor() -> None:
    """Reads below a floor never logged: least squares flattens q, the truncated-Gaussian
    likelihood recovers it."""
    model = RssiModel(p_r_d0_dbm=-55.0, q=3.0, angle_loss=QuadraticLoss(coeff_db_per_deg2=0.0))
    s = synthetic(7, model=model, nx=10, ny=2, reads=4, shadow_db=0.0, noise_db=3.0)
    floor = -70.0
    kept = s.subset(s.rssi_dbm >= floor)
    assert kept.n_reads < 0.9 * s.n_reads
    form = cal.ModelForm("quadratic")
    plain = cal.fit_rssi(kept, form).models["r"]
    trunc = cal.fit_rssi(kept, form, truncation_floor_dbm={"r": floor}).models["r"]
    assert plain.q < 2.8
    assert abs(trunc.q - 3.0) < abs(plain.q - 3.0) / 2
    assert trunc.sigma_db == pytest.approx(3.0, abs=0.4)


def test_phase_offsets_per_antenna_and_channel() -> None:
    rng = np.random.default_rng(8)
    offsets = {(a, f): float(rng.uniform(0, 2 * math.pi)) for a in range(3) for f in CHANNELS}
    s = synthetic(8, phase_offsets=offsets, nx=3, ny=2, reads=2)
    fit = cal.fit_phase_offsets(s, folds=3)
    for (a, f), o in offsets.items():
        got = fit.offsets_rad[ANTENNAS[a]][f]
        assert abs((got - o + math.pi) % (2 * math.pi) - math.pi) < 0.03
    assert fit.fit_rms_rad == pytest.approx(0.05, abs=0.01)
    assert fit.heldout_rms_rad == pytest.approx(0.05, abs=0.015)
    assert fit.heldout_rms_rad < cal.UNIFORM_PHASE_RMS_RAD / 10
    with pytest.raises(ValueError, match="no phase"):
        cal.fit_phase_offsets(synthetic(9, nx=2, ny=2, reads=1))


def test_read_model_recovers_threshold_and_reflection_loss() -> None:
    from rfidloc.core.estimators.uhf_tag_pf import AntennaMount, UhfTagFilter, UhfTagFilterConfig

    mounts = tuple(AntennaMount(azimuth_rad=a) for a in (0.0, math.pi / 2, math.pi))
    truth_cfg = UhfTagFilterConfig(antennas=mounts, tag_threshold_dbm=-10.0, reflection_loss_db=4.0)
    rng = np.random.default_rng(9)
    xy = rng.uniform(-4.0, 4.0, size=(600, 2))
    ant = rng.integers(0, 3, size=600)
    required = UhfTagFilter(truth_cfg, seed=0).required_tx_dbm(xy)[np.arange(600), ant]
    # a power sweep around each attempt's own need: outcomes on both sides of the boundary
    power = np.round(required + rng.uniform(-3.0, 3.0, size=600))
    read = power >= required
    start = truth_cfg.model_copy(update={"tag_threshold_dbm": -13.0, "reflection_loss_db": 0.0})
    fit = cal.fit_read_model(start, xy, ant, power, read)
    assert fit.identifiable and fit.disagreement_share == 0.0
    assert fit.threshold_interval_dbm is not None
    lo, hi = fit.threshold_interval_dbm
    assert lo <= -10.0 <= hi and hi - lo < 1.5
    # the reflection losses that explain the outcomes as well: the truth's among them
    assert 4.0 in fit.reflection_candidates_db and len(fit.reflection_candidates_db) < 8
    assert fit.reflection_loss_db in fit.reflection_candidates_db
    assert fit.power_levels > 2 and fit.attempts == 600 and fit.reads == int(read.sum())
    assert 0.2 < fit.reads / fit.attempts < 0.8
    every = cal.fit_read_model(start, xy, ant, power, np.ones(600, bool))
    assert not every.identifiable and "bounded on one side" in every.reason
    none = cal.fit_read_model(start, xy[:0], ant[:0], power[:0], read[:0])
    assert not none.identifiable and "no read attempts" in none.reason


def test_read_model_likelihood_fits_a_threshold_per_tag_and_the_shared_loss() -> None:
    """Tags of unlike sensitivity (3 dB apart) and noisy outcomes: the probit likelihood with
    a threshold per tag recovers each tag's threshold and the reflection loss they share."""
    from rfidloc.core.estimators.uhf_tag_pf import AntennaMount, UhfTagFilter, UhfTagFilterConfig

    mounts = tuple(AntennaMount(azimuth_rad=a) for a in (0.0, math.pi / 2, math.pi))
    truth_cfg = UhfTagFilterConfig(antennas=mounts, reflection_loss_db=4.0)
    rng = np.random.default_rng(4)
    n = 3000
    xy = rng.uniform(-7.0, 7.0, size=(n, 2))
    ant = rng.integers(0, 3, size=n)
    tag = rng.integers(0, 3, size=n)
    shift = np.array([-3.0, 0.0, 3.0])  # each tag's threshold offset, dB
    required = UhfTagFilter(truth_cfg, seed=0).required_tx_dbm(xy)[np.arange(n), ant]
    power = rng.choice(np.linspace(5.0, 30.0, 9), size=n)
    read = power - required - shift[tag] + rng.normal(0.0, 1.0, n) >= 0.0
    start = truth_cfg.model_copy(update={"reflection_loss_db": 0.0})
    fit = cal.fit_read_model(start, xy, ant, power, read, criterion="likelihood", tag=tag)
    assert fit.identifiable and fit.criterion == "likelihood"
    assert fit.reflection_loss_db is not None and abs(fit.reflection_loss_db - 4.0) <= 1.0
    near = fit.reflection_candidates_db  # a 95 % profile interval: the truth in, 0 dB out
    assert 4.0 in near and 0.0 not in near and len(near) < len(cal.LIKELIHOOD_REFLECTION_LOSSES_DB)
    got = np.array(fit.tag_thresholds_dbm) - truth_cfg.tag_threshold_dbm
    assert np.max(np.abs(got - shift)) < 0.6
    assert fit.tag_threshold_dbm == pytest.approx(truth_cfg.tag_threshold_dbm, abs=0.4)
    assert fit.read_noise_db == pytest.approx(1.0, abs=0.3)


def test_survey_rejects_inconsistent_arrays() -> None:
    s = synthetic(10, nx=2, ny=2, reads=1)
    with pytest.raises(ValueError, match="distance_m"):
        replace(s, distance_m=s.distance_m[:-1])
    with pytest.raises(ValueError, match="rssi_dbm: every value must be finite"):
        replace(s, rssi_dbm=np.where(np.arange(s.n_reads) == 0, np.nan, s.rssi_dbm))
    with pytest.raises(ValueError, match="antenna: indices"):
        replace(s, antennas=ANTENNAS[:1])
    with pytest.raises(ValueError, match="no reads"):
        cal.calibrate(s.subset(np.zeros(s.n_reads, bool)))


def test_without_angles_the_candidates_differ_by_ridge_only() -> None:
    s = synthetic(11, nx=4, ny=2, reads=1)
    on_axis = replace(s.subset(s.antenna == 0), angle_rad=np.zeros(int((s.antenna == 0).sum())))
    res = cal.calibrate(on_axis, folds=3)
    linear = ["quadratic,ridge=0", "quadratic,ridge=1", "quadratic,ridge=10"]
    # the reflector sets are tried on the best linear form, with its ridge
    ridge = min(linear, key=res.candidates.__getitem__).split(",")[1]
    multipath = {f"quadratic+floor,{ridge}", f"quadratic+wall,{ridge}"}
    assert set(res.candidates) == set(linear) | multipath
    assert "angle_loss" not in res.calibration.fitted["r"]
    # one antenna: no antenna term, so no row for what it would be worth
    assert "antenna" not in res.without_group_rmse_db
    assert set(res.without_group_rmse_db) == {"tag", "channel"}


def test_two_readers_get_their_own_model_and_share_the_tag_offsets() -> None:
    s = synthetic(12, nx=5, ny=3, reads=2)
    two = replace(
        s,
        antennas=(("r", 1), ("r", 2), ("s", 1)),
        rssi_dbm=s.rssi_dbm - 3.0 * (s.antenna == 2),
    )
    fit = cal.fit_rssi(two, cal.ModelForm("quadratic"))
    assert set(fit.models) == {"r", "s"}
    # antenna offsets have zero mean within their reader; the rest goes to each level
    assert fit.antenna_offsets_db[("r", 1)] == pytest.approx(0.25, abs=0.3)
    assert fit.antenna_offsets_db[("r", 2)] == pytest.approx(-0.25, abs=0.3)
    # one antenna: its level is the reader's, so its offset is 0 (a stale one is reset)
    assert fit.antenna_offsets_db[("s", 1)] == 0.0
    assert fit.models["r"].p_r_d0_dbm == pytest.approx(-48.0 + 0.75, abs=0.4)
    assert fit.models["s"].p_r_d0_dbm == pytest.approx(-48.0 - 1.5 - 3.0, abs=0.4)
    got_tag = np.array([fit.tag_offsets_db[t] for t in TAGS])
    np.testing.assert_allclose(got_tag, TAG_OFF - TAG_OFF.mean(), atol=0.3)
    assert fit.fitted["s"] == ("q", "angle_loss", "channel_offsets", "tag_offsets")


TWO_RAY = TRUE.model_copy(
    update={
        "reflectors": (
            Reflector(
                distance_m=0.6,
                normal_elevation_deg=-90.0,
                reflection_coeff=0.5,
                reflection_phase_rad=2.5,
            ),
        )
    }
)


def test_multipath_form_recovers_a_floor_reflector_and_beats_log_distance_held_out() -> None:
    """Reads from a two-ray world (a floor 0.6 m below antenna and tags, |Gamma| 0.5): the
    floor form finds the plane and the coefficient, and predicts new positions better than
    the log-distance form, which cannot follow the fading."""
    s = synthetic(7, model=TWO_RAY, nx=8, ny=4, reads=1, shadow_db=0.3, noise_db=0.3)
    floor = cal.ModelForm("quadratic", reflectors=("floor",))
    fit = cal.fit_rssi(s, floor)
    (refl,) = fit.models["r"].reflectors
    assert refl.distance_m == pytest.approx(0.6, abs=0.03)
    assert refl.normal_elevation_deg == -90.0
    assert refl.reflection_coeff == pytest.approx(0.5, abs=0.07)
    assert math.cos(refl.reflection_phase_rad - 2.5) > math.cos(0.3)
    assert "reflectors" in fit.fitted["r"]
    # the one model definition predicts: the fitted reflectors go through mean_rss_dbm
    i = 11
    m = fit.models["r"]
    expected = m.mean_rss_dbm(
        s.distance_m[i],
        s.angle_rad[i],
        antenna_offset_db=fit.antenna_offsets_db[ANTENNAS[s.antenna[i]]],
        tag_offset_db=fit.tag_offsets_db[TAGS[s.tag[i]]],
        channel_mhz=s.channel_mhz[i],
    )
    assert fit.predict(s)[i] == pytest.approx(float(expected))
    res = cal.calibrate(s, candidates=[cal.ModelForm("quadratic"), floor], folds=4)
    assert res.calibration.form == floor
    linear = res.candidates[cal.ModelForm("quadratic").label]
    assert res.candidates[floor.label] < linear - 0.3
    assert res.nested_rmse_db < 0.6  # the noise about the mean is 0.42 dB


def test_multipath_form_on_reads_without_multipath_stays_near_log_distance() -> None:
    """Without a reflector in the world the fitted reflection is weak and the held-out
    error no better than the log-distance form's by more than noise."""
    s = synthetic(8, nx=6, ny=4, reads=1)
    floor = cal.ModelForm("quadratic", reflectors=("floor",))
    res = cal.calibrate(s, candidates=[cal.ModelForm("quadratic"), floor], folds=4)
    linear = res.candidates[cal.ModelForm("quadratic").label]
    assert abs(res.candidates[floor.label] - linear) < 0.1
    fit = cal.fit_rssi(s, floor)
    assert fit.models["r"].reflectors[0].reflection_coeff < 0.15


TAG_ANGLE_SLOPE_DB = np.array([4.0, -4.0, 2.0, -2.0])  # per tag, dB of own loss at 60 deg


def _with_tag_angle_losses(s: cal.Survey) -> cal.Survey:
    """The same reads with each tag's own angle loss ``a_t |phi| / 60 deg`` subtracted
    (zero mean over the tags, so the common ``L_D`` is the truth's)."""
    own = TAG_ANGLE_SLOPE_DB[s.tag] * np.abs(np.degrees(s.angle_rad)) / 60.0
    return replace(s, rssi_dbm=s.rssi_dbm - own)


def test_per_tag_angle_loss_is_recovered_and_chosen_by_held_out_error() -> None:
    """Tags whose RSSI falls off boresight by different amounts (their own pattern or
    orientation): the per-tag angle loss recovers each tag's deviation (zero mean over the
    tags) and predicts held-out positions better; the calibration's choice finds it."""
    s = _with_tag_angle_losses(synthetic(21, nx=6, ny=4, reads=1))
    form = cal.ModelForm("quadratic", tag_angle_step_deg=20.0, tag_angle_ridge=0.0)
    fit = cal.fit_rssi(s, form)
    assert "tag_angle_loss" in fit.fitted["r"]
    at = math.radians(40.0)
    got = np.array([float(fit.tag_angle_loss[t].loss_db(at)) for t in TAGS])
    np.testing.assert_allclose(got, TAG_ANGLE_SLOPE_DB * 40.0 / 60.0, atol=0.35)
    assert abs(got.mean()) < 1e-6
    # the prediction subtracts each tag's own loss
    i = int(np.argmax(np.abs(s.angle_rad)))
    plain = replace(fit, tag_angle_loss={})
    own = float(fit.tag_angle_loss[TAGS[s.tag[i]]].loss_db(s.angle_rad[i]))
    assert fit.predict(s)[i] == pytest.approx(plain.predict(s)[i] - own)
    res = cal.calibrate(
        s, candidates=[cal.ModelForm("quadratic")], folds=4, tag_angle=((20.0, 0.1),)
    )
    assert res.calibration.form.tag_angle_step_deg == 20.0
    assert res.without_group_rmse_db["tag_angle"] > res.heldout.rmse_db + 0.2
    assert res.nested_rmse_db < 1.0  # the noise about the mean is 0.78 dB


def test_signed_per_tag_angle_loss_recovers_one_sided_losses() -> None:
    """Tags losing power on one side of boresight only (a tag shadowed by its neighbours on
    that side): the signed table recovers each side's loss, which a table in ``|phi|``
    splits between the two sides, and the calibration's choice prefers it."""
    s = synthetic(23, nx=6, ny=4, reads=1)
    deg = np.degrees(s.angle_rad)
    own = TAG_ANGLE_SLOPE_DB[s.tag] * np.clip(deg, 0.0, None) / 60.0  # positive phi only
    s = replace(s, rssi_dbm=s.rssi_dbm - own)
    signed = cal.ModelForm(
        "quadratic", tag_angle_step_deg=20.0, tag_angle_ridge=0.0, tag_angle_symmetric=False
    )
    fit = cal.fit_rssi(s, signed)
    assert "signed" in signed.label
    at = math.radians(40.0)
    plus = np.array([float(fit.tag_angle_loss[t].loss_db(at)) for t in TAGS])
    minus = np.array([float(fit.tag_angle_loss[t].loss_db(-at)) for t in TAGS])
    np.testing.assert_allclose(plus, TAG_ANGLE_SLOPE_DB * 40.0 / 60.0, atol=0.35)
    np.testing.assert_allclose(minus, 0.0, atol=0.35)
    assert not fit.tag_angle_loss[TAGS[0]].symmetric
    even = cal.fit_rssi(s, replace(signed, tag_angle_symmetric=True))
    assert float(even.tag_angle_loss[TAGS[0]].loss_db(-at)) > 0.5  # it leaks to -phi
    res = cal.calibrate(
        s,
        candidates=[cal.ModelForm("quadratic")],
        folds=4,
        tag_angle=cal.TAG_ANGLE_FORMS,
    )
    assert not res.calibration.form.tag_angle_symmetric
    sym = cal.calibrate(
        s,
        candidates=[cal.ModelForm("quadratic")],
        folds=4,
        tag_angle=cal.SYMMETRIC_TAG_ANGLE_FORMS,
    )
    assert res.heldout.rmse_db < sym.heldout.rmse_db - 0.05


def test_reflectors_are_tried_on_the_best_per_tag_form_of_each_side() -> None:
    """The planes go on the best per-tag form and on the best of the other side (``|phi|``
    or signed), not on the first alone; with the ``|phi|`` tables only, on one form."""
    s = synthetic(24, nx=4, ny=3, reads=1)
    own = TAG_ANGLE_SLOPE_DB[s.tag] * np.clip(np.degrees(s.angle_rad), 0.0, None) / 60.0
    s = replace(s, rssi_dbm=s.rssi_dbm - own)
    quadratic = [cal.ModelForm("quadratic")]
    floor: list[tuple[cal.ReflectorKind, ...]] = [("floor",)]
    res = cal.calibrate(
        s, candidates=quadratic, folds=3, multipath=floor, tag_angle=cal.TAG_ANGLE_FORMS,
        measure=False,
    )  # fmt: skip
    with_floor = [k for k in res.candidates if k.endswith("+floor,ridge=0")]
    assert len(with_floor) == 2
    assert sum("signed" in k for k in with_floor) == 1
    sym = cal.calibrate(
        s, candidates=quadratic, folds=3, multipath=floor,
        tag_angle=cal.SYMMETRIC_TAG_ANGLE_FORMS, measure=False,
    )  # fmt: skip
    assert len([k for k in sym.candidates if "+floor" in k]) == 1


def test_per_tag_angle_loss_on_tags_alike_stays_near_zero() -> None:
    """Without per-tag patterns in the world the fitted deviations stay within noise, and
    without the tag group (or with one tag) there is no per-tag term."""
    s = synthetic(22, nx=6, ny=4, reads=1)
    fit = cal.fit_rssi(s, cal.ModelForm("quadratic", tag_angle_step_deg=20.0))
    for t in TAGS:
        assert np.max(np.abs(fit.tag_angle_loss[t].loss_db_values)) < 0.5
    no_tags = cal.ModelForm("quadratic", tag_angle_step_deg=20.0).without("tag")
    assert cal.fit_rssi(s, no_tags).tag_angle_loss == {}
    one = s.subset(s.tag == 0)
    per_tag = cal.ModelForm("quadratic", tag_angle_step_deg=20.0)
    assert cal.fit_rssi(one, per_tag).tag_angle_loss == {}


def test_reflector_stage_first_chooses_the_forms_with_the_plane_in_the_model() -> None:
    """``first``: every candidate carries the first reflector set, the others and none are
    tried in its place last; on two-ray reads the floor stays, and the nested figure (the
    choice remade inside each outer fold) is scored with it."""
    s = synthetic(7, model=TWO_RAY, nx=6, ny=3, reads=1, shadow_db=0.3, noise_db=0.3)
    forms = [cal.ModelForm("quadratic"), cal.ModelForm("piecewise", flat_half_width_deg=30.0)]
    res = cal.calibrate(
        s, candidates=forms, folds=3, multipath=[("floor",), ("wall",)], reflector_stage="first"
    )
    with_floor = {replace(f, reflectors=("floor",)).label for f in forms}
    assert with_floor <= set(res.candidates)
    # a form without the plane is scored only as the best one's alternative
    assert forms[1].label not in res.candidates or res.calibration.form.angle == "piecewise"
    best = res.calibration.form
    # the last stage: the best form with the wall instead, and with no plane
    assert replace(best, reflectors=("wall",)).label in res.candidates
    assert replace(best, reflectors=()).label in res.candidates
    assert best.reflectors == ("floor",)
    assert res.candidates[best.label] < res.candidates[replace(best, reflectors=()).label] - 0.3
    assert res.nested_rmse_db < 0.7
    # without a plane in the world, dropping it stays within noise of keeping it
    plain = synthetic(8, nx=5, ny=3, reads=1)
    res0 = cal.calibrate(
        plain, candidates=forms[:1], folds=3, multipath=[("floor",)], reflector_stage="first"
    )
    top = res0.calibration.form
    assert abs(res0.candidates[replace(top, reflectors=()).label] - res0.candidates[
        replace(top, reflectors=("floor",)).label]) < 0.1  # fmt: skip


def test_stack_weights_lie_on_the_simplex_and_average_independent_errors() -> None:
    """Two predictions with independent errors of equal size get about half each, and their
    combination beats either; a prediction that is only worse gets no weight."""
    rng = np.random.default_rng(3)
    y = rng.normal(-60.0, 4.0, 4000)
    a = y + rng.normal(0.0, 1.0, y.size)
    b = y + rng.normal(0.0, 1.0, y.size)
    worse = a + rng.normal(0.0, 2.0, y.size)
    count = rng.integers(1, 4, y.size).astype(float)
    w = cal.stack_weights(y, count, np.column_stack([a, b, worse]))
    assert np.all(w >= 0.0) and w.sum() == pytest.approx(1.0)
    assert w[0] == pytest.approx(0.5, abs=0.05) and w[1] == pytest.approx(0.5, abs=0.05)
    assert w[2] < 0.02

    def err(p: np.ndarray) -> float:
        return float(np.sqrt(np.average((y - p) ** 2, weights=count)))

    assert err(np.column_stack([a, b, worse]) @ w) < 0.8 * min(err(a), err(b))
    # a row a candidate could not predict (NaN) is left out, not propagated
    pa = np.column_stack([a, b])
    pa[0, 1] = np.nan
    assert np.all(np.isfinite(cal.stack_weights(y, count, pa)))


def test_stacking_is_nested_and_writes_the_best_single_form() -> None:
    """``selection="stack"``: the weights are fitted inside each outer training set; the
    nested error of the single best form is the same as ``best``'s, the stacked one is
    within noise of it or better, and the model written is the best form."""
    s = synthetic(4, nx=6, ny=3, reads=1)
    forms = [
        cal.ModelForm("quadratic"),
        cal.ModelForm("tabulated", step_deg=20.0),
        cal.ModelForm("quadratic", ridge=10.0),
    ]
    best = cal.calibrate(s, candidates=forms, folds=3)
    stack = cal.calibrate(s, candidates=forms, folds=3, selection="stack")
    assert stack.nested_best_rmse_db == pytest.approx(best.nested_rmse_db)
    assert best.nested_best_rmse_db == pytest.approx(best.nested_rmse_db)
    assert stack.calibration.form == best.calibration.form
    assert sum(stack.stack_weights.values()) == pytest.approx(1.0)
    assert set(stack.stack_weights) <= set(stack.candidates)
    assert stack.nested_rmse_db < best.nested_rmse_db + 0.05
    assert stack.stack_rmse_db <= min(stack.candidates.values()) + 1e-4
    assert stack.nested_prediction is not None and np.all(np.isfinite(stack.nested_prediction))
    assert np.isnan(best.stack_rmse_db) and best.stack_weights == {}


def test_stacked_nested_prediction_of_a_fold_ignores_that_folds_reads() -> None:
    """Honest nesting: changing the RSSI of one outer fold's reads leaves the stacked
    nested prediction of those reads unchanged (weights and forms come from the others)."""
    s = synthetic(5, nx=6, ny=3, reads=1)
    forms = [cal.ModelForm("quadratic"), cal.ModelForm("tabulated", step_deg=20.0)]
    out = cal.position_folds(s.position, 3, "blocks") == 0
    noisy = replace(s, rssi_dbm=s.rssi_dbm + out * np.random.default_rng(0).normal(0, 3, s.n_reads))
    a = cal.calibrate(s, candidates=forms, folds=3, selection="stack")
    b = cal.calibrate(noisy, candidates=forms, folds=3, selection="stack")
    assert a.nested_prediction is not None and b.nested_prediction is not None
    np.testing.assert_allclose(a.nested_prediction[out], b.nested_prediction[out], atol=1e-9)
    assert not np.allclose(a.nested_prediction[~out], b.nested_prediction[~out])
