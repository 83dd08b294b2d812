"""Residual fields (core.residual_field) and fixed_tag's residual_field variant, on a
synthetic survey whose model error is a smooth field plus a nugget."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfidloc.core.estimators.fixed_tag import (
    FixedAntenna,
    FixedTagConfig,
    FixedTagLocaliser,
    localise,
    observe,
)
from rfidloc.core.pathloss import QuadraticLoss, RssiModel
from rfidloc.core.residual_field import ResidualField, cell_means, fit_fields, fit_hyperparameters

SIDE = 2.1
SPACING = 0.3
LENGTH, SIGNAL, NUGGET, WITHIN = 0.6, 9.0, 1.0, 1.0  # m, dB^2, dB^2, dB^2 (one read)
MODEL = RssiModel(
    p_r_d0_dbm=-50.0,
    q=2.2,
    angle_loss=QuadraticLoss(coeff_db_per_deg2=5e-4),
    sigma_db=math.sqrt(SIGNAL + NUGGET + WITHIN),  # the model's error at a new position
)


def _config(**extra: object) -> FixedTagConfig:
    xy = [(0.0, 0.0), (SIDE, 0.0), (SIDE, SIDE), (0.0, SIDE)]
    antennas = tuple(
        FixedAntenna(
            reader="r",
            port=i + 1,
            x=x,
            y=y,
            boresight_rad=math.atan2(SIDE / 2 - y, SIDE / 2 - x),
        )
        for i, (x, y) in enumerate(xy)
    )
    doc: dict[str, object] = {
        "antennas": antennas,
        "models": {"r": MODEL},
        "bounds": (0.0, 0.0, SIDE, SIDE),
        "kernel": "numpy",
    } | extra
    return FixedTagConfig.model_validate(doc)


def _survey_points() -> np.ndarray:
    g = SPACING * np.arange(1, 7)
    xx, yy = np.meshgrid(g, g, indexing="ij")
    return np.column_stack([xx.ravel(), yy.ravel()])


def _smooth_field(pts: np.ndarray, n_fields: int, rng: np.random.Generator) -> np.ndarray:
    """``n_fields`` draws of eq. 1's smooth part plus nugget at ``pts``, (n_fields, n)."""
    d2 = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
    k = SIGNAL * np.exp(-0.5 * d2 / LENGTH**2) + 1e-9 * np.eye(len(pts))
    low = np.linalg.cholesky(k)
    smooth = (low @ rng.standard_normal((len(pts), n_fields))).T
    return smooth + math.sqrt(NUGGET) * rng.standard_normal(smooth.shape)


def _means(config: FixedTagConfig, pts: np.ndarray) -> np.ndarray:
    """The model's mean RSSI (eq. 1) of each antenna at ``pts``, (n, n_antennas)."""
    from rfidloc.core.estimators.fixed_tag import _model_means

    return _model_means(config, pts)


def test_marginal_likelihood_recovers_the_length_scale_and_the_share() -> None:
    pts = _survey_points()
    y = _smooth_field(pts, 8, np.random.default_rng(3))
    y[0] *= 2.0  # one antenna fits worse: its own variance, the same shape
    ell, share, taus, gain = fit_hyperparameters([(pts, v) for v in y])
    assert 0.5 * LENGTH < ell < 2.0 * LENGTH
    assert 0.6 < share < 1.0  # the truth: 9 / 10
    assert 0.3 * (SIGNAL + NUGGET) < np.median(taus) < 3.0 * (SIGNAL + NUGGET)
    assert taus[0] > 2.0 * np.median(taus[1:])
    assert gain > 10.0
    # white residuals: no smooth part beats the nugget by much
    white = np.random.default_rng(4).standard_normal((8, len(pts)))
    _, share_w, _, gain_w = fit_hyperparameters([(pts, v) for v in white])
    assert share_w < 0.3 and 0.0 <= gain_w < 3.0


def test_the_field_predicts_its_points_and_falls_back_to_its_mean_far_away() -> None:
    pts = _survey_points()
    y = _smooth_field(pts, 1, np.random.default_rng(5))[0]
    (field,), _ = fit_fields([(pts, y)])
    assert field is not None
    m, v = field.predict(pts)
    assert np.corrcoef(m, y)[0, 1] > 0.9
    assert np.all(v < field.variance_db2)
    far_m, far_v = field.predict([[50.0, 50.0]])
    assert far_m[0] == pytest.approx(field.mean_db)
    assert far_v[0] == pytest.approx(field.variance_db2)
    assert field.variance_ratio([[50.0, 50.0]])[0] == pytest.approx(1.0)
    again = ResidualField.model_validate(field.model_dump(mode="json"))
    assert np.array_equal(again.predict(pts)[0], m)


def test_cell_means_average_each_cell_of_each_group() -> None:
    xy = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    groups = cell_means(xy, [0, 0, 0, 1], [7, 7, 8, 7], [1.0, 3.0, 5.0, -1.0])
    (p0, m0), (p1, m1) = groups
    assert m0.tolist() == [2.0, 5.0] and p0.tolist() == [[0.0, 0.0], [1.0, 0.0]]
    assert m1.tolist() == [-1.0] and p1.tolist() == [[0.0, 0.0]]


def test_a_smooth_model_error_is_localised_better_with_the_field() -> None:
    """Leave one surveyed point out: the field fitted on the others (the model's residuals
    there), then the point localised from its reads with and without it."""
    rng = np.random.default_rng(11)
    pts = _survey_points()
    plain = _config()
    error = _smooth_field(pts, len(plain.antennas), rng).T  # (n_points, n_antennas)
    n_reads = 30
    truth_means = _means(plain, pts) + error
    reads = truth_means[:, :, None] + math.sqrt(WITHIN) * rng.standard_normal(
        (*truth_means.shape, n_reads)
    )
    resid = reads.mean(axis=2) - _means(plain, pts)  # what a calibration leaves
    ant = np.repeat(np.arange(len(plain.antennas)), n_reads)
    errs: dict[str, list[float]] = {"faithful": [], "field": [], "field_unused": []}
    for j in range(0, len(pts), 3):  # every third point: quick
        train = np.arange(len(pts)) != j
        fields, _ = fit_fields([(pts[train], resid[train, a]) for a in range(resid.shape[1])])
        with_fields = tuple(
            a.model_copy(update={"residual_field": f})
            for a, f in zip(plain.antennas, fields, strict=True)
        )
        configs = {
            "faithful": plain,
            "field": _config(antennas=with_fields, residual_field=True),
            "field_unused": _config(antennas=with_fields),
        }
        for name, config in configs.items():
            est = localise(config, observe(config, ant, reads[j].ravel()))
            errs[name].append(math.hypot(est.x - pts[j, 0], est.y - pts[j, 1]))
    med = {k: float(np.median(v)) for k, v in errs.items()}
    assert med["field"] < 0.75 * med["faithful"]
    assert errs["field_unused"] == errs["faithful"]  # a field is used only when asked for


def test_the_variant_without_fields_is_the_faithful_localiser() -> None:
    rng = np.random.default_rng(2)
    plain = _config()
    truth = _means(plain, np.array([[0.8, 1.3]]))[0]
    ant = np.repeat(np.arange(4), 20)
    rssi = np.repeat(truth, 20) + rng.standard_normal(80)
    a = localise(plain, observe(plain, ant, rssi))
    b = localise(_config(residual_field=True), observe(plain, ant, rssi))
    assert (a.x, a.y, a.status) == (b.x, b.y, b.status)
    assert np.array_equal(a.cov, b.cov)


def test_a_localiser_keeps_the_fields_variance_ratio_and_gives_the_uncached_estimate() -> None:
    rng = np.random.default_rng(8)
    pts = _survey_points()
    plain = _config()
    resid = _smooth_field(pts, len(plain.antennas), rng).T
    fields, _ = fit_fields([(pts, resid[:, a]) for a in range(resid.shape[1])])
    antennas = tuple(
        a.model_copy(update={"residual_field": f})
        for a, f in zip(plain.antennas, fields, strict=True)
    )
    config = _config(antennas=antennas, residual_field=True)
    loc = FixedTagLocaliser(config)
    for xy in ([0.7, 1.1], [1.5, 0.4]):
        mean = _means(config, np.array([xy]))[0]
        ant = np.repeat(np.arange(4), 20)
        rssi = np.repeat(mean, 20) + rng.standard_normal(80)
        cached = loc.update(ant, rssi)
        alone = localise(config, observe(config, ant, rssi))
        assert math.hypot(cached.x - alone.x, cached.y - alone.y) < 1e-9
        np.testing.assert_allclose(cached.cov, alone.cov, rtol=1e-9, atol=1e-12)
        assert cached.status is alone.status


def test_a_calibration_gives_each_fixed_antenna_its_field_and_too_few_points_none() -> None:
    from rfidloc.core import calibration as cal

    rng = np.random.default_rng(6)
    pts = _survey_points()
    plain = _config()
    truth = _means(plain, pts) + _smooth_field(pts, 4, rng).T  # (n_points, n_antennas)
    n = 10
    pos = np.repeat(np.arange(len(pts)), 4 * n)
    ant = np.tile(np.repeat(np.arange(4), n), len(pts))
    rssi = truth[pos, ant] + rng.standard_normal(pos.size)
    txy = pts[pos]
    axy = np.array([[a.x, a.y] for a in plain.antennas])[ant]
    bore = np.array([a.boresight_rad for a in plain.antennas])[ant]
    rel = txy - axy
    survey = cal.Survey(
        distance_m=np.hypot(rel[:, 0], rel[:, 1]),
        angle_rad=np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - bore))),
        antenna=ant,
        tag=np.zeros(pos.size, np.int64),
        channel_mhz=np.full(pos.size, np.nan),
        rssi_dbm=rssi,
        position=pos,
        antennas=tuple(("r", a.port) for a in plain.antennas),
        tags=("t",),
        tag_xy=txy,
    )
    fit = cal.fit_rssi(survey, cal.default_candidates()[0])
    fields, gain = cal.residual_fields(fit, survey, [("r", 1), ("r", 2), ("r", 3)])
    assert sorted(fields) == [("r", 1), ("r", 2), ("r", 3)]  # port 4 not asked for
    assert all(len(f.points) == len(pts) for f in fields.values())
    assert gain > 5.0 and 0.3 * LENGTH < fields[("r", 1)].length_scale_m < 3.0 * LENGTH
    two = survey.subset(survey.position < 2)
    assert cal.residual_fields(fit, two, survey.antennas) == ({}, 0.0)
