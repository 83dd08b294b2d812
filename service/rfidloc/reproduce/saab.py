"""Saab & Msheik (2015), single-antenna object pose: Fig. 3, Tables 1-3 and Table 5 in simulation.

* Example 1 (Section V-A, Fig. 3-5): mean absolute position/orientation error against tag
  separation, M = 3 and 4, with and without a 100-sample RSS average.
* Example 2 (Section V-B, Tables 1-3): consistency of the errors when C, Q and the tag
  separation follow eqs. 19, 9 and 13 for sigma in 0.1..2, q in {2.5, 3.5}, dP in {0.1, 1}.
* Section VI (Table 5, Figs. 7-8): the experiment, simulated with a deliberate mismatch
  between the modelled and the "true" antenna pattern, with the named improvements.

Rerun: ``rfidloc reproduce saab [--quick] --json out.json --plots plots/``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rfidloc.core import rf
from rfidloc.core.angles import angle_diff
from rfidloc.core.estimators.map_match import (
    MapMatchConfig,
    MapMatcher,
    PowerMapCache,
    match_until_valid,
)
from rfidloc.core.pathloss import (
    PathLossModel,
    PiecewiseLoss,
    QuadraticLoss,
)
from rfidloc.core.planning import (
    gamma_moment,
    match_threshold,
    min_tag_separation,
    mqe_grid_radius,
    quantising_levels,
    rho_moment,
    rse_std,
    separation_remark1,
)
from rfidloc.estimation.map_match import PLUGIN as MAP_MATCH
from rfidloc.reproduce.common import Highlight, Paper, PaperResult, Progress, Row, status_rows
from rfidloc.scoring import StatusScore
from rfidloc.sim import phase as sim_phase
from rfidloc.sim.rssi import Channel, world_tags

FloatArray = NDArray[np.float64]
PAPER: Paper = "saab"
# missing_tags changes nothing here: every simulated reading holds every tag
VARIANTS = tuple(v for v in MAP_MATCH.variants if v != "missing_tags")
"""The faithful matcher and its named improvements, in that order."""
P_R_D0_DBM = -40.0  # any value: the map and the simulation share it


def shape_tags(n_tags: int, separation_m: float) -> tuple[tuple[float, float], ...]:
    """Section VI shapes: right isosceles triangle (legs = separation) for M = 3, square of
    twice its area (side = separation) for M = 4; tag 1 (pivot, object origin) at the corner."""
    s = separation_m
    if n_tags == 3:
        return ((0.0, 0.0), (s, 0.0), (0.0, s))
    if n_tags == 4:
        return ((0.0, 0.0), (s, 0.0), (s, s), (0.0, s))
    raise ValueError("shapes are defined for M = 3 and 4")


def pose_errors(est: FloatArray, true: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Absolute position error (m) and orientation error (rad) of poses (N, 3)."""
    pos = np.hypot(est[:, 0] - true[:, 0], est[:, 1] - true[:, 1])
    ori = np.abs(np.asarray(angle_diff(est[:, 2], true[:, 2])))
    return pos, ori


def uniform_objects(
    rng: np.random.Generator, n: int, d_min: float, d_max: float, phi_min: float, phi_max: float
) -> FloatArray:
    """Pivot poses spread uniformly over the annular sector (by area), heading uniform."""
    d = np.sqrt(rng.uniform(d_min**2, d_max**2, n))
    phi = rng.uniform(phi_min, phi_max, n)
    theta = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([d * np.cos(phi), d * np.sin(phi), theta])


def single_shot(
    matcher: MapMatcher,
    channel: Channel,
    true: FloatArray,
    rng: np.random.Generator,
    n_avg: int,
    max_rounds: int,
) -> tuple[FloatArray, FloatArray, float]:
    """Remark 3 in batch: match each object, retrying invalid matches; returns errors and
    the mean number of rounds."""
    cfg = matcher.config
    mean = channel.mean_rss(world_tags(cfg.tags_xy, true))

    def draw(mask: NDArray[np.bool_]) -> FloatArray:
        return channel.sample(mean[mask], rng, n_avg)

    ks, _, rounds = match_until_valid(
        matcher.power_map, draw, len(true), cfg.threshold_db, max_rounds
    )
    pos, ori = pose_errors(matcher.poses_of_cells(ks), true)
    return pos, ori, float(rounds.mean())


def _fig3_mean_rows(
    lab: dict[str, Any], pos: FloatArray, ori: FloatArray, variant: str = "faithful"
) -> list[Row]:
    """Fig. 3's two plotted means (no printed paper value): position in cm, orientation in deg."""
    return [
        Row(PAPER, "Fig. 3", lab, "mean_pos_error", "cm", None, 100 * pos.mean(), variant),
        Row(
            PAPER,
            "Fig. 3",
            lab,
            "mean_orient_error",
            "deg",
            None,
            float(np.degrees(ori.mean())),
            variant,
        ),
    ]


def _example1(
    quick: bool, seed: int, progress: Progress, cache: PowerMapCache
) -> tuple[list[Row], dict[str, Any], dict[str, Any]]:
    seps = [0.4, 0.8, 1.2] if quick else [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2]
    n_obj = 150 if quick else 500
    n_refine = 60 if quick else 200
    model = PathLossModel(p_r_d0_dbm=P_R_D0_DBM, d0_m=1.0, q=3.0, angle_loss=QuadraticLoss())
    channel = Channel(model=model, sigma_db=1.0, delta_p_db=0.0)
    rows: list[Row] = []
    curves: dict[str, Any] = {"seps": seps}
    cdf: dict[str, Any] = {}
    for m_tags in (3, 4):
        for sep in seps:
            cfg = MapMatchConfig(
                tags_xy=shape_tags(m_tags, sep),
                path_loss=model,
                d_min_m=1.0,
                d_max_m=10.0,
                phi_min_deg=0.0,
                phi_max_deg=70.0,
                q_levels=100,
                sigma_db=1.0,
                delta_p_db=0.0,
            )
            matcher = MapMatcher(cfg, seed, cache)
            rng = np.random.default_rng([seed, 1, m_tags, round(sep * 100)])
            true = uniform_objects(rng, n_obj, 1.0, 10.0, 0.0, math.radians(70.0))
            for n_avg, label in ((1, "none"), (100, "100 samples")):
                pos, ori, _ = single_shot(matcher, channel, true, rng, n_avg, 20)
                key = f"M{m_tags}_{label}"
                curves.setdefault(key, {"pos": [], "ori": []})
                curves[key]["pos"].append(float(pos.mean()))
                curves[key]["ori"].append(float(np.degrees(ori.mean())))
                lab = {"M": m_tags, "separation_cm": round(sep * 100), "averaging": label}
                rows += _fig3_mean_rows(lab, pos, ori)
                if m_tags == 3 and abs(sep - 0.8) < 1e-9:
                    cdf[label] = (pos, np.degrees(ori))
            # single-sample variants on the first objects: same readings for each
            sub_cfgs = {
                "faithful-subset": cfg,
                "refine": MAP_MATCH.with_variant(cfg, "refine"),
                "posterior": MAP_MATCH.with_variant(cfg, "posterior"),
            }
            sub = true[:n_refine]
            mean = channel.mean_rss(world_tags(cfg.tags_xy, sub))
            sub_est = {v: np.empty_like(sub) for v in sub_cfgs}
            for i in range(len(sub)):
                ms = {v: MapMatcher(c, seed, cache) for v, c in sub_cfgs.items()}
                for _ in range(20):  # Remark 3: retry until a valid match
                    reading = channel.sample(mean[i], rng)
                    for mt in ms.values():
                        mt.update_observation(reading.tolist())
                    if ms["faithful-subset"].last_valid:
                        break
                for v, mt in ms.items():
                    sub_est[v][i] = mt.current_pose()
            lab = {"M": m_tags, "separation_cm": round(sep * 100), "averaging": "none"}
            for variant, est in sub_est.items():
                pos, ori = pose_errors(est, sub)
                rows += _fig3_mean_rows(lab, pos, ori, variant)
            progress(f"[saab] Example 1: M={m_tags} separation {sep * 100:.0f} cm done")
    lab0 = {"M": 3, "separation_cm": 80}
    pos_n, ori_n = cdf["none"]
    pos_a, ori_a = cdf["100 samples"]
    facts = [
        ("Fig. 4", "none", "max_pos_error_at_70pct", "cm", 80.0, np.percentile(100 * pos_n, 70)),
        ("Fig. 4", "none", "max_pos_error", "cm", 105.0, 100 * pos_n.max()),
        ("Fig. 4", "100 samples", "max_pos_error", "cm", 25.0, 100 * pos_a.max()),
        ("Fig. 5", "none", "max_orient_error_at_70pct", "deg", 16.0, np.percentile(ori_n, 70)),
        (
            "Fig. 5",
            "100 samples",
            "max_orient_error_at_70pct",
            "deg",
            7.0,
            np.percentile(ori_a, 70),
        ),
    ]
    for figure, avg, metric, unit, paper, ours in facts:  # CDF facts stated in Section V-A
        lab = {**lab0, "averaging": avg, "figure": figure}
        rows.append(Row(PAPER, "Fig. 3", lab, metric, unit, paper, float(ours)))
    settings = {
        "separations_m": seps,
        "objects_per_point": n_obj,
        "refine_objects_per_point": n_refine,
        "q": 3.0,
        "sigma_db": 1.0,
        "delta_p_db": 0.0,
        "L_D": "2e-3 phi_deg^2 dB, subtracted",
        "d_range_m": [1.0, 10.0],
        "phi_range_deg": [0.0, 70.0],
        "Q": 100,
        "C_db": {m: match_threshold(1.0, 0.0, m) for m in (3, 4)},
        "averaging_samples": 100,
        "max_rounds_remark3": 20,
    }
    plots = {"curves": curves, "cdf": cdf}
    return rows, settings, plots


TABLE1 = {  # (M, q, dP): (avg, std) cm
    (3, 2.5, 0.1): (7.4, 1.3),
    (3, 2.5, 1.0): (11.8, 0.6),
    (3, 3.5, 0.1): (11.0, 1.2),
    (3, 3.5, 1.0): (10.2, 0.9),
    (4, 2.5, 0.1): (6.9, 1.1),
    (4, 2.5, 1.0): (11.0, 1.0),
    (4, 3.5, 0.1): (9.8, 1.2),
    (4, 3.5, 1.0): (8.9, 1.1),
}
TABLE2 = {  # (sigma, q, dP): cm, M = 3
    (0.5, 2.5, 0.1): 9.5,
    (0.5, 2.5, 1.0): 13.4,
    (0.5, 3.5, 0.1): 8.6,
    (0.5, 3.5, 1.0): 9.0,
    (1.0, 2.5, 0.1): 7.1,
    (1.0, 2.5, 1.0): 10.7,
    (1.0, 3.5, 0.1): 10.6,
    (1.0, 3.5, 1.0): 9.6,
    (1.5, 2.5, 0.1): 6.5,
    (1.5, 2.5, 1.0): 11.8,
    (1.5, 3.5, 0.1): 11.8,
    (1.5, 3.5, 1.0): 11.2,
    (2.0, 2.5, 0.1): 6.0,
    (2.0, 2.5, 1.0): 12.0,
    (2.0, 3.5, 0.1): 11.7,
    (2.0, 3.5, 1.0): 10.9,
}
TABLE3 = {  # (sigma, q): deg, M = 3, dP = 1
    (0.5, 2.5): 4.6,
    (0.5, 3.5): 3.6,
    (1.0, 2.5): 4.0,
    (1.0, 3.5): 3.7,
    (1.5, 2.5): 4.4,
    (1.5, 3.5): 4.4,
    (2.0, 2.5): 4.3,
    (2.0, 3.5): 3.8,
}
Q_CAP = 100


def _example2(
    quick: bool, seed: int, progress: Progress, cache: PowerMapCache
) -> tuple[list[Row], dict[str, Any]]:
    sigmas = [0.5, 1.0, 1.5, 2.0] if quick else [round(0.1 * i, 1) for i in range(1, 21)]
    n_obj = 60 if quick else 200
    rows: list[Row] = []
    per_sigma: dict[tuple[int, float, float], list[float]] = {}
    design: dict[str, Any] = {}
    for q in (2.5, 3.5):
        model = PathLossModel(p_r_d0_dbm=P_R_D0_DBM, d0_m=1.0, q=q, angle_loss=QuadraticLoss())
        for dp in (0.1, 1.0):
            q_eq9 = quantising_levels(math.radians(70.0), dp, q)
            for m_tags in (3, 4):
                errs: list[float] = []
                for sigma in sigmas:
                    sep = min_tag_separation(10.0, sigma, q, dp)
                    c = match_threshold(sigma, dp, m_tags)
                    design[f"q={q},dP={dp},M={m_tags},sigma={sigma}"] = {
                        "C_db": round(c, 4),
                        "Q_eq9": q_eq9,
                        "Q_used": min(q_eq9, Q_CAP),
                        "separation_m": round(sep, 4),
                    }
                    cfg = MapMatchConfig(
                        tags_xy=shape_tags(m_tags, sep),
                        path_loss=model,
                        d_min_m=1.0,
                        d_max_m=10.0,
                        phi_min_deg=0.0,
                        phi_max_deg=70.0,
                        q_levels=min(q_eq9, Q_CAP),
                        sigma_db=sigma,
                        delta_p_db=dp,
                    )
                    matcher = MapMatcher(cfg, seed, cache)
                    rng = np.random.default_rng(
                        [seed, 2, m_tags, round(q * 10), round(dp * 10), round(sigma * 10)]
                    )
                    true = uniform_objects(rng, n_obj, 1.0, 10.0, 0.0, math.radians(70.0))
                    channel = Channel(model=model, sigma_db=sigma, delta_p_db=dp)
                    pos, ori, _ = single_shot(matcher, channel, true, rng, 1, 20)
                    errs.append(float(pos.mean()))
                    if m_tags == 3 and (sigma, q, dp) in TABLE2:
                        lab = {"M": 3, "q": q, "delta_p_db": dp, "sigma_db": sigma}
                        rows.append(
                            Row(
                                PAPER,
                                "Table 2",
                                lab,
                                "mean_pos_error",
                                "cm",
                                TABLE2[(sigma, q, dp)],
                                100 * pos.mean(),
                            )
                        )
                    if m_tags == 3 and dp == 1.0 and (sigma, q) in TABLE3:
                        lab = {"M": 3, "q": q, "delta_p_db": dp, "sigma_db": sigma}
                        rows.append(
                            Row(
                                PAPER,
                                "Table 3",
                                lab,
                                "mean_orient_error",
                                "deg",
                                TABLE3[(sigma, q)],
                                float(np.degrees(ori.mean())),
                            )
                        )
                per_sigma[(m_tags, q, dp)] = errs
                progress(f"[saab] Example 2: q={q} dP={dp} M={m_tags} done")
    for (m_tags, q, dp), (avg, std) in TABLE1.items():
        e = 100 * np.asarray(per_sigma[(m_tags, q, dp)])
        lab = {"M": m_tags, "q": q, "delta_p_db": dp}
        rows.append(Row(PAPER, "Table 1", lab, "mean_pos_error", "cm", avg, float(e.mean())))
        rows.append(
            Row(PAPER, "Table 1", lab, "std_mean_pos_error", "cm", std, float(np.std(e, ddof=1)))
        )
    rows.sort(key=lambda r: ("Table 1", "Table 2", "Table 3").index(r.table))
    settings = {
        "sigmas_db": sigmas,
        "objects_per_sigma": n_obj,
        "Q_cap": Q_CAP,
        "design_per_case": design,
    }
    return rows, settings


# Section VI: object centroids on a polar grid, kept where every tag of the 80 cm square in
# all four rotations lies within 0.5-3.5 m and the ±50° main lobe (Fig. 6 is not available).
SEC6_CENTROIDS_POLAR = [
    (d, phi)
    for d, phis in (
        (1.25, (-15, 0, 15)),
        (1.75, (-30, -15, 0, 15, 30)),
        (2.25, (-30, -15, 0, 15, 30)),
        (2.75, (-30, -15, 0, 15, 30)),
    )
    for phi in phis
]
SEC6_ROTATIONS = {"right": 0.0, "up": math.pi / 2, "left": math.pi, "down": -math.pi / 2}
TABLE5 = {  # (separation cm, M): avg/std/max dist (cm), avg/std/max angle (deg)
    (40, 3): (50.14, 47.6, 250.7, 11.7, 9.3, 57.0),
    (40, 4): (40.91, 41.9, 188.9, 9.6, 17.7, 34.0),
    (80, 3): (29.34, 17.3, 79.6, 8.5, 5.0, 21.0),
    (80, 4): (28.1, 15.1, 55.9, 8.0, 4.3, 16.0),
}
FIG78_P90 = {(40, 3): (100.0, 25.0), (80, 3): (50.0, 14.0)}  # 90% of errors below
SEC6_ROUNDS = 10
SEC6_TRUE_LOSS = PiecewiseLoss(flat_half_width_deg=28.0, coeff_db_per_deg2=2.4e-3)


def sec6_true_poses(
    n_tags: int, separation_m: float, spots: list[tuple[float, int]] | None = None
) -> tuple[FloatArray, list[str]]:
    """Object poses (origin = tag 1) for every centroid spot (polar, m and deg) and rotation,
    antenna at the origin with its main beam along +y."""
    t = np.asarray(shape_tags(n_tags, separation_m))
    centroid = t.mean(axis=0)
    poses, names = [], []
    for d, phi_deg in SEC6_CENTROIDS_POLAR if spots is None else spots:
        phi = math.radians(phi_deg)
        cx, cy = -d * math.sin(phi), d * math.cos(phi)  # boresight +y, phi counter-clockwise
        for name, th in SEC6_ROTATIONS.items():
            c, s = math.cos(th), math.sin(th)
            ox = cx - (c * centroid[0] - s * centroid[1])
            oy = cy - (s * centroid[0] + c * centroid[1])
            poses.append((ox, oy, th))
            names.append(name)
    return np.asarray(poses), names


def sec6_phases(channel: Channel, tags_world: FloatArray, key: list[int]) -> FloatArray:
    """Every round's tag phases (rounds, N, M): the direct path's round trip plus the one
    antenna's and channel's offsets and reader noise (:mod:`rfidloc.sim.phase`), from a
    generator of their own (``key + [1]``), so the RSSI draws are as without phase."""
    rng = np.random.default_rng([*key, 1])
    offset = float(np.sum(sim_phase.offsets_rad(rng, 2)))  # antenna + channel
    dist, _ = channel.polar(tags_world)
    true = 4.0 * np.pi * dist / sim_phase.wavelength_m(rf.FREQUENCY_HZ)
    return sim_phase.reported_phase(rng, np.broadcast_to(true, (SEC6_ROUNDS, *true.shape)), offset)


def _section6(
    quick: bool, seed: int, progress: Progress, cache: PowerMapCache
) -> tuple[list[Row], dict[str, Any], dict[str, Any]]:
    trials = 1 if quick else 4
    spots = SEC6_CENTROIDS_POLAR[::3] if quick else SEC6_CENTROIDS_POLAR
    model = PathLossModel(p_r_d0_dbm=P_R_D0_DBM, d0_m=1.0, q=2.0, angle_loss=PiecewiseLoss())
    truth = model.model_copy(update={"angle_loss": SEC6_TRUE_LOSS})
    channel = Channel(model=truth, sigma_db=1.0, delta_p_db=1.0, boresight_rad=math.pi / 2)
    rows: list[Row] = []
    cdfs: dict[str, Any] = {}
    invalid_share: dict[str, float] = {}
    for sep_cm in (40, 80):
        for m_tags in (3, 4):
            base = MapMatchConfig(
                tags_xy=shape_tags(m_tags, sep_cm / 100),
                antenna_boresight_rad=math.pi / 2,
                path_loss=model,
                d_min_m=0.5,
                d_max_m=3.5,
                phi_min_deg=-50.0,
                phi_max_deg=50.0,
                q_levels=100,
                sigma_db=1.0,
                delta_p_db=1.0,
            )
            cfgs = {v: MAP_MATCH.with_variant(base, v) for v in VARIANTS}
            poses, _ = sec6_true_poses(m_tags, sep_cm / 100, spots)
            true = np.tile(poses, (trials, 1))
            rng = np.random.default_rng([seed, 6, sep_cm, m_tags])
            mean = channel.mean_rss(world_tags(base.tags_xy, true))
            readings = channel.sample(
                np.broadcast_to(mean, (SEC6_ROUNDS, *mean.shape)).copy(), rng
            )  # (rounds, N, M)
            phases = sec6_phases(channel, world_tags(base.tags_xy, true), [seed, 6, sep_cm, m_tags])
            est = {v: np.empty_like(true) for v in VARIANTS}
            scores = {v: StatusScore() for v in VARIANTS}
            n_invalid = 0
            for i in range(len(true)):
                matchers = {v: MapMatcher(c, seed, cache) for v, c in cfgs.items()}
                for r in range(SEC6_ROUNDS):
                    for v, mt in matchers.items():
                        mt.update_observation(
                            readings[r, i], t=float(r), phase_rad=phases[r, i].tolist()
                        )
                        if mt.current_pose() is not None:  # a pose the service publishes
                            e = mt.estimate()
                            scores[v].add(
                                str(e.status),
                                (e.x - true[i, 0], e.y - true[i, 1]),
                                e.cov,
                                None if e.theta is None else float(angle_diff(e.theta, true[i, 2])),
                            )
                for v, mt in matchers.items():
                    est[v][i] = mt.current_pose()
                n_invalid += int(matchers["faithful"].estimate().quality["n_invalid"])
            invalid_share[f"{sep_cm}cm_M{m_tags}"] = n_invalid / (len(true) * SEC6_ROUNDS)
            lab = {"separation_cm": sep_cm, "M": m_tags}
            paper = TABLE5[(sep_cm, m_tags)]
            for v in VARIANTS:
                pos, ori = pose_errors(est[v], true)
                pos_cm, ori_deg = 100 * pos, np.degrees(ori)
                stats = [
                    ("mean_pos_error", "cm", pos_cm.mean()),
                    ("std_pos_error", "cm", pos_cm.std(ddof=1)),
                    ("max_pos_error", "cm", pos_cm.max()),
                    ("mean_orient_error", "deg", ori_deg.mean()),
                    ("std_orient_error", "deg", ori_deg.std(ddof=1)),
                    ("max_orient_error", "deg", ori_deg.max()),
                ]
                for (metric, unit, ours), pv in zip(stats, paper, strict=True):
                    rows.append(Row(PAPER, "Table 5", lab, metric, unit, pv, float(ours), v))
                if (sep_cm, m_tags) in FIG78_P90:
                    p_pos, p_ori = FIG78_P90[(sep_cm, m_tags)]
                    rows.append(
                        Row(
                            PAPER,
                            "Table 5",
                            {**lab, "figure": "Fig. 7"},
                            "max_pos_error_at_90pct",
                            "cm",
                            p_pos,
                            float(np.percentile(pos_cm, 90)),
                            v,
                        )
                    )
                    rows.append(
                        Row(
                            PAPER,
                            "Table 5",
                            {**lab, "figure": "Fig. 8"},
                            "max_orient_error_at_90pct",
                            "deg",
                            p_ori,
                            float(np.percentile(ori_deg, 90)),
                            v,
                        )
                    )
                cdfs[f"{sep_cm} cm, M={m_tags}, {v}"] = (pos_cm, ori_deg)
                rows += status_rows(PAPER, lab, scores[v], "cm", 100.0, v)
            progress(f"[saab] Section VI: separation {sep_cm} cm M={m_tags} done")
    settings = {
        "layout_centroids_polar_m_deg": spots,
        "rotations": list(SEC6_ROTATIONS),
        "trials_per_placement": trials,
        "rounds_per_placement": SEC6_ROUNDS,
        "model": model.model_dump(mode="json"),
        "truth": truth.model_dump(mode="json"),
        "sigma_db": 1.0,
        "delta_p_db": 1.0,
        "d_range_m": [0.5, 3.5],
        "phi_range_deg": [-50.0, 50.0],
        "Q": 100,
        "C_db": {m: match_threshold(1.0, 1.0, m) for m in (3, 4)},
        "faithful_invalid_share": invalid_share,
        "temporal_alpha_min": MapMatchConfig.model_fields["temporal_alpha_min"].default,
    }
    return rows, settings, {"cdfs": cdfs}


def _design_numbers() -> dict[str, float]:
    """The paper's worked design numbers, recomputed (Section VI, Example 1, Remark 1)."""
    lit_g1 = 0.5 * gamma_moment(1, 2.0, 0.5, 1.0)  # 1/dP * int_{dP/2}^{dP}: literal eq. 12
    literal_f_mean = rho_moment(1, 1.0, 2.0) * lit_g1**2 - 1.0
    return {
        "sec6_Q_eq9_phi50": quantising_levels(math.radians(50.0), 1.0, 2.0),
        "sec6_C_M3": match_threshold(1.0, 1.0, 3),
        "sec6_C_M4": match_threshold(1.0, 1.0, 4),
        "sec6_separation_eq13_pm_half_dP_m": min_tag_separation(3.5, 1.0, 2.0, 1.0),
        "sec6_separation_eq13_pm_dP_m": min_tag_separation(3.5, 1.0, 2.0, 1.0, (-1.0, 1.0)),
        "sec6_separation_eq13_dP2_to_dP_proper_m": min_tag_separation(
            3.5, 1.0, 2.0, 1.0, (0.5, 1.0)
        ),
        "sec6_eq13_literal_mean_term": literal_f_mean,
        "sec6_separation_remark1_m": separation_remark1(3.5, 1.0, 2.0),
        "ex1_separation_eq13_m": min_tag_separation(10.0, 1.0, 3.0, 0.0),
        "ex1_separation_remark1_m": separation_remark1(10.0, 1.0, 3.0),
        "ex1_mqe_radius_Q100_m": mqe_grid_radius(1.0, 10.0, math.radians(70.0), 100, 100),
    }


def _plot(plots_dir: Path, ex1: dict[str, Any], sec6: dict[str, Any]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out: list[Path] = []
    curves = ex1["curves"]
    seps_cm = [100 * s for s in curves["seps"]]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for key, style in (
        ("M3_none", "o-"),
        ("M4_none", "s-"),
        ("M3_100 samples", "o--"),
        ("M4_100 samples", "s--"),
    ):
        axes[0].plot(seps_cm, [100 * v for v in curves[key]["pos"]], style, label=key)
        axes[1].plot(seps_cm, curves[key]["ori"], style, label=key)
    axes[0].set(xlabel="tag separation (cm)", ylabel="mean position error (cm)")
    axes[1].set(xlabel="tag separation (cm)", ylabel="mean orientation error (deg)")
    axes[0].legend()
    fig.suptitle("Saab Fig. 3 (simulated): mean absolute errors vs tag separation")
    fig.tight_layout()
    out.append(plots_dir / "saab_fig3_error_vs_separation.png")
    fig.savefig(out[-1], dpi=100)
    plt.close(fig)

    def cdf_plot(series: dict[str, FloatArray], xlabel: str, title: str, name: str) -> None:
        fig, ax = plt.subplots(figsize=(6, 4))
        for label, vals in series.items():
            v = np.sort(vals)
            ax.plot(v, np.arange(1, len(v) + 1) / len(v), label=label)
        ax.set(xlabel=xlabel, ylabel="cumulative fraction", title=title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        out.append(plots_dir / name)
        fig.savefig(out[-1], dpi=100)
        plt.close(fig)

    cdf = ex1["cdf"]
    cdf_plot(
        {f"averaging: {k}": 100 * v[0] for k, v in cdf.items()},
        "position error (cm)",
        "Fig. 4 (sim.): M=3, 80 cm",
        "saab_fig4_position_cdf.png",
    )
    cdf_plot(
        {f"averaging: {k}": v[1] for k, v in cdf.items()},
        "orientation error (deg)",
        "Fig. 5 (sim.): M=3, 80 cm",
        "saab_fig5_orientation_cdf.png",
    )
    shown = {
        k: v for k, v in sec6["cdfs"].items() if k.endswith(("faithful", "posterior+temporal"))
    }
    cdf_plot(
        {k: v[0] for k, v in shown.items()},
        "position error (cm)",
        "Fig. 7 (sim.): Section VI",
        "saab_fig7_position_cdf.png",
    )
    cdf_plot(
        {k: v[1] for k, v in shown.items()},
        "orientation error (deg)",
        "Fig. 8 (sim.): Section VI",
        "saab_fig8_orientation_cdf.png",
    )
    return out


TITLE = "Saab & Msheik — single-antenna object pose"
SUMMARY_REASON = (
    "under the paper's own noise model (eq. 6) a tag's range error at d_max has a std of "
    "metres for sigma = 2 dB, q = 2.5, while Tables 1-2 report centimetres that do not grow "
    "with sigma; in Section VI, L_D = 0 inside +-30 deg makes bearing unobservable to the "
    "faithful matcher"
)
_SECTION6_M3 = {"separation_cm": 80, "M": 3}
HIGHLIGHTS = (
    Highlight(
        "Section VI, M = 3, 80 cm",
        "Table 5",
        _SECTION6_M3,
        "posterior+temporal",
        ("mean_pos_error", "mean_orient_error"),
        "The posterior mean over the table's grid, averaged over the rounds of a static object.",
    ),
    Highlight(
        "Section VI, M = 3, 80 cm",
        "Table 5",
        _SECTION6_M3,
        "phase+average",
        ("mean_pos_error", "mean_orient_error"),
        "The tags' phase differences, averaged over the rounds.",
    ),
)


NOTES = """
Simulation of Saab & Msheik's power-map matcher (`rfidloc.core.estimators.map_match`);
all numbers come from this run. Decisions taken once, before looking at results:

* **L_D sign.** Eqs. 3-4 print `+ L_D(phi)` but the examples give L_D as a positive loss
  (2e-3 phi_deg^2 dB); received power must fall off boresight, so L_D is *subtracted*.
* **Eq. 12.** The printed limits dP/2..dP (with 1/dP) are not an expectation (the literal
  mean term of f is negative, see `design` in the settings); we use the zero-mean uniform
  on ±dP/2 of Sections III-B/IV-B. For Section VI this gives a separation of 0.66 m; the
  paper's ">= 70 cm" equals Remark 1's approximation (0.70 m); ±dP would give 0.74 m.
  Section VI's Q from eq. 9 with the ±50° lobe is 104 (paper: "about 105"); C = 2.364 for
  M = 3 (paper prints 2.33; eqs. 17-19 give 2.364) and 2.573 for M = 4.
* **Shapes.** Everywhere: right isosceles triangle with legs = separation (M = 3) and a
  square of twice its area, side = separation (M = 4); tag 1 (the pivot) is the object origin
  and errors are measured there (the paper's (d_1, phi_1, theta)).
* **Examples 1-2.** Objects uniform by area over 1-10 m x 0-70°, heading uniform; the map
  uses the same model as the simulation (the paper's setting), Q = 100. A match that fails
  `E <= C` is retried with a new reading (Remark 3, up to 20 rounds). With 100-sample
  averaging C stays that of the per-sample sigma (the paper gives no other). In Example 2 each
  sample is quantised to dP before matching; C, Q and the separation follow eqs. 19, 9 and 13
  per case, except that Q is capped at 100: eq. 9 asks for Q = 183-2600 here, i.e. 6 million
  to 17 billion cells, which neither we nor, presumably, the paper's MATLAB tabulated.
  Table 1's std is across sigma with ddof = 1 (MATLAB's `std`). The quick run uses only
  sigma in {0.5, 1, 1.5, 2} for Table 1 (the full run all 20 values).
* **Section VI (simulated, not the experiment).** Antenna at the origin, beam along +y,
  range 0.5-3.5 m (0.5 m: far-field start of a 12 dBi patch at 867 MHz), lobe ±50°, Q = 100.
  Fig. 6 is not available: object centroids sit on a polar grid (1.25-2.75 m, -30..30°, 18
  spots) kept where every tag of the 80 cm square in all four rotations (right, up, left,
  down) lies in range and lobe; the same spots serve all four configurations. The matcher's
  model is the paper's (q = 2, L_D = 0 within 30°, 2.2e-3 phi^2 beyond); the simulated world
  differs on purpose: flat only to 28° and 2.4e-3 phi^2 beyond, sigma = 1 dB, readings
  rounded to dP = 1 dB. Each placement is read for 10 rounds (1 s at 10 Hz); every variant
  sees the same readings and is scored on its pose after the 10th round. The faithful
  estimate is the latest valid single-round match (Remark 3).
* **What limits Section VI.** With L_D = 0 inside ±30° the modelled powers depend only on the
  tags' distances, so rotating an object about the antenna leaves them unchanged while all
  tags stay inside the flat zone: bearing is unobservable there for any matcher of this
  model, which dominates the position errors.
* **Variants.** `refine`: Levenberg-Marquardt fit of eq. 14 over continuous (d, phi, theta)
  from the best cell. `temporal`: running mean of the successive valid poses (x, y and
  circular heading; cumulative mean, weight floor 0.1) -- distinct from Remark 1, which
  averages the RSS. `refine+temporal`: both. `posterior`: the likelihood-weighted mean pose
  of all cells with E <= C (weights exp(-E^2/2s^2), s^2 = sigma^2 + dP^2/12, on a Q = 50
  copy of the map for speed) instead of the single best cell; `posterior+temporal`: both.
  In Fig. 3, `faithful-subset`, `refine` and `posterior` compare single samples on the
  first objects (200 per point in the full run). `phase`: every read of Section VI also
  carries its round-trip phase (direct path, one antenna-plus-channel offset unknown to the
  matcher, 0.1 rad noise; a generator of its own, so the other rows are unchanged); the
  posterior, on the search table's grid, weighs each valid cell by the tags' phase
  differences to tag 1 averaged over the rounds (P3 of the matcher). `phase+average`: the
  same with Remark 1's RSS average over the 10 rounds. Phase, like RSSI in the flat part of
  the lobe, measures distances only, so the rotation about the antenna stays open.
"""


def _outcome_notes(rows: list[Row]) -> str:
    """Measured statements for the notes, computed from this run's rows."""

    def val(table: str, row: dict[str, Any], metric: str, variant: str) -> float:
        (r,) = [
            x
            for x in rows
            if x.table == table and x.row == row and x.metric == metric and x.variant == variant
        ]
        return r.ours

    lab = {"separation_cm": 80, "M": 3}
    f_pos = val("Table 5", lab, "mean_pos_error", "faithful")
    f_ori = val("Table 5", lab, "mean_orient_error", "faithful")
    parts = []
    for v in VARIANTS[1:]:
        pos = val("Table 5", lab, "mean_pos_error", v)
        ori = val("Table 5", lab, "mean_orient_error", v)
        parts.append(f"`{v}` {pos:.1f} cm ({100 * (1 - pos / f_pos):.0f} % lower), {ori:.1f}°")
    rse = rse_std(10.0, 2.0, 2.5)
    return (
        "\n**Measured in this run.** Table 5, M = 3, 80 cm: faithful mean position error "
        f"{f_pos:.1f} cm and orientation error {f_ori:.1f}°; " + "; ".join(parts) + ".\n\n"
        "**Why Tables 1-3 are far off.** Under the paper's own noise model a single tag's "
        f"range error at d_max has std {100 * rse:.0f} cm for sigma = 2 dB, q = 2.5 (eq. 6), "
        "yet Table 2 reports 6-12 cm mean pose errors that do not grow with sigma; our "
        "simulation, which draws independent shadowing per tag as eqs. 15-16 assume, gives "
        "errors of the size eqs. 5-6 predict. We did not change the noise model to approach "
        "the published values.\n"
    )


def run(*, quick: bool, seed: int, plots_dir: Path | None, progress: Progress) -> PaperResult:
    """Run Example 1 (Fig. 3-5), Example 2 (Tables 1-3) and Section VI (Table 5, Figs. 7-8)."""
    cache = PowerMapCache(max_entries=4)
    rows1, set1, plot1 = _example1(quick, seed, progress, cache)
    rows2, set2 = _example2(quick, seed, progress, cache)
    rows5, set5, plot5 = _section6(quick, seed, progress, cache)
    plots = _plot(plots_dir, plot1, plot5) if plots_dir is not None else []
    settings = {
        "example1": set1,
        "example2": set2,
        "section6": set5,
        "design": _design_numbers(),
        "search": "kdtree (exact; same cells as the full scan)",
        "tables_built": cache.builds,
    }
    return PaperResult(
        paper=PAPER,
        title=TITLE,
        rows=rows1 + rows2 + rows5,
        settings=settings,
        notes_md=NOTES + _outcome_notes(rows5),
        plots=plots,
        summary_reason=SUMMARY_REASON,
        highlights=HIGHLIGHTS,
    )
