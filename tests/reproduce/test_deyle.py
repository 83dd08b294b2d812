"""Deyle Table I reproduction: rows from the shared quick run, plus its simulator pieces."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rfidloc.core import rf
from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter, UhfTagFilterConfig
from rfidloc.reproduce import deyle

FAITHFUL_METRICS = {
    "mean_range_error": "m",
    "std_range_error": "m",
    "mean_rel_range_error": "%",
    "std_rel_range_error": "%",
    "mean_bearing_error": "deg",
    "std_bearing_error": "deg",
}


def deyle_rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    return [r for r in doc["rows"] if r["paper"] == "deyle"]


def test_every_table_cell_has_a_faithful_row(quick_reproduction: dict[str, Any]) -> None:
    rows = deyle_rows(quick_reproduction)
    for (cat, model), paper in deyle.PAPER_TABLE_I.items():
        for metric, unit in FAITHFUL_METRICS.items():
            hits = [
                r
                for r in rows
                if r["variant"] == "faithful"
                and r["table"] == "Table I"
                and r["row"] == {"range": cat, "model": model}
                and r["metric"] == metric
            ]
            assert len(hits) == 1, (cat, model, metric)
            r = hits[0]
            assert r["unit"] == unit
            key = {"range_error": "range", "rel_range_error": "rel", "bearing_error": "bearing"}[
                metric.split("_", 1)[1]
            ]
            assert r["paper_value"] == paper[key][0 if metric.startswith("mean") else 1]


def test_values_finite_and_plausible(quick_reproduction: dict[str, Any]) -> None:
    for r in deyle_rows(quick_reproduction):
        assert math.isfinite(r["ours"]) and r["ours"] >= 0.0, r
        if r["metric"] == "mean_range_error":
            assert r["ours"] < 3.0, r
        if r["metric"] == "mean_bearing_error":
            assert r["ours"] < 45.0, r
        if r["metric"] == "mean_rel_range_error":
            assert r["ours"] < 100.0, r
    # the near category is easier than the far one, as in the paper
    faithful = {
        (r["row"]["range"], r["row"]["model"]): r["ours"]
        for r in deyle_rows(quick_reproduction)
        if r["variant"] == "faithful" and r["metric"] == "mean_range_error"
    }
    for model in ("los", "multipath"):
        assert faithful[("<=4m", model)] < faithful[(">4m", model)]


def test_kld_rows_and_particle_count(quick_reproduction: dict[str, Any]) -> None:
    rows = deyle_rows(quick_reproduction)
    kld = [r for r in rows if r["variant"] == "kld"]
    cells = {(r["row"]["range"], r["row"]["model"], r["metric"]) for r in kld}
    for cat in deyle.RANGES:
        for metric in FAITHFUL_METRICS:
            assert (cat, "multipath", metric) in cells
    counts = [r for r in kld if r["metric"] == "mean_particle_count"]
    assert {r["row"]["model"] for r in counts} == {"los", "multipath"}
    for r in counts:
        assert r["unit"] == "particles" and r["paper_value"] is None
        assert 20 <= r["ours"] < 1000
    assert "Deyle" in quick_reproduction["_markdown"]
    assert "after convergence" in quick_reproduction["_markdown"].lower()


def test_deyle_plots_written(quick_reproduction: dict[str, Any]) -> None:
    names = {p.name for p in quick_reproduction["_plots"].glob("deyle_*.png")}
    assert {"deyle_fig7_convergence.png", "deyle_error_vs_step.png"} <= names


def test_route_poses_and_relative_motion_agree() -> None:
    sc = deyle.Scenario()
    poses = deyle.route_poses(sc.routes["L_turn"], sc.step_m, sc.n_steps)
    assert poses.shape == (sc.n_steps + 1, 3)
    steps = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
    assert np.allclose(steps, sc.step_m)
    assert math.isclose(poses[-1, 2], math.pi / 2)
    # composing the relative motions recovers the last pose; a point maps consistently
    p = poses[0].copy()
    for k in range(1, poses.shape[0]):
        dx, dy, dth = deyle.relative_motion(poses[k - 1], poses[k])
        c, s = math.cos(p[2]), math.sin(p[2])
        p = np.array([p[0] + c * dx - s * dy, p[1] + s * dx + c * dy, p[2] + dth])
    assert np.allclose(p, poses[-1])
    tag = np.array([3.0, 4.0])
    assert np.allclose(deyle.to_world_frame(poses[7], deyle.to_robot_frame(poses[7], tag)), tag)


def test_simulated_world_departs_from_the_filter_model() -> None:
    sc = deyle.Scenario()
    hw = deyle.true_antennas(np.random.default_rng(0), sc)
    f = UhfTagFilter(UhfTagFilterConfig(), seed=0)
    tag = np.array([3.0, 1.0])
    # the true hardware's channel differs from the model's (pattern ripple, pointing, loss)
    model_req = f.required_tx_dbm(tag[None])[0]
    true_req = []
    for ant in hw:
        paths = rf.image_paths(
            tag[0],
            tag[1],
            antenna_height_m=sc.antenna_height_m,
            tag_height_m=1.0,
            ceiling_height_m=sc.ceiling_m,
            boresight_azimuth_rad=ant.azimuth_rad,
        )
        g = rf.channel_gain_db(paths, ant.pattern, reflection_loss_db=sc.true_reflection_loss_db)
        true_req.append(rf.TAG_THRESHOLD_DBM - rf.CABLE_LOSS_DB - rf.TAG_GAIN_DBI - float(g))
    diff = np.abs(np.asarray(true_req) - model_req)
    assert diff.max() > 0.3 and diff.max() < 15.0
    # fading makes repeated sweeps at one position differ
    rng = np.random.default_rng(1)
    sweeps = [deyle.simulate_sweep(rng, sc, hw, tag, 1.0, 0.0)[2] for _ in range(20)]
    assert len({s.tobytes() for s in sweeps}) > 1


def test_calibrated_variants_are_the_plugin_variants_on_the_calibrated_read_model() -> None:
    sc = deyle.Scenario()
    cfgs = deyle.variant_configs(1.0, sc)
    for name in deyle.CALIBRATED_VARIANTS:
        assert f"{name}/los" not in cfgs  # the multipath model is what is calibrated
        got = cfgs[f"{name}/multipath"]
        plain = cfgs[f"{name.removesuffix('+calibrated')}/multipath"]
        for key, value in deyle.CALIBRATED_READ_MODEL.items():
            assert getattr(got, key) == value != getattr(plain, key)
        assert (
            got.model_copy(update=plain.model_dump(include=set(deyle.CALIBRATED_READ_MODEL)))
            == plain
        )


def test_a_loss_per_bounce_in_the_model_shortens_the_outward_range_bias() -> None:
    """The world loses 2 dB per bounce: the filter that models a loss errs outwards less than
    the lossless multipath model (the same reads and odometry, a few runs)."""
    sc = deyle.Scenario()
    base = UhfTagFilterConfig(tag_height_m=1.0, ceiling_height_m=sc.ceiling_m)
    configs = {
        "faithful/multipath": base,
        "faithful+calibrated/multipath": base.model_copy(update={"reflection_loss_db": 2.0}),
    }
    poses = deyle.route_poses(sc.routes["west_north"], sc.step_m, sc.n_steps)
    bias: dict[str, list[float]] = {k: [] for k in configs}
    for rep in range(3):
        hw = deyle.true_antennas(np.random.default_rng([7, rep]), sc)
        log = deyle.run_trial(
            sc, poses, (6.5, 5.0, 1.0), hw, 0.0, np.random.default_rng([8, rep]), 9 + rep,
            configs=configs,
        )  # fmt: skip
        m = log.evaluated(sc.converged_after)
        for k in configs:
            bias[k].append(float(np.mean(log.d_est[k][m] - log.d_true[m])))
    lossless, lossy = (
        np.mean(bias["faithful/multipath"]),
        np.mean(bias["faithful+calibrated/multipath"]),
    )
    assert lossless > 0.5 and lossy < lossless - 0.3, bias
