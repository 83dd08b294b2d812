"""The geometry terms of the RSSI model on synthetic reads drawn from known geometry: the
tag's dipole pattern (``TagPattern``, its axis and scale) and each antenna's boresight
offset are recovered by the calibration, chosen by k-fold only when the reads carry them,
written to the site and applied by ``fixed_tag``; a site without them is unchanged."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfidloc.core import calibration as cal
from rfidloc.core.pathloss import (
    QuadraticLoss,
    RssiModel,
    TagPattern,
    dipole_two_way_loss_db,
    polar_from_antenna,
    tag_bearing_rad,
)
from rfidloc.sites import Site

SIDE_M = 2.0
CORNERS = ((0.0, SIDE_M), (SIDE_M, SIDE_M), (SIDE_M, 0.0), (0.0, 0.0))
STATED = tuple(math.atan2(SIDE_M / 2 - y, SIDE_M / 2 - x) for x, y in CORNERS)
TRUE_AIM_DEG = (12.0, 0.0, -8.0, 5.0)
TRUE = RssiModel(p_r_d0_dbm=-50.0, q=2.2, angle_loss=QuadraticLoss(coeff_db_per_deg2=3e-3))
PATTERN = TagPattern(yaw_deg=30.0, scale=0.6)
EPC = "30AA00000000000000000001"


def _survey(
    seed: int, pattern: TagPattern | None, aim_deg: tuple[float, ...], n: int = 7
) -> cal.Survey:
    """One tag on an n x n grid inside the square, four corner antenna, two channels, three
    reads each; the antennas truly aimed ``aim_deg`` off the stated aim (at the centre)."""
    rng = np.random.default_rng(seed)
    grid = np.linspace(0.25, SIDE_M - 0.25, n)
    xy = np.array([(gx, gy) for gx in grid for gy in grid])
    d_: list[np.ndarray] = []
    phi_: list[np.ndarray] = []
    b_: list[np.ndarray] = []
    mean_: list[np.ndarray] = []
    ant_: list[np.ndarray] = []
    pos_: list[np.ndarray] = []
    for i, (ax, ay) in enumerate(CORNERS):
        d, phi = polar_from_antenna(xy, (ax, ay), STATED[i])
        _, phi_true = polar_from_antenna(xy, (ax, ay), STATED[i] + math.radians(aim_deg[i]))
        b = tag_bearing_rad(xy, (ax, ay))
        mean = TRUE.mean_rss_dbm(d, phi_true) + rng.normal(0.0, 0.3, d.size)
        if pattern is not None:
            mean -= pattern.loss_db(b)
        for arr, v in ((d_, d), (phi_, phi), (b_, b), (mean_, mean)):
            arr.append(v)
        ant_.append(np.full(d.size, i))
        pos_.append(np.arange(d.size))
    reps = 6  # two channels, three reads each
    rssi = np.repeat(np.concatenate(mean_), reps)
    return cal.Survey(
        distance_m=np.repeat(np.concatenate(d_), reps),
        angle_rad=np.repeat(np.concatenate(phi_), reps),
        antenna=np.repeat(np.concatenate(ant_), reps).astype(np.int64),
        tag=np.zeros(rssi.size, np.int64),
        channel_mhz=np.tile(np.repeat([903.0, 915.0], 3), rssi.size // reps),
        rssi_dbm=rssi + rng.normal(0.0, 0.5, rssi.size),
        position=np.repeat(np.concatenate(pos_), reps).astype(np.int64),
        antennas=tuple(("r1", p) for p in (1, 2, 3, 4)),
        tags=(EPC,),
        tag_bearing_rad=np.repeat(np.concatenate(b_), reps),
    )


def test_dipole_pattern_is_the_half_wave_dipole_counted_twice() -> None:
    a = np.radians([90.0, 60.0, 45.0, 0.0, 180.0, 120.0])
    loss = dipole_two_way_loss_db(a, max_loss_db=20.0)
    one_way_45 = -10 * math.log10((math.cos(math.pi / 2 * math.cos(math.pi / 4)) / 0.5**0.5) ** 2)
    assert loss[0] == pytest.approx(0.0, abs=1e-12)  # broadside: no loss
    assert loss[2] == pytest.approx(2 * one_way_45)  # twice the one-way loss
    assert loss[3] == loss[4] == 20.0  # the axis' null, capped
    assert loss[1] == pytest.approx(loss[5])  # symmetric about broadside
    p = TagPattern(yaw_deg=30.0, scale=0.5)
    assert float(p.loss_db(math.radians(210.0))) == 10.0  # along the axis, either way
    assert float(p.loss_db(math.radians(120.0))) == pytest.approx(0.0, abs=1e-12)


def test_calibration_recovers_the_tag_axis_and_the_antennas_aim() -> None:
    s = _survey(0, PATTERN, TRUE_AIM_DEG)
    fit = cal.fit_rssi(s, cal.ModelForm("quadratic", tag_pattern=True, antenna_yaw=True))
    got = [fit.boresight_offsets_deg[("r1", p)] for p in (1, 2, 3, 4)]
    # offsets of the aim are found relative to one another up to the grid's 1.25 deg
    np.testing.assert_allclose(got, TRUE_AIM_DEG, atol=3.0)
    pattern = fit.tag_patterns[EPC]
    assert abs((pattern.yaw_deg - PATTERN.yaw_deg + 90.0) % 180.0 - 90.0) <= 3.0
    assert pattern.scale == pytest.approx(PATTERN.scale, abs=0.1)
    # without either in the reads, the fit finds neither
    flat = cal.fit_rssi(
        _survey(1, None, (0.0,) * 4),
        cal.ModelForm("quadratic", tag_pattern=True, antenna_yaw=True),
    )
    assert max(abs(v) for v in flat.boresight_offsets_deg.values()) <= 3.0
    assert flat.tag_patterns[EPC].scale < 0.1


def test_kfold_chooses_the_geometry_terms_when_the_reads_carry_them() -> None:
    res = cal.calibrate(
        _survey(2, PATTERN, TRUE_AIM_DEG, n=6),
        candidates=[cal.ModelForm("quadratic")],
        geometry=cal.GEOMETRY_FORMS,
        folds=3,
    )
    assert res.calibration.form.tag_pattern and res.calibration.form.antenna_yaw
    plain = res.candidates["quadratic,ridge=0"]
    assert res.candidates[res.calibration.form.label] < 0.5 * plain
    assert res.nested_rmse_db < 0.5 * plain


def test_geometry_forms_need_what_identifies_them() -> None:
    s = _survey(3, None, (0.0,) * 4, n=3)
    assert cal._identifiable_geometry(s, cal.GEOMETRY_FORMS) == list(cal.GEOMETRY_FORMS)
    no_bearing = cal.Survey(**{**s.__dict__, "tag_bearing_rad": None})
    assert cal._identifiable_geometry(no_bearing, cal.GEOMETRY_FORMS) == [("antenna_yaw",)]
    # one antenna of fixed heading: the direction at the tag is a function of phi
    one = s.subset(s.antenna == 0)
    assert cal._identifiable_geometry(one, cal.GEOMETRY_FORMS) == [("antenna_yaw",)]
    # candidates given, no geometry forms asked: nothing of them in the calibration
    res = cal.calibrate(s, candidates=[cal.ModelForm("quadratic")], folds=3)
    assert not res.calibration.boresight_offsets_deg and not res.calibration.tag_patterns


def _site(**antenna: float) -> Site:
    return Site.model_validate(
        {
            "v": 1,
            "name": "square",
            "readers": [
                {
                    "id": "r1",
                    "band": "uhf",
                    "antennas": [
                        {"port": i + 1, "pose": {"x": x, "y": y, "theta": STATED[i]}, **antenna}
                        for i, (x, y) in enumerate(CORNERS)
                    ],
                }
            ],
            "tags": [{"epc": EPC, "estimator": {"kind": "fixed_tag"}}],
        }
    )


def _fixed_tag_config(site: Site) -> object:
    from rfidloc.estimation import resolve_site

    spec = next(s for s in resolve_site(site) if s.kind == "fixed_tag" and s.variant == "faithful")
    return spec.config


def test_the_site_carries_them_and_fixed_tag_applies_them() -> None:
    from rfidloc.calibrate import merged_site, previous_calibration
    from rfidloc.core.estimators.fixed_tag import FixedTagConfig, _model_means

    site = _site()
    plain = _fixed_tag_config(site)
    assert isinstance(plain, FixedTagConfig)
    # defaults: the stated aim, no pattern (the faithful model unchanged)
    assert plain.tag_pattern is None
    assert [a.boresight_rad for a in plain.antennas] == list(STATED)
    fitted = cal.RssiCalibration(
        models={"r1": TRUE},
        antenna_offsets_db={},
        tag_offsets_db={},
        form=cal.ModelForm(),
        boresight_offsets_deg={("r1", 1): 10.0},
        tag_patterns={EPC: PATTERN},
    )
    once = merged_site(_site(boresight_offset_deg=5.0), fitted)
    assert [a.boresight_offset_deg for a in once.readers[0].antennas] == [15.0, 5.0, 5.0, 5.0]
    assert once.tag_patterns == {EPC: PATTERN}
    assert previous_calibration(once).tag_patterns == {EPC: PATTERN}
    config = _fixed_tag_config(once)
    assert isinstance(config, FixedTagConfig)
    assert config.tag_pattern == PATTERN
    assert config.antennas[0].boresight_rad == pytest.approx(STATED[0] + math.radians(15.0))
    # eq. 1 with the pattern: the pattern's loss towards each antenna subtracted
    xy = np.array([[0.6, 1.1], [1.5, 0.4]])
    base = config.model_copy(update={"tag_pattern": None})
    diff = _model_means(base, xy) - _model_means(config, xy)
    want = np.column_stack(
        [PATTERN.loss_db(tag_bearing_rad(xy, (a.x, a.y))) for a in config.antennas]
    )
    np.testing.assert_allclose(diff, want)
    assert np.all(want > 0)


def test_map_match_power_maps_take_an_object_tags_pattern_in_the_object_frame() -> None:
    from rfidloc.core.estimators.map_match import MapMatchConfig, tag_powers

    tags = ((0.0, 0.0), (0.3, 0.0), (0.0, 0.3))
    plain = MapMatchConfig(tags_xy=tags)
    own = TagPattern(yaw_deg=0.0, scale=1.0)  # tag 2's axis along the object's x axis
    with_pattern = plain.model_copy(update={"tag_patterns": (None, own, None)})
    d, phi, theta = np.array([1.5]), np.array([0.2]), np.array([0.0, math.pi / 2])
    a = tag_powers(plain.geometry(), d, phi, theta)
    b = tag_powers(with_pattern.geometry(), d, phi, theta)
    np.testing.assert_array_equal(a[[0, 2]], b[[0, 2]])  # the other tags unchanged
    loss = a[1] - b[1]
    # heading 0: the axis points nearly at the antenna (a deep loss); turned 90 deg, broadside
    assert loss[0] > 10.0 and loss[1] < 3.0
    px, py = 1.5 * math.cos(0.2), 1.5 * math.sin(0.2)
    assert loss[0] == pytest.approx(float(own.loss_db(math.atan2(-py, -(px + 0.3)))))
    turned = math.atan2(-(py + 0.3), -px) - math.pi / 2
    assert loss[1] == pytest.approx(float(own.loss_db(turned)))


def test_an_object_tags_pattern_reaches_map_match_and_calibrate_does_not_write_it() -> None:
    from pathlib import Path

    from rfidloc.calibrate import merged_site
    from rfidloc.core.estimators.map_match import MapMatchConfig
    from rfidloc.estimation import resolve_site
    from rfidloc.sites import load_site

    root = Path(__file__).resolve().parents[2]
    site = load_site(root / "examples" / "sites" / "map-match.yaml")
    obj = site.objects[0]
    epc = obj.tags[1].epc
    doc = site.model_dump(mode="json")
    doc["tag_patterns"] = {epc: PATTERN.model_dump(mode="json")}
    declared = Site.model_validate(doc)
    configs = [s.config for s in resolve_site(declared) if s.kind == "map_match"]
    assert configs
    for c in configs:
        assert isinstance(c, MapMatchConfig)
        assert c.tag_patterns == (None, PATTERN, *[None] * (len(obj.tags) - 2))
    plain = [s.config for s in resolve_site(site) if s.kind == "map_match"]
    assert all(isinstance(c, MapMatchConfig) and c.tag_patterns is None for c in plain)
    fitted = cal.RssiCalibration(
        models={}, antenna_offsets_db={}, tag_offsets_db={}, form=cal.ModelForm(),
        tag_patterns={epc: TagPattern(yaw_deg=10.0)},
    )  # fmt: skip
    assert merged_site(declared, fitted).tag_patterns == {epc: PATTERN}  # a world yaw: not written
