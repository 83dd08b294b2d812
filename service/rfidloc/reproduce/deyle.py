"""Deyle, Kemp & Reynolds: UHF tag range and bearing, Table I, in simulation.

A robot carrying the paper's 6-antenna array drives straight and L-shaped routes through a
10 m x 12 m room (ceiling 2.85 m) in 0.2 m steps; after every step it sweeps 6 antennas x
9 power levels (5-30 dBm) and feeds the read/no-read outcomes and its noisy odometry to one
:class:`~rfidloc.core.estimators.uhf_tag_pf.UhfTagFilter` per tag and variant. The reads come
from a simulated world that is deliberately *not* the filter's model (threshold spread,
shadowing, pattern error, reflection loss, all fixed below). Errors are pooled over the steps
after convergence (the second half of each run) as in the paper's Table I.

Every read also carries the round-trip phase of :mod:`rfidloc.sim.phase` (the complex sum of
the true world's direct and bounce paths, per-antenna and per-channel offsets, reader phase
noise), drawn from generators of its own so the read/no-read outcomes, odometry and the
faithful rows are the same with or without it; the "phase" variant uses it.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rfidloc.core import rf
from rfidloc.core.angles import angle_diff
from rfidloc.core.antenna import maxrad_mp8906ptnf
from rfidloc.core.estimators.uhf_tag_pf import (
    DEFAULT_ANTENNA_HEIGHT_M,
    UhfTagFilter,
    UhfTagFilterConfig,
)
from rfidloc.estimation.uhf_tag_pf import PLUGIN as UHF_TAG_PF
from rfidloc.reproduce.common import (
    Highlight,
    PaperResult,
    Progress,
    Row,
    no_progress,
    status_rows,
)
from rfidloc.scoring import StatusScore
from rfidloc.sim import phase as sim_phase
from rfidloc.sim import uhf as sim_uhf
from rfidloc.sim.motion import noisy_odometry, relative_motion, to_robot_frame, to_world_frame
from rfidloc.sim.uhf import TrueAntenna

FloatArray = NDArray[np.float64]
TITLE = "Deyle, Kemp & Reynolds — UHF tag range and bearing (Table I)"
SUMMARY_REASON = (
    "a few percent of runs lock onto a wrong position (weak tags read only at the top power "
    "levels at 4-7 m); medians and means without gross failures sit at the paper's values; "
    "our world loses 2 dB per bounce, so the plain-sum multipath model over-predicts range"
)
_ALL_MULTIPATH = {"range": "all", "model": "multipath"}
HIGHLIGHTS = (
    Highlight(
        "KLD-adaptive filter, multipath model",
        "Table I",
        _ALL_MULTIPATH,
        "kld",
        ("mean_particle_count", "mean_range_error", "mean_bearing_error"),
        "The faithful filter keeps 1000 particles.",
    ),
    Highlight(
        "KLD-adaptive filter, line-of-sight model",
        "Table I",
        {"range": "all", "model": "los"},
        "kld",
        ("mean_particle_count", "mean_range_error", "mean_bearing_error"),
    ),
    Highlight(
        "Phase, all ranges, multipath model",
        "Table I",
        _ALL_MULTIPATH,
        "phase+sensitivity",
        ("mean_range_error", "mean_bearing_error"),
        "Phase differences between looks, plus an unknown tag sensitivity per particle.",
    ),
    Highlight(
        "Phase, 4000 particles over a 12 m disc, multipath model",
        "Table I",
        _ALL_MULTIPATH,
        "phase+sensitivity+disc",
        ("mean_range_error", "mean_bearing_error"),
        "phase+sensitivity with 4000 particles starting over a disc that holds the tags "
        "first read 10-11 m away.",
    ),
    Highlight(
        "Phase, 12 m disc, calibrated read/no-read model, multipath model",
        "Table I",
        _ALL_MULTIPATH,
        "phase+sensitivity+disc+calibrated",
        ("mean_range_error", "mean_bearing_error"),
        "phase+sensitivity+disc on the threshold and loss per bounce that rfidloc calibrate "
        "fits from a simulated survey drive.",
    ),
)
TABLE = "Table I"
MODELS: tuple[rf.PropagationModel, ...] = ("los", "multipath")
RANGES = ("all", "<=4m", ">4m")
NEAR_FAR_SPLIT_M = 4.0
PHASE_VARIANTS = (
    "phase",
    "phase+tempered",
    "phase+aperture",
    "phase+sensitivity",
    "phase+sensitivity+4k",
    "phase+sensitivity+disc",
    "faithful+calibrated",
    "phase+sensitivity+disc+calibrated",
)
#: The read/no-read model as ``rfidloc calibrate --read-model-fit likelihood`` fits it from a
#: simulated 600 s survey drive of the deyle-room world (seed 101: its own hardware and six
#: reference tags; docs/results-real.md gives the two commands): the survey tags' mean
#: power-up threshold and the loss per bounce. The "+calibrated" variants run with it instead
#: of the paper's -13 dBm and lossless bounces; nothing here was chosen on the runs.
CALIBRATED_READ_MODEL: dict[str, float] = {"tag_threshold_dbm": -11.79, "reflection_loss_db": 1.0}
#: Reproduction variants: a plug-in variant (or faithful) on the calibrated read model.
CALIBRATED_VARIANTS = ("faithful+calibrated", "phase+sensitivity+disc+calibrated")
#: Variants run with the multipath model only (Table I's headline column): their cost per
#: sweep is a multiple of the others', or their model is the multipath one calibrated.
MULTIPATH_ONLY = ("phase+sensitivity+4k", "phase+sensitivity+disc", *CALIBRATED_VARIANTS)
QUICK_REPEATS = 2
FULL_REPEATS = 20

#: Table I: (mean, std) per (range category, model) for d_error (m), d_relative (%) and
#: theta_error (deg).
PAPER_TABLE_I: dict[tuple[str, str], dict[str, tuple[float, float]]] = {
    ("all", "los"): {"range": (0.71, 0.45), "rel": (16.2, 6.8), "bearing": (6.11, 4.19)},
    ("all", "multipath"): {"range": (0.69, 0.42), "rel": (15.9, 6.6), "bearing": (6.11, 4.19)},
    ("<=4m", "los"): {"range": (0.40, 0.20), "rel": (13.3, 6.0), "bearing": (5.12, 3.62)},
    ("<=4m", "multipath"): {"range": (0.41, 0.21), "rel": (13.6, 6.3), "bearing": (5.08, 3.72)},
    (">4m", "los"): {"range": (1.05, 0.39), "rel": (19.3, 6.1), "bearing": (7.17, 4.50)},
    (">4m", "multipath"): {"range": (1.00, 0.38), "rel": (18.4, 6.1), "bearing": (7.23, 4.38)},
}
METRICS = (
    ("range", "range_error", "m"),
    ("rel", "rel_range_error", "%"),
    ("bearing", "bearing_error", "deg"),
)


@dataclass(frozen=True)
class Scenario:
    """Geometry and the simulated world's departures from the filter's model (fixed once)."""

    room_m: tuple[float, float] = (10.0, 12.0)
    ceiling_m: float = 2.85
    antenna_height_m: float = DEFAULT_ANTENNA_HEIGHT_M
    step_m: float = 0.2
    n_steps: int = 40
    #: Steps 1..converged_after are the convergence phase; errors are taken after it.
    converged_after: int = 20
    #: Routes as waypoints in room coordinates; the robot heads along each segment.
    routes: dict[str, tuple[tuple[float, float], ...]] = field(
        default_factory=lambda: {
            "west_north": ((2.0, 1.0), (2.0, 9.0)),
            "east_south": ((8.0, 11.0), (8.0, 3.0)),
            "L_turn": ((1.0, 3.5), (5.0, 3.5), (5.0, 7.5)),
        }
    )
    #: Tags (x, y, height) spread over the room, at desk/shelf heights.
    tags: tuple[tuple[float, float, float], ...] = (
        (4.0, 6.0, 1.0),
        (6.5, 9.5, 0.8),
        (0.5, 11.0, 1.2),
        (9.0, 1.0, 1.0),
        (5.0, 11.5, 1.0),
        (3.5, 0.5, 0.8),
        (9.5, 7.0, 1.2),
        (6.0, 4.5, 1.0),
    )
    #: A (route, tag) pair is simulated when the tag stays within this distance of the robot
    #: over the evaluation window (beyond it the 30 dBm read range is exhausted).
    max_eval_distance_m: float = 7.5
    # odometry: true step + Gaussian error (std proportional to the step, plus heading noise)
    odom_trans_std_frac: float = 0.05
    odom_rot_std_rad: float = math.radians(1.0)
    odom_rot_std_frac: float = 0.05
    # the true world (what the filter does not know)
    threshold_spread_db: float = 1.5
    shadowing_db: float = 2.0
    pattern_ripple_db: float = 1.0
    antenna_gain_offset_db: float = 0.5
    pointing_error_deg: float = 3.0
    true_reflection_loss_db: float = 2.0
    #: reader phase noise per read (rad); the reader stays on the paper's 915 MHz
    phase_noise_std_rad: float = sim_phase.PHASE_NOISE_STD_RAD


@dataclass
class TrialLog:
    """Per-step truth and estimates of one (route, tag, repeat) run, per variant."""

    d_true: FloatArray
    bearing_true: FloatArray
    d_est: dict[str, FloatArray]
    bearing_est: dict[str, FloatArray]
    n_particles: dict[str, FloatArray]
    converged_step: dict[str, int | None]
    snapshots: dict[int, tuple[FloatArray, FloatArray]] = field(default_factory=dict)
    #: First sweep with a read, when the filters start (None: the tag was never read).
    start_step: int | None = None
    #: Every pose since the start against the truth, by status (:mod:`rfidloc.scoring`).
    scores: dict[str, StatusScore] = field(default_factory=dict)

    def evaluated(self, converged_after: int) -> NDArray[np.bool_]:
        """Steps counted "after convergence": ``converged_after`` sweeps past the start."""
        k = np.arange(self.d_true.size)
        if self.start_step is None:
            return np.zeros(k.size, dtype=bool)
        return k >= self.start_step + converged_after


def route_poses(
    waypoints: tuple[tuple[float, float], ...], step_m: float, n_steps: int
) -> FloatArray:
    """(n_steps + 1, 3) poses at ``step_m`` spacing along the polyline, heading = segment."""
    pts = np.asarray(waypoints, dtype=float)
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = np.minimum(np.arange(n_steps + 1) * step_m, cum[-1])
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = (s - cum[k]) / seg_len[k]
    xy = pts[k] + frac[:, None] * seg[k]
    heading = np.arctan2(seg[k, 1], seg[k, 0])
    return np.column_stack([xy, heading])


def true_antennas(rng: np.random.Generator, sc: Scenario) -> list[TrueAntenna]:
    """The simulated hardware (:func:`rfidloc.sim.uhf.true_antennas`): the nominal pattern
    sampled with ripple, a gain offset and a pointing error per antenna."""
    n = rf.N_ANTENNAS
    return sim_uhf.true_antennas(
        rng,
        rf.antenna_azimuths_rad(n).tolist(),
        heights_m=[sc.antenna_height_m] * n,
        ripple_db=sc.pattern_ripple_db,
        gain_offset_db=sc.antenna_gain_offset_db,
        pointing_error_deg=sc.pointing_error_deg,
        nominal=maxrad_mp8906ptnf(),
    )


def simulate_sweep(
    rng: np.random.Generator,
    sc: Scenario,
    hardware: list[TrueAntenna],
    tag_robot_xy: FloatArray,
    tag_height_m: float,
    threshold_offset_db: float,
) -> tuple[NDArray[np.intp], FloatArray, NDArray[np.bool_]]:
    """One sweep of the true world (:func:`rfidloc.sim.uhf.sweep_reads`, one tag): every
    antenna x power level, with shadowing per attempt."""
    antenna, tx, read = sim_uhf.sweep_reads(
        rng,
        hardware,
        np.asarray(tag_robot_xy, dtype=float)[None, :],
        tag_height_m,
        rf.TAG_THRESHOLD_DBM + threshold_offset_db,
        power_levels_dbm=rf.POWER_LEVELS_DBM,
        ceiling_m=sc.ceiling_m,
        shadowing_db=sc.shadowing_db,
        reflection_loss_db=sc.true_reflection_loss_db,
    )
    return antenna, tx, read[:, 0]


@dataclass(frozen=True)
class PhaseHardware:
    """The true reader's constant phase offsets (rad): per antenna and for its one channel."""

    antenna_offsets_rad: FloatArray
    channel_offset_rad: float


def phase_hardware(rng: np.random.Generator) -> PhaseHardware:
    """Offsets uniform in [0, 2 pi) (:func:`rfidloc.sim.phase.offsets_rad`)."""
    ants = sim_phase.offsets_rad(rng, rf.N_ANTENNAS)
    return PhaseHardware(ants, float(sim_phase.offsets_rad(rng, 1)[0]))


def simulate_phases(
    rng: np.random.Generator,
    sc: Scenario,
    hardware: list[TrueAntenna],
    phase_hw: PhaseHardware,
    tag_robot_xy: FloatArray,
    tag_height_m: float,
    antenna: NDArray[np.intp],
    read: NDArray[np.bool_],
) -> FloatArray:
    """The phase of each attempt of one sweep (NaN where not read), one tag
    (:func:`rfidloc.sim.phase.sweep_phases` on the true world's paths)."""
    return sim_phase.sweep_phases(
        rng,
        hardware,
        np.asarray(tag_robot_xy, dtype=float)[None, :],
        tag_height_m,
        antenna,
        read[:, None],
        antenna_offsets_rad=phase_hw.antenna_offsets_rad,
        channel_offset_rad=phase_hw.channel_offset_rad,
        ceiling_m=sc.ceiling_m,
        reflection_loss_db=sc.true_reflection_loss_db,
        noise_std_rad=sc.phase_noise_std_rad,
    )[:, 0]


def variant_configs(tag_height_m: float, sc: Scenario) -> dict[str, UhfTagFilterConfig]:
    """Filters run on every trial: faithful, kld and the phase variants, each with both
    propagation models."""
    out: dict[str, UhfTagFilterConfig] = {}
    for model in MODELS:
        base = UhfTagFilterConfig(
            propagation=model, tag_height_m=tag_height_m, ceiling_height_m=sc.ceiling_m
        )
        out[f"faithful/{model}"] = base
        out[f"kld/{model}"] = UHF_TAG_PF.with_variant(base, "kld")
        for name in PHASE_VARIANTS:
            if model != "multipath" and name in MULTIPATH_ONLY:
                continue
            if name in CALIBRATED_VARIANTS:
                plugin_variant = name.removesuffix("+calibrated")
                calibrated = base.model_copy(update=CALIBRATED_READ_MODEL)
                out[f"{name}/{model}"] = UHF_TAG_PF.with_variant(calibrated, plugin_variant)
            else:
                out[f"{name}/{model}"] = UHF_TAG_PF.with_variant(base, name)
    return out


def run_trial(
    sc: Scenario,
    poses: FloatArray,
    tag: tuple[float, float, float],
    hardware: list[TrueAntenna],
    threshold_offset_db: float,
    rng: np.random.Generator,
    filter_seed: int,
    snapshot_steps: tuple[int, ...] = (),
    *,
    phase_rng: np.random.Generator | None = None,
    phase_hw: PhaseHardware | None = None,
    configs: dict[str, UhfTagFilterConfig] | None = None,
) -> TrialLog:
    """Drive the route once, feeding every variant the same odometry and reads.

    Phases come from ``phase_rng`` and ``phase_hw`` (default: seeded from ``filter_seed``),
    never from ``rng``, so the reads and odometry do not depend on them.

    The tag's filters are created at the first sweep that reads the tag (a deployed system
    starts a tag's filter on its first detection); until then estimates are NaN.
    ``snapshot_steps`` count sweeps since that start. ``configs``: the filters to run, by
    "variant/model" name (default :func:`variant_configs`).
    """
    if configs is None:
        configs = variant_configs(tag[2], sc)
    filters: dict[str, UhfTagFilter] = {}
    names = [*configs, "best_cluster/los", "best_cluster/multipath"]
    n = poses.shape[0]
    d_true, b_true = np.empty(n), np.empty(n)
    d_est = {k: np.full(n, np.nan) for k in names}
    b_est = {k: np.full(n, np.nan) for k in names}
    counts = {k: np.full(n, np.nan) for k in names}
    converged: dict[str, int | None] = dict.fromkeys(names)
    log = TrialLog(d_true, b_true, d_est, b_est, counts, converged)
    tag_xy = np.asarray(tag[:2])
    if phase_rng is None:
        phase_rng = np.random.default_rng([filter_seed, 2])
    if phase_hw is None:
        phase_hw = phase_hardware(np.random.default_rng([filter_seed, 3]))
    for k in range(n):
        if k > 0:
            odo = noisy_odometry(  # one step: the per-step rotation std enters as "per_s"
                rng,
                relative_motion(poses[k - 1], poses[k]),
                1.0,
                trans_std_frac=sc.odom_trans_std_frac,
                rot_std_per_s=sc.odom_rot_std_rad,
                rot_std_frac=sc.odom_rot_std_frac,
            )
            for f in filters.values():
                f.update_motion(*odo)
        rel = to_robot_frame(poses[k], tag_xy)
        sweep = simulate_sweep(rng, sc, hardware, rel, tag[2], threshold_offset_db)
        phase = simulate_phases(phase_rng, sc, hardware, phase_hw, rel, tag[2], *sweep[::2])
        d_true[k] = math.hypot(rel[0], rel[1])
        b_true[k] = math.atan2(rel[1], rel[0])
        if not filters and np.any(sweep[2]):
            filters = {name: UhfTagFilter(cfg, filter_seed) for name, cfg in configs.items()}
            log.start_step = k
        for name, f in filters.items():
            f.update_observation(*sweep, t=float(k), phase_rad=phase)
            ests = {name: f.estimate()}
            if name.startswith("faithful/"):
                model = name.split("/")[1]
                ests[f"best_cluster/{model}"] = f.estimate(point_estimate="best_cluster")
            for key, e in ests.items():
                err = np.array([e.x, e.y]) - rel
                log.scores.setdefault(key, StatusScore()).add(str(e.status), err, e.cov)
                d_est[key][k] = e.range_m
                b_est[key][k] = e.bearing_rad
                counts[key][k] = f.n_particles
                if converged[key] is None and e.status == "converged":
                    converged[key] = k
            if name == "faithful/multipath" and (k - (log.start_step or 0)) in snapshot_steps:
                xy, _, w = f.particles()
                log.snapshots[k] = (to_world_frame(poses[k], xy), w)
    return log


def trial_pairs(sc: Scenario) -> list[tuple[str, int]]:
    """(route, tag index) pairs whose tag stays within reach over the evaluation window."""
    pairs = []
    for route, wps in sc.routes.items():
        poses = route_poses(wps, sc.step_m, sc.n_steps)[sc.converged_after + 1 :]
        for i, tag in enumerate(sc.tags):
            d = np.hypot(poses[:, 0] - tag[0], poses[:, 1] - tag[1])
            if d.max() <= sc.max_eval_distance_m:
                pairs.append((route, i))
    return pairs


def _stats(values: FloatArray) -> tuple[float, float]:
    return (float(np.mean(values)), float(np.std(values))) if values.size else (math.nan, math.nan)


def summarise(logs: list[TrialLog], sc: Scenario, variant_key: str) -> dict[str, dict[str, Any]]:
    """Pooled post-convergence errors per range category for one variant key."""
    evaluated = [g.evaluated(sc.converged_after) for g in logs]
    d_true = np.concatenate([g.d_true[m] for g, m in zip(logs, evaluated, strict=True)])
    d_est = np.concatenate([g.d_est[variant_key][m] for g, m in zip(logs, evaluated, strict=True)])
    b_err = np.degrees(
        np.abs(
            np.concatenate(
                [
                    angle_diff(g.bearing_est[variant_key][m], g.bearing_true[m])
                    for g, m in zip(logs, evaluated, strict=True)
                ]
            )
        )
    )
    d_err = np.abs(d_true - d_est)
    rel = 100.0 * d_err / d_true
    out = {}
    masks = {"all": np.ones_like(d_true, bool), "<=4m": d_true <= NEAR_FAR_SPLIT_M}
    masks[">4m"] = ~masks["<=4m"]
    for cat, m in masks.items():
        out[cat] = {
            "range": _stats(d_err[m]),
            "rel": _stats(rel[m]),
            "bearing": _stats(b_err[m]),
            "n": int(m.sum()),
            "median_range": float(np.median(d_err[m])) if m.any() else math.nan,
            "bias_range": float(np.mean(d_est[m] - d_true[m])) if m.any() else math.nan,
            "median_bearing": float(np.median(b_err[m])) if m.any() else math.nan,
            "share_bearing_over_45": float(np.mean(b_err[m] > 45.0)) if m.any() else math.nan,
            "mean_range_without_gross": _trimmed(d_err[m], b_err[m]),
            "mean_bearing_without_gross": _trimmed(b_err[m], b_err[m]),
        }
    return out


def gross_runs(logs: list[TrialLog], sc: Scenario, variant_key: str) -> int:
    """Runs whose evaluated sweeps are mostly gross failures (bearing error > 45 deg)."""
    out = 0
    for g in logs:
        m = g.evaluated(sc.converged_after)
        if m.any():
            err = np.degrees(np.abs(angle_diff(g.bearing_est[variant_key][m], g.bearing_true[m])))
            out += int(np.mean(err > 45.0) > 0.5)
    return out


def _trimmed(values: FloatArray, bearing_err_deg: FloatArray) -> float:
    """Mean over the samples whose bearing error is at most 45 deg (no gross failure)."""
    keep = bearing_err_deg <= 45.0
    return float(np.mean(values[keep])) if keep.any() else math.nan


def _plots(
    plots_dir: Path,
    sc: Scenario,
    example: TrialLog,
    example_poses: FloatArray,
    example_tag: tuple[float, float, float],
    logs: list[TrialLog],
) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: list[Path] = []
    steps = sorted(example.snapshots)
    fig, axes = plt.subplots(2, (len(steps) + 1) // 2, figsize=(3.0 * ((len(steps) + 1) // 2), 6))
    for ax, k in zip(axes.ravel(), steps, strict=False):
        xy, _ = example.snapshots[k]
        ax.scatter(xy[:, 0], xy[:, 1], s=2, c="tab:blue", alpha=0.4)
        ax.plot(example_poses[: k + 1, 0], example_poses[: k + 1, 1], "k-", lw=1)
        ax.plot(*example_poses[k, :2], "ko", ms=4)
        ax.plot(example_tag[0], example_tag[1], "r*", ms=10)
        ax.set_xlim(-2, sc.room_m[0] + 2)
        ax.set_ylim(-2, sc.room_m[1] + 2)
        ax.set_aspect("equal")
        ax.set_title(f"step {k}", fontsize=9)
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[len(steps) :]:
        ax.axis("off")
    fig.suptitle(
        "UHF tag particle filter convergence (cf. Deyle Fig. 7), multipath, 1000 particles"
    )
    fig.tight_layout()
    p = plots_dir / "deyle_fig7_convergence.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    started = [g for g in logs if g.start_step is not None]
    n = logs[0].d_true.size
    for key in ("faithful/los", "faithful/multipath", "kld/multipath", "best_cluster/multipath"):
        if key not in logs[0].d_est:
            continue
        de = np.full((len(started), n), np.nan)
        be = np.full((len(started), n), np.nan)
        for i, g in enumerate(started):
            s0 = int(g.start_step or 0)
            de[i, : n - s0] = np.abs(g.d_true - g.d_est[key])[s0:]
            be[i, : n - s0] = np.degrees(np.abs(angle_diff(g.bearing_est[key], g.bearing_true)))[
                s0:
            ]
        a1.plot(np.nanmedian(de, axis=0), label=key)
        a2.plot(np.nanmedian(be, axis=0), label=key)
    for a, lab in ((a1, "median range error (m)"), (a2, "median bearing error (deg)")):
        a.axvline(sc.converged_after, color="grey", ls="--", lw=1)
        a.set_xlabel("sweeps since the first read (0.2 m steps)")
        a.set_ylabel(lab)
        a.set_yscale("log")
        a.legend(fontsize=7)
    fig.tight_layout()
    p = plots_dir / "deyle_error_vs_step.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(5, 4))
    pattern = maxrad_mp8906ptnf()
    d = np.linspace(0.2, 15.0, 600)
    for model in MODELS:
        paths_ = rf.image_paths(
            d,
            0.0,
            antenna_height_m=sc.antenna_height_m,
            tag_height_m=sc.antenna_height_m,
            ceiling_height_m=sc.ceiling_m,
            model=model,
        )
        need = (
            rf.TAG_THRESHOLD_DBM
            - rf.CABLE_LOSS_DB
            - rf.TAG_GAIN_DBI
            - rf.channel_gain_db(paths_, pattern)
        )
        ax.plot(d, need, label=model)
    ax.set_xlabel("distance on boresight (m)")
    ax.set_ylabel("reader power needed (dBm)")
    ax.set_ylim(0, 35)
    ax.set_title("Model read distance vs power (cf. Fig. 8)", fontsize=9)
    ax.legend()
    fig.tight_layout()
    p = plots_dir / "deyle_fig8_power_vs_distance.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def run(
    *,
    quick: bool,
    seed: int,
    plots_dir: Path | None,
    progress: Progress = no_progress,
    repeats: tuple[int, int] | None = None,
    variants: tuple[str, ...] | None = None,
) -> PaperResult:
    """Simulate the Table I experiment and return its rows. ``repeats`` (first, last): only
    those repeats of the run, with the same seeds (e.g. repeats no setting was chosen on).
    ``variants``: only these filters besides the faithful ones (the same reads and odometry;
    the report then holds the faithful table and these variants' rows)."""
    sc = Scenario()
    known = ("kld", *PHASE_VARIANTS)
    if variants is not None:
        unknown = [v for v in variants if v not in known]
        if unknown:
            raise ValueError(f"variants: {unknown[0]!r} is none of {', '.join(known)}")
    reps = range(QUICK_REPEATS if quick else FULL_REPEATS)
    if repeats is not None:
        if not 0 <= repeats[0] <= repeats[1]:
            raise ValueError(f"repeats {repeats[0]}-{repeats[1]}: need 0 <= first <= last")
        reps = range(repeats[0], repeats[1] + 1)
    n_repeats = len(reps)
    pairs = trial_pairs(sc)
    t0 = time.monotonic()
    logs: list[TrialLog] = []
    example: tuple[TrialLog, FloatArray, tuple[float, float, float]] | None = None
    snap_steps = tuple(range(1, 38, 4))
    for i_rep, rep in enumerate(reps):
        hw_rng = np.random.default_rng([seed, rep, 0])
        hardware = true_antennas(hw_rng, sc)
        offsets = hw_rng.normal(0.0, sc.threshold_spread_db, len(sc.tags))
        phase_hw = phase_hardware(np.random.default_rng([seed, rep, 2]))
        for j, (route, ti) in enumerate(pairs):
            poses = route_poses(sc.routes[route], sc.step_m, sc.n_steps)
            rng = np.random.default_rng([seed, rep, 1, j])
            want_snap = example is None
            configs = variant_configs(sc.tags[ti][2], sc)
            if variants is not None:
                keep = ("faithful", *variants)
                configs = {k: c for k, c in configs.items() if k.split("/")[0] in keep}
            log = run_trial(
                sc,
                poses,
                sc.tags[ti],
                hardware,
                float(offsets[ti]),
                rng,
                filter_seed=int(rng.integers(2**31)),
                snapshot_steps=snap_steps if want_snap else (),
                phase_rng=np.random.default_rng([seed, rep, 3, j]),
                phase_hw=phase_hw,
                configs=configs,
            )
            if want_snap and log.start_step == 0:
                example = (log, poses, sc.tags[ti])
            logs.append(log)
        progress(
            f"[deyle] repeat {i_rep + 1}/{n_repeats}: {len(logs)} runs, "
            f"{time.monotonic() - t0:.0f} s"
        )

    rows: list[Row] = []
    summaries: dict[str, dict[str, Any]] = {}
    for variant in ("faithful", "kld", "best_cluster", *PHASE_VARIANTS):
        for model in MODELS:
            if f"{variant}/{model}" not in logs[0].d_est:
                continue
            summ = summarise(logs, sc, f"{variant}/{model}")
            summaries[f"{variant}/{model}"] = summ
            for cat in RANGES:
                paper = PAPER_TABLE_I[(cat, model)]
                for key, name, unit in METRICS:
                    mean, std = summ[cat][key]
                    for stat, val, pval in (
                        ("mean", mean, paper[key][0]),
                        ("std", std, paper[key][1]),
                    ):
                        rows.append(
                            Row(
                                paper="deyle",
                                table=TABLE,
                                row={"range": cat, "model": model},
                                metric=f"{stat}_{name}",
                                unit=unit,
                                paper_value=pval,
                                ours=val,
                                variant=variant,
                            )
                        )
    particle_counts: dict[str, float] = {}
    for model in MODELS if "kld/multipath" in logs[0].d_est else ():
        cnt = float(
            np.mean(
                np.concatenate(
                    [g.n_particles[f"kld/{model}"][g.evaluated(sc.converged_after)] for g in logs]
                )
            )
        )
        particle_counts[model] = cnt
        rows.append(
            Row(
                paper="deyle",
                table=TABLE,
                row={"range": "all", "model": model},
                metric="mean_particle_count",
                unit="particles",
                paper_value=None,
                ours=cnt,
                variant="kld",
            )
        )
    for key in logs[0].converged_step:
        variant, model_name = key.split("/")
        pooled = StatusScore()
        for g in logs:
            if key in g.scores:
                pooled.merge(g.scores[key])
        rows += status_rows(
            "deyle", {"range": "all", "model": model_name}, pooled, "m", 1.0, variant
        )
    plots: list[Path] = []
    if plots_dir is not None and example is not None:
        plots = _plots(plots_dir, sc, example[0], example[1], example[2], logs)
    conv_steps = {
        k: float(np.mean([g.converged_step[k] is not None for g in logs]))
        for k in logs[0].converged_step
    }
    settings: dict[str, Any] = {
        "scenario": asdict(sc),
        "n_repeats": n_repeats,
        **({"repeats": [reps[0], reps[-1]]} if repeats is not None else {}),
        "n_runs": len(logs),
        "pairs": [f"{r}:tag{i}" for r, i in pairs],
        "filter": UhfTagFilterConfig().model_dump(mode="json", exclude={"antennas"}),
        "kld_particles": UHF_TAG_PF.config({}, "kld").particles.model_dump(mode="json"),
        "antenna": maxrad_mp8906ptnf().model_dump(mode="json"),
        "samples_after_convergence": {
            k: {c: v[c]["n"] for c in RANGES}
            for k, v in summaries.items()
            if k.startswith("faithful")
        },
        "share_runs_status_converged": conv_steps,
        "mean_particle_count_kld": particle_counts,
    }
    return PaperResult(
        paper="deyle",
        title=TITLE,
        rows=rows,
        settings=settings,
        notes_md=_notes(sc, n_repeats, logs, summaries, particle_counts)
        if variants is None
        else _short_notes(sc, n_repeats, logs, summaries),
        plots=plots,
        summary_reason=SUMMARY_REASON,
        highlights=HIGHLIGHTS,
    )


def _variant_table(logs: list[TrialLog], sc: Scenario, summaries: dict[str, dict[str, Any]]) -> str:
    """Faithful against the phase variants, multipath, all ranges."""
    lines = [
        "| variant | d_err m mean / median | theta_err deg mean / median | gross sweeps | "
        "gross runs |",
        "|---|---|---|---|---|",
    ]
    for variant in ("faithful", *PHASE_VARIANTS):
        key = f"{variant}/multipath"
        if key not in summaries:
            continue
        r = summaries[key]["all"]
        lines.append(
            f"| {variant} | {r['range'][0]:.2f} / {r['median_range']:.2f} "
            f"| {r['bearing'][0]:.1f} / {r['median_bearing']:.1f} "
            f"| {100 * r['share_bearing_over_45']:.1f} % | {gross_runs(logs, sc, key)} |"
        )
    return "\n".join(lines)


def _notes(
    sc: Scenario,
    n_repeats: int,
    logs: list[TrialLog],
    summaries: dict[str, dict[str, Any]],
    particle_counts: dict[str, float],
) -> str:
    """Setup, departures from the paper, and what the numbers of this run say."""
    f = summaries
    never = sum(g.start_step is None for g in logs)
    late_step = sc.n_steps - sc.converged_after
    late = sum(g.start_step is not None and g.start_step > late_step for g in logs)
    lines = []
    for model in MODELS:
        for cat in RANGES:
            r = f[f"faithful/{model}"][cat]
            p = PAPER_TABLE_I[(cat, model)]
            cells = [
                model,
                cat,
                str(r["n"]),
                f"{r['range'][0]:.2f} ({r['range'][0] / p['range'][0]:.2f}x)",
                f"{r['median_range']:.2f}",
                f"{r['mean_range_without_gross']:.2f}",
                f"{r['bias_range']:+.2f}",
                f"{r['bearing'][0]:.1f} ({r['bearing'][0] / p['bearing'][0]:.2f}x)",
                f"{r['median_bearing']:.1f}",
                f"{r['mean_bearing_without_gross']:.1f}",
                f"{100 * r['share_bearing_over_45']:.1f} %",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    head = (
        "| model | range | n | mean d_err m | median | w/o gross | bias m "
        "| mean theta_err deg | median | w/o gross | gross |"
    )
    table = "\n".join([head, "|---" * 11 + "|", *lines])

    def ratio(variant: str, model: str, key: str) -> str:
        v = f[f"{variant}/{model}"]["all"][key][0] / f[f"faithful/{model}"]["all"][key][0]
        return f"{v:.2f}"

    n_pairs = len(logs) // n_repeats
    odo_rot = math.degrees(sc.odom_rot_std_rad)
    conv_m = sc.converged_after * sc.step_m
    pc_mp, pc_los = particle_counts["multipath"], particle_counts["los"]
    cal = CALIBRATED_READ_MODEL
    paras = [
        f"""**Setup (simulation of Sec. VI).** Room {sc.room_m[0]:g} m x {sc.room_m[1]:g} m,
ceiling {sc.ceiling_m} m, floor and ceiling the only reflectors (the paper's "primary sources
of multipath"). The robot carries 6 MP8906PTNF patches at 60 deg spacing,
{sc.antenna_height_m} m above the floor (not given in the paper), and sweeps 6 antennas x 9
power levels (5-30 dBm in 3.125 dB steps) after every {sc.step_m} m step. Three routes of
{sc.n_steps} steps (two straight 8 m drives along the room, one L with a 90 deg turn), eight
tags at 0.8-1.2 m height spread over the room; a (route, tag) pair is used when the tag stays
within {sc.max_eval_distance_m} m of the robot over the second half of the route
({n_pairs} pairs), {n_repeats} repeats with fresh hardware, tag sensitivities, odometry and
fading: {len(logs)} runs. Odometry error: {100 * sc.odom_trans_std_frac:g} % of the step
(std, per axis), {odo_rot:g} deg + {100 * sc.odom_rot_std_frac:g} % of the turn per step.
The filter's own motion noise is wider (10 % + 2 cm, 10 % + 0.02 rad), as is usual.""",
        f"""**A tag's filter starts at its first read** (a deployed system creates the filter on
first detection; the paper's logs began with the tag in view), with 1000 particles uniform over
20 m x 20 m around the robot. **"After convergence"** means every sweep from the
{sc.converged_after}th after the start ({conv_m:g} m of travel) to the end of the run; the
errors of those sweeps are pooled and split by the true distance at each sweep (<= 4 m /
> 4 m). {never} runs never read the tag and {late} started too late to be evaluated.""",
        f"""**The simulated world is not the filter's model** (fixed once, not tuned): per-tag
power-up threshold spread N(0, {sc.threshold_spread_db} dB) (tag-to-tag sensitivity and
orientation); per-attempt log-normal fading N(0, {sc.shadowing_db} dB); every antenna's true
pattern is the nominal one sampled every 5 deg with a smooth random ripple of
{sc.pattern_ripple_db} dB RMS in each cut, a gain offset N(0, {sc.antenna_gain_offset_db} dB)
and a pointing error N(0, {sc.pointing_error_deg} deg); the true world always has the ground
and ceiling bounce, with {sc.true_reflection_loss_db} dB loss per bounce (the filter's
multipath model assumes the paper's plain 0 dB sum, its LOS model no bounce at all). Antenna
model: 8.5 dBi boresight (datasheet 8.5 dBic; no polarisation term, as in the paper), 70 x 50
deg half-power beamwidths (paper), 20 dB front-back ratio (typical, not given), main lobe
Gaussian in dB. The 30 dBm direct read range on boresight is then 8.25 m.""",
        """**How close are we?** Faithful variant, per row: samples, mean range error (ratio to
the paper's mean), median, mean without gross failures (bearing error > 45 deg), mean signed
range error (estimate - truth); the same for bearing (deg); and the share of gross failures:""",
        table,
        """The medians and the means without gross failures sit near the paper's means; the
means are pulled up, and the standard deviations far above the paper's, by a minority of runs
in which the filter settles on a wrong position. These are tags whose true sensitivity is worse
than the model's (positive threshold offset) and which are read only at the top one or two
power levels at 4-7 m: with 3.125 dB between levels there is little range information there
(4 m to 8 m is only 6 dB of path loss), so the estimate drifts outwards or to the wrong side.
The paper reports ground truth for a handful of tags in one room and shows no such failures
(its std of theta_err is about 4 deg); our pool deliberately contains weak tags near the edge
of the read range, which is why the std rows, the bearing means and the multipath range means
miss the paper by more than 1.5x. Unlike the paper, where both columns agree, the LOS model
does better here: the multipath model's plain power sum over-predicts the true world's bounce
power (2 dB loss per bounce), so it over-estimates range (positive bias) and, where range
information is thin, errs outwards into the large unobserved region; the LOS model
under-predicts, errs inwards, and its errors stay bounded. Which model wins thus hinges on the
true reflection loss, which the paper does not give; we fixed it once at 2 dB and did not tune
it.""",
        f"""**Improved variants** (same runs, same reads). "kld": KLD-adaptive particle count
with 1 m bins, pf_err 0.15, pf_z 0.99, 20-1000 particles and resampling only when ESS < N/2
(chosen once on a pilot with seed 100; with per-sweep resampling, pf_err 0.1-0.2 lost up to
15 % accuracy through genetic drift of small clouds). Mean particle count after convergence:
{pc_mp:.0f} (multipath), {pc_los:.0f} (LOS); the paper says fewer than 40 suffice (a remark,
not a measured table value, so that row carries no paper value). Mean range error
kld/faithful: {ratio("kld", "multipath", "range")} (multipath),
{ratio("kld", "los", "range")} (LOS); mean bearing error: {ratio("kld", "multipath", "bearing")}
and {ratio("kld", "los", "bearing")}. "best_cluster": AMCL's heaviest-cluster mean instead of
the overall mean, from the faithful filters' particles (range error ratio
{ratio("best_cluster", "multipath", "range")} multipath).""",
        f"""**Phase variants** (not in the paper). Every read also carries the round-trip
phase of the true world (direct and bounce paths summed as complex amplitudes, offsets per
antenna and channel, {sc.phase_noise_std_rad:g} rad reader noise; its own generators, so the
rows above are the same with or without it). "phase" weighs the particles, once the cloud has
converged, by the phase difference between successive looks of one antenna and the odometry's
antenna displacement (von Mises, P1-P2 of the core module); "phase+tempered" does so from the
first sweep with eq. 2's log-likelihood multiplied by 0.3. Mean range error phase/faithful
(multipath): {ratio("phase", "multipath", "range")}, bearing {
            ratio("phase", "multipath", "bearing")
        }; phase+tempered: {ratio("phase+tempered", "multipath", "range")} and
{ratio("phase+tempered", "multipath", "bearing")}. Successive looks 0.2 m apart measure the
range rate, hence bearing, well (median bearing error falls from about 5 to under 3 deg),
but range only through the slow change of bearing along the drive, which the odometry's
heading noise blurs; the wrong-position runs stay.""",
        f"""**"phase+aperture"** weighs by the phase from the first sweep, each look scored
given the window of that antenna's last looks with the unknown offset marginalised (P4 of
the core module), each particle's von Mises widened by how much the predicted phase varies
over its share of the cloud (P3: no stripes are picked between sparse particles).
**"phase+sensitivity"** uses P1-P3 from the first sweep and gives every particle its own
offset of the tag's power-up threshold (N(0, 2 dB), a slow random walk along the drive):
eq. 2 keeps the bearing information of which antennas read at which relative power, but no
longer fixes the range through the tag's unknown sensitivity. **"phase+sensitivity+4k"** is
the same with 4000 particles (4x the cost per sweep; run with the multipath model only);
**"phase+sensitivity+disc"** starts those 4000 particles over a disc of 12 m radius instead
of the 20 m square, whose 10 m half side leaves out the tags first read 10-11 m ahead (no
particle starts at the tag, and the phase's alias behind the robot wins).
**"faithful+calibrated"** and **"phase+sensitivity+disc+calibrated"** run those filters on
the read/no-read model `rfidloc calibrate --read-model-fit likelihood` fits from a simulated
survey drive of the deyle-room world (its own hardware and reference tags): threshold
{cal["tag_threshold_dbm"]:g} dBm, {cal["reflection_loss_db"]:g} dB per bounce (the world's
is {sc.true_reflection_loss_db:g} dB).
Multipath model, all ranges
(mean / median; gross: bearing error > 45 deg, share of sweeps and runs mostly gross, of
{len(logs)}):""",
        _variant_table(logs, sc, summaries),
        f"""Rerun: `rfidloc reproduce deyle --json out.json --plots plots/` ({FULL_REPEATS}
repeats; add `--quick` for {QUICK_REPEATS}, `--seed N` for another seed).""",
    ]
    return "\n\n".join(paras) + "\n"


def _short_notes(
    sc: Scenario, n_repeats: int, logs: list[TrialLog], summaries: dict[str, dict[str, Any]]
) -> str:
    """The notes of a run restricted to some variants: the faithful and the variants' table."""
    return (
        f"""A run of {n_repeats} repeats ({len(logs)} runs) restricted to some variants (the
same reads and odometry as the full run's). Multipath model, all ranges (mean / median; gross:
bearing error > 45 deg, share of sweeps and runs mostly gross, of {len(logs)}):

"""
        + _variant_table(logs, sc, summaries)
        + "\n"
    )
