"""Estimator benchmarks, each against a baseline run side by side in the same process.

* ``map_match``: Saab & Msheik's matcher (Q=100, M=3, d 1-10 m, phi 0-70 deg): the k-d tree
  search (:meth:`PowerMap.match_batch`) against the paper's full-table scan (eq. 14 over every
  cell), with the identical cell required on every random noisy query.
* ``uhf_update``: Deyle et al.'s tag filter (N=1000, 6 antennas x 9 power levels, ground and
  ceiling bounce): :meth:`UhfTagFilter.update_observation` and its sweep likelihood alone
  against :func:`onepass_sweep_weights`, a straightforward vectorised NumPy evaluation of
  eqs. 2-5 (all attempts in one pass, the smallest powering level once per particle and
  antenna); the weights must agree to 1e-9 relative. Main rows for the default (compiled)
  filter, ``..._numpy_kernel`` rows for ``kernel="numpy"``, and one row against
  :func:`naive_sweep_weights` (one array pass per attempt).
* ``mcl_step``: Mi & Takahashi's MCL (500 particles, 8 readers, combination likelihood,
  Algorithm 1) against the same model written on the ``pfilter`` library, on the same
  simulated odometry and detections, at equal accuracy; the main rows are the fastest of
  the ``kernel="numpy"`` and ``kernel="numba"`` steps, ``..._numpy_kernel`` (or
  ``..._numba_kernel``) rows the other one, and ``steps_per_s_vs_numpy`` the fastest
  against the same model in plain NumPy (``kernel="numpy"``).
* Scaling of the cost per update with the particle count and with the number of entities,
  plotted, plus memory per particle and per cached matching table.
"""

from __future__ import annotations

import math
import os
import statistics
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rfidloc.bench.common import BenchRow, Progress, interleaved_seconds, row
from rfidloc.core import rf
from rfidloc.core.antenna import PatchPattern
from rfidloc.core.estimators.hf_mcl import HfMcl, HfMclConfig, log_likelihood
from rfidloc.core.estimators.map_match import MapMatchConfig, MapMatcher, PowerMap, PowerMapCache
from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter, UhfTagFilterConfig
from rfidloc.core.hf import TagField, cross_layout_8, tag_lattice
from rfidloc.core.particles import ParticleFilterConfig
from rfidloc.reproduce import mi
from rfidloc.sim.motion import noisy_odometry, relative_motion

FloatArray = NDArray[np.float64]

# --------------------------------------------------------------------------- map matching

#: The issue's geometry. Tags 0.2 m apart on an L (a plausible object of Saab & Msheik's
#: Fig. 2; the paper does not fix the spacing); shadowing 1 dB on the queries.
MAP_TAGS_XY: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.2, 0.0), (0.0, 0.2))
MAP_NOISE_DB = 1.0


def map_match_config(q_levels: int = 100) -> MapMatchConfig:
    """Q=100, M=3, d from 1 to 10 m, phi from 0 to 70 degrees."""
    return MapMatchConfig(
        tags_xy=MAP_TAGS_XY,
        d_min_m=1.0,
        d_max_m=10.0,
        phi_min_deg=0.0,
        phi_max_deg=70.0,
        q_levels=q_levels,
    )


def noisy_queries(pm: PowerMap, n: int, rng: np.random.Generator) -> FloatArray:
    """Readings (n, M): the modelled RSSI of random cells plus Gaussian shadowing."""
    cells = rng.integers(0, pm.n_cells, n)
    return pm.powers[:, cells].T + rng.normal(0.0, MAP_NOISE_DB, (n, pm.powers.shape[0]))


def bench_map_match(quick: bool, seed: int, progress: Progress) -> list[BenchRow]:
    """k-d tree vs full scan: matches/s, identical cells, per-query and batched."""
    rng = np.random.default_rng([seed, 1])
    t0 = time.perf_counter()
    pm = PowerMap(map_match_config().geometry())
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    _ = pm.tree, pm.distinct_tree
    tree_s = time.perf_counter() - t0
    n_check = 200 if quick else 10_000
    queries = noisy_queries(pm, n_check, rng)
    progress(f"map_match: {pm.n_cells} cells; scanning {n_check} queries for the identity check")
    t0 = time.perf_counter()
    k_scan, e_scan = pm.match_batch(queries, "scan")
    scan_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    k_kd, e_kd = pm.match_batch(queries, "kdtree")
    kd_s = time.perf_counter() - t0
    mismatches = int(np.count_nonzero(k_scan != k_kd))
    e_diff = float(np.max(np.abs(e_scan - e_kd)))
    # Side by side: alternate a scan block and a k-d block of the same queries.
    n_scan = 20 if quick else 50
    block = queries[:n_scan]
    many = queries
    t_kd, t_scan = interleaved_seconds(
        lambda: pm.match_batch(many, "kdtree"),
        lambda: pm.match_batch(block, "scan"),
        repeats=3 if quick else 5,
    )
    rate_kd = many.shape[0] / t_kd
    rate_scan = block.shape[0] / t_scan
    single = queries[:200]
    t_single, t_scan2 = interleaved_seconds(
        lambda: [pm.match_kdtree(r) for r in single],
        lambda: pm.match_batch(block, "scan"),
        repeats=3 if quick else 5,
    )
    common: dict[str, Any] = {
        "cells": pm.n_cells,
        "queries_checked": n_check,
        "mismatches": mismatches,
        "max_abs_error_difference_db": e_diff,
        "check_scan_matches_per_s": n_check / scan_s,
        "check_kdtree_matches_per_s": n_check / kd_s,
        "table_build_s": build_s,
        "tree_build_s": tree_s,
    }
    return [
        row("map_match", "matches_per_s", "matches/s", rate_kd, rate_scan, **common),
        row(
            "map_match",
            "matches_per_s_single_query",
            "matches/s",
            len(single) / t_single,
            block.shape[0] / t_scan2,
            note="one query per call (the service's per-object path)",
        ),
        row("map_match", "mismatched_cells", "count", float(mismatches), None, **common),
    ]


# --------------------------------------------------------------------------- UHF filter


def uhf_config(n_particles: int = 1000, *, resample: bool = True) -> UhfTagFilterConfig:
    """The faithful filter (6 antennas, multipath) with N particles; optionally no resampling
    (to compare weights after an update)."""
    pf = ParticleFilterConfig(
        min_particles=n_particles,
        max_particles=n_particles,
        resample_interval=1 if resample else 1_000_000_000,
    )
    return UhfTagFilterConfig(particles=pf)


def sweep_for(
    flt: UhfTagFilter, tag_xy: tuple[float, float], rng: np.random.Generator, flip: float = 0.1
) -> tuple[NDArray[np.intp], FloatArray, NDArray[np.bool_]]:
    """A full sweep (6 antennas x 9 power levels) of a tag at ``tag_xy``: the model's
    read/no-read outcome with a ``flip`` share of outcomes inverted (measurement noise)."""
    n_ant = len(flt.config.antennas)
    ant = np.repeat(np.arange(n_ant), len(rf.POWER_LEVELS_DBM))
    tx = np.tile(np.asarray(rf.POWER_LEVELS_DBM), n_ant)
    need = flt.required_tx_dbm(np.asarray([tag_xy]))[0]
    read = need[ant] <= tx
    read ^= rng.random(read.size) < flip
    return ant.astype(np.intp), tx, read


def naive_sweep_weights(
    cfg: UhfTagFilterConfig,
    xy: FloatArray,
    prior_w: FloatArray,
    antenna: NDArray[np.intp],
    tx_power_dbm: FloatArray,
    read: NDArray[np.bool_],
) -> FloatArray:
    """The baseline: eqs. 2-5 evaluated straightforwardly, one array pass per attempt.

    For each attempt (antenna, power level): the three image-method paths (direct, ground
    and ceiling bounce), the antenna gain along each, Friis path loss (eq. 5), the incident
    power summed as linear power over the paths (eq. 3), the power-up test ``P_inc >= P_th``
    (eq. 4) and the factor p_hit or p_miss (eq. 2). Returns the normalised posterior weights.
    """
    w = prior_w.copy()
    p_th_w = rf.dbm_to_watts(cfg.tag_threshold_dbm)
    cl = rf.db_to_linear(cfg.cable_loss_db)
    g_tag = rf.db_to_linear(cfg.tag_gain_dbi)
    gamma = rf.db_to_linear(-cfg.reflection_loss_db)
    images = [(cfg.tag_height_m, 0), (-cfg.tag_height_m, 1)]
    images.append((2.0 * cfg.ceiling_height_m - cfg.tag_height_m, 1))
    if cfg.propagation == "los":
        images = images[:1]
    for a, p_dbm, rd in zip(antenna.tolist(), tx_power_dbm.tolist(), read.tolist(), strict=True):
        mount = cfg.antennas[a]
        dx = xy[:, 0] - mount.x_m
        dy = xy[:, 1] - mount.y_m
        horiz = np.hypot(dx, dy)
        az = (np.arctan2(dy, dx) - mount.azimuth_rad + np.pi) % (2.0 * np.pi) - np.pi
        p_inc = np.zeros(xy.shape[0])
        for z, bounces in images:
            dz = z - mount.height_m
            length = np.hypot(horiz, dz)
            el = np.arctan2(dz, horiz)
            g_rdr = rf.db_to_linear(mount.pattern.gain_db(az, el))
            pl = rf.friis_path_loss(length, cfg.frequency_hz)
            p_inc += rf.dbm_to_watts(p_dbm) * cl * g_rdr * pl * g_tag * gamma**bounces
        powered = p_inc >= p_th_w
        w *= np.where(powered == rd, cfg.p_hit, cfg.p_miss)
    return w / w.sum()


def onepass_sweep_weights(
    cfg: UhfTagFilterConfig,
    xy: FloatArray,
    prior_w: FloatArray,
    antenna: NDArray[np.intp],
    tx_power_dbm: FloatArray,
    read: NDArray[np.bool_],
) -> FloatArray:
    """The baseline: eqs. 2-5 as a straightforward vectorised NumPy evaluation in one pass.

    The smallest powering transmit level (eq. 4 solved for P_rdr) once per particle and
    antenna, over all antennas and the image paths at once (arrays paths x antennas x
    particles: pattern gain, Friis loss (eq. 5), reflection loss, summed as linear power,
    eq. 3); then every attempt of the sweep compared at once and eq. 2's factors applied.
    Returns the normalised posterior weights.
    """
    mounts = cfg.antennas
    pats = [m.pattern for m in mounts]
    if not all(isinstance(p, PatchPattern) for p in pats):
        raise ValueError("the one-pass baseline evaluates patch patterns")
    # geometry once per antenna position (co-located antennas share it), pattern per antenna
    spots = sorted({(m.x_m, m.y_m, m.height_m) for m in mounts})
    spot = np.array([spots.index((m.x_m, m.y_m, m.height_m)) for m in mounts])
    sx, sy, sz = (np.array(v)[:, None] for v in zip(*spots, strict=True))
    bore = np.array([m.azimuth_rad for m in mounts])[:, None]
    g0, hbw, vbw, fb = (
        np.array([getattr(p, f) for p in pats])[None, :, None]
        for f in ("boresight_gain_dbi", "hpbw_h_deg", "hpbw_v_deg", "front_back_db")
    )
    h = cfg.tag_height_m
    z = [h] if cfg.propagation == "los" else [h, -h, 2.0 * cfg.ceiling_height_m - h]
    bounces = np.array([0.0, 1.0, 1.0][: len(z)])[:, None, None]
    dx = xy[:, 0][None, :] - sx  # (S, N)
    dy = xy[:, 1][None, :] - sy
    horiz = np.hypot(dx, dy)[None]  # (1, S, N)
    az = np.degrees((np.arctan2(dy, dx)[spot] - bore + np.pi) % (2.0 * np.pi) - np.pi)[None]
    dz = np.asarray(z)[:, None, None] - sz[None]  # (P, S, 1)
    dist = np.maximum(np.hypot(horiz, dz), rf.MIN_PATH_LENGTH_M)  # (P, S, N)
    el = np.degrees(np.arctan2(dz, horiz))[:, spot]  # (P, A, N)
    friis = 20.0 * np.log10(rf.SPEED_OF_LIGHT_M_S / (4.0 * np.pi * dist * cfg.frequency_hz))
    loss = np.minimum(12.0 * ((az / hbw) ** 2 + (el / vbw) ** 2), fb)
    per_path = g0 - loss + friis[:, spot] - cfg.reflection_loss_db * bounces
    gain = 10.0 * np.log10(np.sum(10.0 ** (per_path / 10.0), axis=0))  # (A, N)
    base = cfg.tag_threshold_dbm - cfg.cable_loss_db - cfg.tag_gain_dbi
    required = (base - gain).T  # (N, A): the smallest powering level
    wrong = np.count_nonzero((required[:, antenna] <= tx_power_dbm) != read, axis=1)
    log_w = np.log(prior_w) + (antenna.size - wrong) * math.log(cfg.p_hit)
    log_w += wrong * math.log(cfg.p_miss)
    w = np.exp(log_w - log_w.max())
    return w / w.sum()


UHF_KERNELS = ("numba", "numpy")


def _medians_side_by_side(fns: dict[str, Callable[[], Any]], repeats: int) -> dict[str, float]:
    """Median seconds per call of each function, called in turn (rotated) ``repeats`` times,
    so every one sees the same machine load."""
    names = list(fns)
    times: dict[str, list[float]] = {k: [] for k in names}
    for r in range(repeats):
        j = r % len(names)
        for k in names[j:] + names[:j]:
            t0 = time.perf_counter()
            fns[k]()
            times[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def _uhf_check(seed: int, rng: np.random.Generator, n_checks: int) -> dict[str, float]:
    """Largest relative weight difference of each kernel's filter against both baselines,
    over fresh filters without resampling, three sweeps each."""
    tag = (3.0, 1.5)
    out = {f"{k}_vs_{b}": 0.0 for k in UHF_KERNELS for b in ("onepass", "per_attempt")}
    for kernel in UHF_KERNELS:
        cfg = uhf_config(resample=False).model_copy(update={"kernel": kernel})
        for i in range(n_checks):
            flt = UhfTagFilter(cfg, seed=seed + i)
            xy, _, w = flt.particles()
            for _ in range(3):
                ant, tx, rd = sweep_for(flt, tag, rng)
                refs = {
                    "onepass": onepass_sweep_weights(flt.config, xy, w, ant, tx, rd),
                    "per_attempt": naive_sweep_weights(flt.config, xy, w, ant, tx, rd),
                }
                flt.update_observation(ant, tx, rd)
                _, _, w = flt.particles()
                for b, ref in refs.items():
                    key = f"{kernel}_vs_{b}"
                    out[key] = max(out[key], float(np.max(np.abs(w - ref) / ref)))
    return out


def bench_uhf_update(quick: bool, seed: int, progress: Progress) -> list[BenchRow]:
    """The tag filter's update and its sweep likelihood alone against the one-pass NumPy
    baseline (and the per-attempt form), all timed in turn in one loop; identical weights to
    1e-9 relative. Main rows: the default (compiled) filter; ``..._numpy_kernel`` rows: the
    NumPy reference."""
    rng = np.random.default_rng([seed, 2])
    tag = (3.0, 1.5)
    diffs = _uhf_check(seed, rng, 3 if quick else 10)
    progress(
        "uhf_update: weights agree to "
        + ", ".join(f"{v:.2e} ({k})" for k, v in diffs.items())
        + " relative"
    )
    for k, v in diffs.items():
        if not v <= 1e-9:
            raise AssertionError(f"UHF weights ({k}) differ: {v:.3e}")
    filters = {k: UhfTagFilter(uhf_config().model_copy(update={"kernel": k}), seed=seed)
               for k in UHF_KERNELS}  # fmt: skip
    sweeps = [sweep_for(filters["numba"], tag, rng) for _ in range(8)]
    xy0, _, w0 = filters["numba"].particles()
    likelihood = UhfTagFilter(uhf_config(resample=False), seed=seed)
    counter = iter(range(10**12))

    def update(f: UhfTagFilter) -> Callable[[], None]:
        return lambda: f.update_observation(*sweeps[next(counter) % len(sweeps)])

    def weights() -> None:  # the kernel alone: counts, eq. 2, normalised weights
        ll = likelihood.sweep_log_likelihood(xy0, *sweeps[0])
        e = np.exp(np.log(w0) + ll - ll.max())
        e /= e.sum()

    fns: dict[str, Callable[[], Any]] = {f"update_{k}": update(f) for k, f in filters.items()}
    fns["weights"] = weights
    fns["onepass"] = lambda: onepass_sweep_weights(likelihood.config, xy0, w0, *sweeps[0])
    for fn in fns.values():  # warm-up (the compiled kernel loads its cache)
        fn()
    reps = 30 if quick else 200
    t = _medians_side_by_side(fns, reps)
    t["per_attempt"] = _medians_side_by_side(
        {"a": lambda: naive_sweep_weights(likelihood.config, xy0, w0, *sweeps[0])},
        3 if quick else 10,
    )["a"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    common: dict[str, Any] = {"particles": 1000, "attempts_per_sweep": int(sweeps[0][0].size),
              "repeats": reps, "loadavg_1min": load}  # fmt: skip
    rows = [
        row("uhf_update", "updates_per_s", "updates/s", 1 / t["update_numba"], 1 / t["onepass"],
            kernel="numba", baseline_form="one-pass NumPy", **common,
            note="ours: update_observation (sweep likelihood, weights, recovery monitor, "
            "low-variance resampling, status); the baseline only computes the weights"),
        row("uhf_update", "time_per_update", "us", t["update_numba"] * 1e6, t["onepass"] * 1e6,
            lower_is_better=True, kernel="numba"),
        row("uhf_update", "weights_per_s", "weights/s", 1 / t["weights"], 1 / t["onepass"],
            kernel="numba", baseline_form="one-pass NumPy", **common,
            note="like for like: the compiled sweep likelihood and normalised weights"),
        row("uhf_update", "time_per_weights", "us", t["weights"] * 1e6, t["onepass"] * 1e6,
            lower_is_better=True, kernel="numba"),
        row("uhf_update", "updates_per_s_numpy_kernel", "updates/s", 1 / t["update_numpy"],
            1 / t["onepass"], kernel="numpy", baseline_form="one-pass NumPy", **common),
        row("uhf_update", "time_per_update_numpy_kernel", "us", t["update_numpy"] * 1e6,
            t["onepass"] * 1e6, lower_is_better=True, kernel="numpy"),
        row("uhf_update", "updates_per_s_vs_per_attempt", "updates/s", 1 / t["update_numba"],
            1 / t["per_attempt"], kernel="numba", baseline_form="one array pass per attempt",
            note="the per-attempt form, timed after the others"),
        row("uhf_update", "max_rel_weight_difference", "ratio",
            max(v for k, v in diffs.items() if k.startswith("numba")), None, differences=diffs),
        row("uhf_update", "max_rel_weight_difference_numpy_kernel", "ratio",
            max(v for k, v in diffs.items() if k.startswith("numpy")), None),
    ]  # fmt: skip
    return rows


# --------------------------------------------------------------------------- HF MCL


@dataclass(frozen=True)
class McLRun:
    """A recorded drive: odometry (T, 3), detections per step and the true poses (T+1, 3)."""

    odometry: FloatArray
    detections: list[list[tuple[int, int]]]
    truth: FloatArray
    tag_map: FloatArray


MCL_DENSITY = 100  # tags/m^2 (Table 3/4 middle density: a 0.1 m lattice)


def mcl_config(n_particles: int = 500) -> HfMclConfig:
    """Algorithm 1 with 8 readers and the combination likelihood, known start (tracking)."""
    case = mi.Case("bench", 8, MCL_DENSITY, "combination")
    start = mi.LOOP[0]
    return case.config().model_copy(
        update={
            "filter": ParticleFilterConfig(min_particles=n_particles, max_particles=n_particles),
            "initial_pose": (start[0], start[1], 0.0),
        }
    )


def record_mcl_run(seed: int, edges: int) -> McLRun:
    """Drive ``edges`` edges of the Mi reproduction's loop with noisy odometry (eq. 1's
    sigma * dt, :func:`rfidloc.sim.motion.noisy_odometry`) and eq. 5 detections, as
    :func:`rfidloc.reproduce.mi.simulate` does (nominal tag lattice, no installation jitter)."""
    rng = np.random.default_rng([seed, 3])
    route = mi.make_route(edges, None)
    layout = cross_layout_8()
    tags = tag_lattice(MCL_DENSITY, mi.FIELD_M, mi.FIELD_M)
    field = TagField(tags)
    poses = route.poses
    odo = np.zeros((poses.shape[0] - 1, 3))
    dets: list[list[tuple[int, int]]] = []
    for k in range(1, poses.shape[0]):
        odo[k - 1] = noisy_odometry(
            rng,
            relative_motion(poses[k - 1], poses[k]),
            mi.DT_S,
            trans_std_per_s=mi.MOTION_SIGMA[0],
            rot_std_per_s=mi.MOTION_SIGMA[2],
        )
        dets.append(field.detect(poses[k], layout))
    return McLRun(odo, dets, poses, tags)


def run_ours(run: McLRun, cfg: HfMclConfig, seed: int) -> FloatArray:
    """HfMcl over the recording; returns the estimated (x, y) per step."""
    mcl = HfMcl(cfg, run.tag_map, seed=seed)
    est = np.empty((run.odometry.shape[0], 2))
    for k, (o, d) in enumerate(zip(run.odometry, run.detections, strict=True)):
        mcl.update_motion(float(o[0]), float(o[1]), float(o[2]))
        mcl.update_observation(d)
        e = mcl.estimate()
        est[k] = (e.x, e.y)
    return est


class PfilterMcl:
    """The same model (Algorithm 1, eqs. 1, 2, 4, 6) written on ``pfilter.ParticleFilter``.

    The library does the dynamics, noise, weighting, normalisation and systematic (low
    variance) resampling; reinitialisation of particles whose likelihood is below alpha
    (eq. 4) is done on its particle array after each update, as Algorithm 1 steps 11-13.
    ``pfilter`` draws from NumPy's global generator, seeded here.
    """

    def __init__(self, cfg: HfMclConfig, tag_map: FloatArray, seed: int) -> None:
        import pfilter

        self.cfg = cfg
        self.tags = tag_map
        self.readers = np.asarray(cfg.reader_positions_m)
        self.sigma = cfg.sigma_m
        x0, y0, t0 = cfg.initial_pose or (0.0, 0.0, 0.0)
        sx, sy, st = cfg.initial_std
        np.random.seed(seed)
        n = cfg.filter.max_particles
        self.step_sigma = np.asarray(cfg.motion_sigma) * cfg.update_period_s

        def prior(n: int) -> FloatArray:
            return np.column_stack(
                [
                    np.random.normal(x0, sx, n),
                    np.random.normal(y0, sy, n),
                    np.random.normal(t0, st, n),
                ]
            )

        def dynamics(x: FloatArray, odo: FloatArray, **_: Any) -> FloatArray:
            c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
            out = x.copy()
            out[:, 0] += c * odo[0] - s * odo[1]
            out[:, 1] += s * odo[0] + c * odo[1]
            out[:, 2] = (x[:, 2] + odo[2] + np.pi) % (2.0 * np.pi) - np.pi
            return out

        def noise(x: FloatArray, **_: Any) -> FloatArray:
            return pfilter.gaussian_noise(x, self.step_sigma)

        def weight(x: FloatArray, observed: Any, det: NDArray[np.intp], **_: Any) -> FloatArray:
            ll = self.log_lik(x, det)
            return np.exp(ll - ll.max())

        self._dynamics, self._noise = dynamics, noise
        self.pf = pfilter.ParticleFilter(
            prior_fn=prior,
            n_particles=n,
            observe_fn=lambda x, **_: x,
            dynamics_fn=dynamics,
            noise_fn=noise,
            internal_weight_fn=weight,
            weight_fn=lambda h, y, **_: np.ones(h.shape[0]),
            resample_fn=pfilter.systematic_resample,
        )

    def log_lik(self, x: FloatArray, det: NDArray[np.intp]) -> FloatArray:
        """log prod p(tag_j, r_i) at each particle's reader positions (eqs. 2, 6)."""
        c = np.cos(x[:, 2])[:, None]
        s = np.sin(x[:, 2])[:, None]
        rx, ry = self.readers[det[:, 0], 0][None, :], self.readers[det[:, 0], 1][None, :]
        wx = c * rx - s * ry + x[:, 0:1]
        wy = s * rx + c * ry + x[:, 1:2]
        d2 = (wx - self.tags[det[:, 1], 0]) ** 2 + (wy - self.tags[det[:, 1], 1]) ** 2
        ll = log_likelihood(d2, self.cfg.likelihood, self.sigma, self.cfg.likelihood_beta)
        return ll.sum(axis=1)

    def step(self, odo: FloatArray, detections: list[tuple[int, int]]) -> tuple[float, float]:
        """One sampling period; returns the weighted-mean (x, y) (eq. 3)."""
        pf = self.pf
        if not detections:  # Algorithm 1: no detection, no belief update
            pf.particles = self._noise(self._dynamics(pf.particles, odo))
            # the same outputs as a library update: mean and covariance of the state
            pf.mean_state = np.sum(pf.particles.T * pf.weights, axis=-1).T
            pf.cov_state = np.cov(pf.particles, rowvar=False, aweights=pf.weights)
            return float(pf.mean_state[0]), float(pf.mean_state[1])
        det = np.asarray(detections, dtype=np.intp)
        with np.errstate(divide="ignore", invalid="ignore"):  # pfilter's entropy of zeros
            pf.update(None, odo=odo, det=det)
        mean = pf.mean_state
        if self.cfg.reinit:  # eq. 4 for resampled particles whose likelihood is below alpha
            ll = self.log_lik(pf.particles, det)
            low = np.flatnonzero(ll < math.log(self.cfg.reinit_alpha))
            if low.size:
                pick = np.random.randint(0, det.shape[0], low.size)
                th = np.random.uniform(-np.pi, np.pi, low.size)
                r = self.readers[det[pick, 0]]
                t = self.tags[det[pick, 1]]
                pf.particles[low, 0] = t[:, 0] - (np.cos(th) * r[:, 0] - np.sin(th) * r[:, 1])
                pf.particles[low, 1] = t[:, 1] - (np.sin(th) * r[:, 0] + np.cos(th) * r[:, 1])
                pf.particles[low, 2] = th
        return float(mean[0]), float(mean[1])


def run_pfilter(run: McLRun, cfg: HfMclConfig, seed: int) -> FloatArray:
    """The pfilter model over the recording; returns the estimated (x, y) per step."""
    m = PfilterMcl(cfg, run.tag_map, seed)
    est = np.empty((run.odometry.shape[0], 2))
    for k, (o, d) in enumerate(zip(run.odometry, run.detections, strict=True)):
        est[k] = m.step(o, d)
    return est


def mean_error_mm(run: McLRun, est: FloatArray) -> float:
    """Mean horizontal position error over the drive, mm."""
    return float(np.mean(np.hypot(*(est - run.truth[1:, :2]).T)) * 1000.0)


MCL_KERNELS = ("numpy", "numba")


def bench_mcl_step(quick: bool, seed: int, progress: Progress) -> list[BenchRow]:
    """HfMcl (each kernel) vs pfilter: steps/s on the same recordings, and mean error of each.

    Per recording the three run back to back, in an order rotated from one recording and
    repeat to the next; each one's time on a recording is the best of the repeats (the least
    disturbed by other load on a shared machine), summed over the recordings. The numba
    kernel is compiled (or loaded from its cache) before timing. The ``steps_per_s`` and
    ``mean_pos_error`` rows are the fastest kernel's; the ``..._numpy_kernel`` rows keep the
    NumPy reference step against the same baseline.
    """
    base_cfg = mcl_config()
    cfgs = {k: base_cfg.model_copy(update={"kernel": k}) for k in MCL_KERNELS}
    n_runs = 2 if quick else 6
    edges = 1 if quick else 4
    runs = [record_mcl_run(seed + i, edges) for i in range(n_runs)]
    warm = record_mcl_run(seed, 1)
    # every compiled kernel a timed step can reach is compiled (or loaded from its cache)
    # here: steps with and without detections, and eq. 4 placements (an unknown start)
    part = McLRun(warm.odometry[:60], warm.detections[:60], warm.truth[:61], warm.tag_map)
    run_ours(part, cfgs["numba"], seed)
    run_ours(part, cfgs["numba"].model_copy(update={"initial_pose": None}), seed)

    def ours(config: HfMclConfig) -> Callable[[McLRun, int], FloatArray]:
        return lambda rec, sd: run_ours(rec, config, sd)

    runners = {k: ours(c) for k, c in cfgs.items()}
    runners["pfilter"] = lambda rec, sd: run_pfilter(rec, base_cfg, sd)
    names = list(runners)
    best_s = {(k, i): math.inf for k in names for i in range(n_runs)}
    errs: dict[str, list[float]] = {k: [math.nan] * n_runs for k in names}
    repeats = 3
    for r in range(repeats):
        for i, rec in enumerate(runs):
            j = (i + r) % len(names)
            for name in names[j:] + names[:j]:
                t0 = time.perf_counter()
                est = runners[name](rec, seed + i)
                best_s[name, i] = min(best_s[name, i], time.perf_counter() - t0)
                errs[name][i] = mean_error_mm(rec, est)
    secs = {k: sum(best_s[k, i] for i in range(n_runs)) for k in names}
    steps = sum(rec.odometry.shape[0] for rec in runs)
    err = {k: float(np.mean(v)) for k, v in errs.items()}
    rate = {k: steps / secs[k] for k in names}
    best = max(MCL_KERNELS, key=lambda k: rate[k])
    progress(
        "mcl_step: mean error "
        + ", ".join(f"{k} {err[k]:.2f} mm" for k in names)
        + f" over {n_runs} runs; fastest kernel {best}"
    )
    rows = [
        row(
            "mcl_step",
            "steps_per_s_vs_numpy",
            "steps/s",
            rate[best],
            rate["numpy"],
            kernel=best,
            baseline_form="the same model in plain NumPy (kernel='numpy')",
        )
    ]
    for kernel in (best, *(k for k in MCL_KERNELS if k != best)):
        suffix = "" if kernel == best else f"_{kernel}_kernel"
        rows += [
            row(
                "mcl_step",
                f"steps_per_s{suffix}",
                "steps/s",
                rate[kernel],
                rate["pfilter"],
                kernel=kernel,
                particles=base_cfg.filter.max_particles,
                readers=len(base_cfg.reader_positions_m),
                runs=n_runs,
                repeats=repeats,
                steps=steps,
                library="pfilter 0.2.5",
                note="a step is update_motion + update_observation + estimate",
            ),
            row(
                "mcl_step",
                f"time_per_step{suffix}",
                "us",
                1e6 / rate[kernel],
                1e6 / rate["pfilter"],
                lower_is_better=True,
                kernel=kernel,
            ),
            row(
                "mcl_step",
                f"mean_pos_error{suffix}",
                "mm",
                err[kernel],
                err["pfilter"],
                lower_is_better=True,
                kernel=kernel,
                relative_difference=abs(err[kernel] - err["pfilter"]) / err["pfilter"],
                per_run_ours=errs[kernel],
                per_run_pfilter=errs["pfilter"],
            ),
        ]
    return rows


def mcl_step_cpu_us(seed: int = 0, repeats: int = 5) -> dict[str, Any]:
    """The compiled MCL step (the bench's ``mcl_step`` drives: 6 recordings of 4 edges) in
    this process alone: wall time and thread CPU per step, each the best of ``repeats`` per
    recording, summed; the mean position error and a digest of every estimated position (two
    builds with the same digest gave the same trajectories bit for bit)."""
    import hashlib

    cfg = mcl_config().model_copy(update={"kernel": "numba"})
    runs = [record_mcl_run(seed + i, 4) for i in range(6)]
    warm = record_mcl_run(seed, 1)
    run_ours(warm, cfg, seed)
    run_ours(warm, cfg.model_copy(update={"initial_pose": None}), seed)
    wall = [math.inf] * len(runs)
    cpu = [math.inf] * len(runs)
    digest = hashlib.sha256()
    errs = []
    for r in range(repeats):
        for i, rec in enumerate(runs):
            t0, c0 = time.perf_counter(), time.thread_time()
            est = run_ours(rec, cfg, seed + i)
            wall[i] = min(wall[i], time.perf_counter() - t0)
            cpu[i] = min(cpu[i], time.thread_time() - c0)
            if r == 0:
                digest.update(est.tobytes())
                errs.append(mean_error_mm(rec, est))
    steps = sum(rec.odometry.shape[0] for rec in runs)
    return {
        "wall_us": sum(wall) / steps * 1e6,
        "thread_cpu_us": sum(cpu) / steps * 1e6,
        "mean_pos_error_mm": float(np.mean(errs)),
        "digest": digest.hexdigest()[:16],
    }


def mcl_step_parts_us(seed: int = 1, passes: int = 3) -> dict[str, float]:
    """Where a compiled MCL step goes: thread CPU (us, medians over ``passes`` passes of a
    4-edge bench drive) of ``update_motion``, ``update_observation`` with and without
    detections and ``estimate()``, and of the two kernels alone on the same state
    (``mcl_motion_drawn`` on a copy of the particles; ``mcl_update`` as the filter calls it,
    on the weights' copy)."""
    from rfidloc.core import kernels

    k = kernels.compiled()
    cfg = mcl_config().model_copy(update={"kernel": "numba"})
    rec = record_mcl_run(seed, 4)
    run_ours(record_mcl_run(seed, 1), cfg, seed)
    clock = time.thread_time_ns
    parts: dict[str, list[int]] = {
        k_: [] for k_ in ("motion", "observe_detections", "observe_none", "estimate")
    }
    for p in range(passes):
        mcl = HfMcl(cfg, rec.tag_map, seed=seed + p)
        for o, d in zip(rec.odometry, rec.detections, strict=True):
            t0 = clock()
            mcl.update_motion(float(o[0]), float(o[1]), float(o[2]))
            t1 = clock()
            mcl.update_observation(d)
            t2 = clock()
            mcl.estimate()
            t3 = clock()
            parts["motion"].append(t1 - t0)
            parts["observe_detections" if d else "observe_none"].append(t2 - t1)
            parts["estimate"].append(t3 - t2)
    out = {k_: statistics.median(v) / 1e3 for k_, v in parts.items()}
    # the kernels alone, on the last state (a busy period's detections)
    busy = max(range(len(rec.detections)), key=lambda i: len(rec.detections[i]))
    o = rec.odometry[busy]
    det = np.asarray(rec.detections[busy], dtype=np.intp).reshape(-1, 2)
    c, s = mcl._cos_sin()
    n = mcl._theta.size

    moved = (mcl._xy.copy(), mcl._theta.copy(), c.copy(), s.copy())  # moved in place
    draws, w0 = mcl._draws.copy(), mcl._w.copy()
    w_old, lp_old, out_old = np.empty(n), np.empty(n), np.empty(7)

    def motion() -> None:
        k.mcl_motion_drawn(*moved, float(o[0]), float(o[1]), float(o[2]), draws, mcl._noise,
                           mcl._sigma_dt)  # fmt: skip

    bufs = (np.empty(2 * n + getattr(kernels, "MCL_OUT", 9)), np.empty((n, 2)), np.empty(n),
            np.empty(n), np.empty(n), np.empty(n, dtype=np.intp))  # fmt: skip

    def update() -> None:
        if hasattr(mcl, "_model"):  # this build's call
            k.mcl_update(mcl._xy, mcl._theta, c, s, w0, True, mcl._model, mcl._tags,
                         det, mcl._no_extra, True, 0.5, False, *bufs)  # fmt: skip
        else:  # the previous build's (26 arguments)
            k.mcl_update(mcl._xy, mcl._theta, c, s, w0, True, mcl._readers,
                         mcl._tags, det, True, mcl._sigma, mcl._log_beta, mcl._no_extra,
                         mcl.config.cluster_cell_m, True, 0.5, mcl._log_alpha, False, w_old,
                         bufs[1], bufs[2], bufs[3], bufs[4], lp_old, bufs[5], out_old)  # fmt: skip

    for name, fn in (("motion_kernel", motion), ("update_kernel", update)):
        fn()
        ts = []
        for _ in range(2000):
            t0 = clock()
            fn()
            ts.append(clock() - t0)
        out[name] = statistics.median(ts) / 1e3
    out["share_with_detections"] = sum(bool(d) for d in rec.detections) / len(rec.detections)
    return out


# --------------------------------------------------------------------------- scaling


def _time_per_call(fn: Callable[[], Any], min_s: float) -> float:
    """Seconds per call: the median of single calls repeated for ``min_s`` (at least 5),
    after a warm-up call. A median of single calls leaves out the time the process waits for
    a core on a loaded host (a mean over a block does not)."""
    fn()
    times: list[float] = []
    t_end = time.perf_counter() + min_s
    while len(times) < 5 or time.perf_counter() < t_end:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _mcl_kernel_floor_us(
    cfg: HfMclConfig, rec: McLRun, busy: int, n: int, seed: int, min_s: float
) -> float:
    """The compiled kernels of one MCL step alone: the motion with its own normal draws
    (``mcl_motion_drawn``) and the observation update (``mcl_update``: likelihood, weights,
    estimate, modes, resampling), us: the step's floor."""
    from rfidloc.core import kernels

    k = kernels.compiled()
    pf = ParticleFilterConfig(min_particles=n, max_particles=n)
    mcl = HfMcl(cfg.model_copy(update={"filter": pf, "kernel": "numba"}), rec.tag_map, seed)
    o = rec.odometry[busy]
    det = np.asarray(rec.detections[busy], dtype=np.intp).reshape(-1, 2)
    xy0, th0, w0 = mcl._xy.copy(), mcl._theta.copy(), mcl._w.copy()
    c0, s0 = k.cos_sin(th0)
    xy, th, c, s, w = xy0.copy(), th0.copy(), c0.copy(), s0.copy(), w0.copy()
    noise = np.empty((3, n))
    draws = np.array([seed], dtype=np.uint64)
    sig = np.asarray(cfg.motion_sigma) * cfg.update_period_s
    model, tags = mcl._model, rec.tag_map  # packed once per filter
    extra = np.zeros(0)
    work = np.empty(2 * n + kernels.MCL_OUT)
    bufs = (np.empty((n, 2)), np.empty(n), np.empty(n), np.empty(n))
    low = np.empty(n, dtype=np.intp)

    def step() -> None:  # from the same state every time (the cloud must not drift apart)
        for dst, src in ((xy, xy0), (th, th0), (c, c0), (s, s0), (w, w0)):
            np.copyto(dst, src)
        k.mcl_motion_drawn(xy, th, c, s, float(o[0]), float(o[1]), float(o[2]), draws, noise,
                           sig)  # fmt: skip
        k.mcl_update(xy, th, c, s, w, True, model, tags, det, extra, True, 0.5, False, work,
                     *bufs, low)  # fmt: skip

    return _time_per_call(step, min_s) * 1e6


def bench_scaling(
    quick: bool, seed: int, progress: Progress, plots_dir: Path | None
) -> tuple[list[BenchRow], dict[str, Any], list[Path]]:
    """Cost per update against particles and entities; memory per particle and per table."""
    rng = np.random.default_rng([seed, 4])
    min_s = 0.05 if quick else 0.3
    counts = [100, 300, 1000, 3000, 10_000]
    uhf_us: list[float] = []
    hf_us: dict[str, list[float]] = {k: [] for k in MCL_KERNELS}
    hf_cfg = mcl_config()
    hf_compiled = hf_cfg.model_copy(update={"kernel": "auto"})  # the service's default
    rec = record_mcl_run(seed, 1)
    busy = next(k for k, d in enumerate(rec.detections) if len(d) >= 2)
    uhf_kernel_us: list[float] = []
    uhf_onepass_us: list[float] = []
    hf_floor_us: list[float] = []
    for n in counts:
        flt = UhfTagFilter(uhf_config(n), seed=seed)
        sweep = sweep_for(flt, (3.0, 1.5), rng)
        uhf_us.append(_time_per_call(partial(flt.update_observation, *sweep), min_s) * 1e6)
        # the floor: the compiled sweep likelihood alone, on the same particles
        xy, _, w = flt.particles()
        uhf_kernel_us.append(
            _time_per_call(partial(flt.sweep_disagreements, xy, *sweep), min_s) * 1e6
        )
        uhf_onepass_us.append(
            _time_per_call(partial(onepass_sweep_weights, flt.config, xy, w, *sweep), min_s) * 1e6
        )
        hf_floor_us.append(_mcl_kernel_floor_us(hf_cfg, rec, busy, n, seed, min_s))
        for kernel in MCL_KERNELS:
            pf = ParticleFilterConfig(min_particles=n, max_particles=n)
            cfg = hf_cfg.model_copy(update={"filter": pf, "kernel": kernel})
            mcl = HfMcl(cfg, rec.tag_map, seed=seed)
            o, d = rec.odometry[busy], rec.detections[busy]

            def hf_step(m: HfMcl = mcl, o: FloatArray = o, d: list[tuple[int, int]] = d) -> None:
                m.update_motion(float(o[0]), float(o[1]), float(o[2]))
                m.update_observation(d)

            hf_us[kernel].append(_time_per_call(hf_step, min_s) * 1e6)
    progress("scaling: particles done")
    ent_counts = [1, 10, 100, 1000] if quick else [1, 10, 100, 1000, 10_000]
    cache = PowerMapCache(max_entries=2)
    mm_cfg = map_match_config()
    pm = cache.get(mm_cfg.geometry())
    _ = pm.tree, pm.distinct_tree
    mm_each_us, mm_est_us, mm_batch_us, mcl_each_us, uhf_each_us = [], [], [], [], []
    warm = MapMatcher(mm_cfg, cache=cache)  # first use builds the shared cell frames
    warm.update_observation(noisy_queries(pm, 1, rng)[0].tolist())
    warm.estimate()
    for n in ent_counts:
        matchers = [MapMatcher(mm_cfg, cache=cache) for _ in range(n)]
        reads = noisy_queries(pm, n, rng)
        t0 = time.perf_counter()
        for m, r in zip(matchers, reads, strict=True):
            m.update_observation(r.tolist())
        mm_each_us.append((time.perf_counter() - t0) / n * 1e6)
        n_est = min(n, 100 if quick else 1000)
        t0 = time.perf_counter()
        for m in matchers[:n_est]:
            m.estimate()
        mm_est_us.append((time.perf_counter() - t0) / n_est * 1e6)
        t0 = time.perf_counter()
        pm.match_batch(reads)
        mm_batch_us.append((time.perf_counter() - t0) / n * 1e6)
        n_mcl = min(n, 100 if quick else 10_000)
        mcl_each_us.append(hf_entities_us(n_mcl, hf_compiled, rec, seed)[0])
        del matchers
        uhf_each_us.append(uhf_entities_us(min(n, 100 if quick else 1000), seed, rng)[0])
    progress("scaling: entities done")
    mem = memory_figures(seed)
    data = {
        "particles": counts,
        "uhf_update_us": uhf_us,
        "uhf_kernel_us": uhf_kernel_us,
        "uhf_onepass_numpy_us": uhf_onepass_us,
        "hf_mcl_kernels_us": hf_floor_us,
        "hf_mcl_step_us": hf_us["numpy"],
        "hf_mcl_numba_step_us": hf_us["numba"],
        "entities": ent_counts,
        "map_match_update_us_per_entity": mm_each_us,
        "map_match_estimate_us_per_entity": mm_est_us,
        "map_match_batch_us_per_entity": mm_batch_us,
        "hf_mcl_step_us_per_entity": mcl_each_us,
        "uhf_update_us_per_entity": uhf_each_us,
        "memory": mem,
    }
    rows = [
        row("scaling", f"uhf_update_us_at_{n}", "us", v, None, lower_is_better=True)
        for n, v in zip(counts, uhf_us, strict=True)
    ]
    rows += [
        row("scaling", f"uhf_kernel_us_at_{n}", "us", v, b, lower_is_better=True,
            baseline_form="one-pass NumPy weights")
        for n, v, b in zip(counts, uhf_kernel_us, uhf_onepass_us, strict=True)
    ]  # fmt: skip
    rows += [
        row("scaling", f"hf_mcl_kernels_us_at_{n}", "us", v, None, lower_is_better=True)
        for n, v in zip(counts, hf_floor_us, strict=True)
    ]
    rows += [
        row("scaling", f"hf_mcl_step_us_at_{n}", "us", v, None, lower_is_better=True)
        for n, v in zip(counts, hf_us["numpy"], strict=True)
    ]
    rows += [
        row("scaling", f"hf_mcl_numba_step_us_at_{n}", "us", v, None, lower_is_better=True)
        for n, v in zip(counts, hf_us["numba"], strict=True)
    ]
    rows += [
        row(
            "scaling", f"map_match_update_us_per_entity_at_{n}", "us", v, None, lower_is_better=True
        )
        for n, v in zip(ent_counts, mm_each_us, strict=True)
    ]
    rows += [
        row(
            "scaling",
            f"map_match_estimate_us_per_entity_at_{n}",
            "us",
            v,
            None,
            lower_is_better=True,
        )
        for n, v in zip(ent_counts, mm_est_us, strict=True)
    ]
    rows += [
        row("scaling", f"map_match_batch_us_per_entity_at_{n}", "us", v, None, lower_is_better=True)
        for n, v in zip(ent_counts, mm_batch_us, strict=True)
    ]
    rows += [
        row("scaling", f"hf_mcl_us_per_entity_at_{n}", "us", v, None, lower_is_better=True)
        for n, v in zip(ent_counts, mcl_each_us, strict=True)
    ]
    rows += [
        row("scaling", f"uhf_update_us_per_entity_at_{n}", "us", v, None, lower_is_better=True)
        for n, v in zip(ent_counts, uhf_each_us, strict=True)
    ]
    rows += [
        row("memory", "uhf_bytes_per_particle", "B", mem["uhf_bytes_per_particle"], None),
        row("memory", "hf_mcl_bytes_per_particle", "B", mem["hf_mcl_bytes_per_particle"], None),
        row("memory", "power_map_table", "MiB", mem["power_map_table_bytes"] / 2**20, None),
        row(
            "memory", "power_map_table_with_tree", "MiB", mem["power_map_total_bytes"] / 2**20, None
        ),
    ]
    plots = _plot_scaling(plots_dir, data) if plots_dir is not None else []
    return rows, data, plots


def hf_entities_us(
    n: int, cfg: HfMclConfig, rec: McLRun, seed: int, warm_steps: int = 20
) -> tuple[float, list[HfMcl]]:
    """Microseconds per entity (and the robots) to step ``n`` HF MCL robots one after the
    other (motion, observation, estimate): each robot first drives the recording's first
    steps (at least ``warm_steps``, up to a step with two or more detections), then that
    step is timed over all of them, so every timed step is a tracking step."""
    k = next(i for i, d in enumerate(rec.detections) if i >= warm_steps and len(d) >= 2)
    robots = [HfMcl(cfg, rec.tag_map, seed=seed + i) for i in range(n)]
    for r in robots:
        for o, d in zip(rec.odometry[:k], rec.detections[:k], strict=True):
            r.update_motion(float(o[0]), float(o[1]), float(o[2]))
            r.update_observation(d)
    o, d = rec.odometry[k], rec.detections[k]
    t0 = time.perf_counter()
    for r in robots:
        r.update_motion(float(o[0]), float(o[1]), float(o[2]))
        r.update_observation(d)
        r.estimate()
    return (time.perf_counter() - t0) / n * 1e6, robots


def uhf_entities_us(
    n: int, seed: int, rng: np.random.Generator, warm: int = 10
) -> tuple[float, list[UhfTagFilter]]:
    """Microseconds per entity (and the filters) to update ``n`` UHF tag filters (N=1000,
    the default compiled filter) one after the other: a motion of the robot, its full sweep
    and the estimate (``warm`` rounds first, so the filters track and the kernels are
    loaded; then one timed round)."""
    filters = [UhfTagFilter(uhf_config(), seed=seed + i) for i in range(n)]
    sweeps = [sweep_for(f, (3.0, 1.5), rng) for f in filters]
    for _ in range(warm):
        for f, sw in zip(filters, sweeps, strict=True):
            f.update_motion(0.05, 0.0, 0.01)
            f.update_observation(*sw)
            f.estimate()  # the compiled estimate loads on its first call
    t0 = time.perf_counter()
    for f, sw in zip(filters, sweeps, strict=True):
        f.update_motion(0.05, 0.0, 0.01)
        f.update_observation(*sw)
        f.estimate()
    return (time.perf_counter() - t0) / n * 1e6, filters


def uhf_update_parts_us(repeats: int, seed: int = 1) -> dict[str, float]:
    """Thread CPU (us, medians of single calls, all called in turn ``repeats`` times) of the
    compiled UHF update (N=1000, 6x9 sweep, multipath) and of its parts, after 20 sweeps
    (the cloud converged): ``update_observation``; the counts alone (the compiled
    ``uhf_disagreements_serial``: the same loops, its own call; and through
    ``sweep_disagreements``, with its NumPy checks of the sweep); the clusters of the status
    test (``mode_split_stats``) on that cloud and on the uniform prior; the covariance
    (``xy_cov``); and the update timed right after a call of the one-pass NumPy baseline
    (``update_after_onepass``: the caches as the bench's side-by-side loop leaves them)."""
    from rfidloc.core import kernels

    k = kernels.compiled()
    rng = np.random.default_rng([seed, 2])
    flt = UhfTagFilter(uhf_config(), seed=seed)
    sweeps = [sweep_for(flt, (3.0, 1.5), rng) for _ in range(8)]
    for i in range(20):
        flt.update_observation(*sweeps[i % len(sweeps)])
    xy, _, w = flt.particles()
    prior, _, _ = UhfTagFilter(uhf_config(), seed=seed + 1).particles()
    counter = iter(range(10**12))
    cell = flt.config.cluster_cell_m
    fns: dict[str, Callable[[], Any]] = {
        "update_observation": lambda: flt.update_observation(*sweeps[next(counter) % len(sweeps)]),
        "sweep_disagreements": lambda: flt.sweep_disagreements(xy, *sweeps[0]),
        "counts": lambda: k.uhf_disagreements_serial(
            xy, *flt._kernel_model, *sweeps[0], flt._no_offset
        ),
        "clusters_converged": lambda: k.mode_split_stats(xy, w, cell),
        "clusters_prior": lambda: k.mode_split_stats(prior, w, cell),
        "covariance": lambda: k.xy_cov(xy, w),
    }
    for fn in fns.values():
        fn()
    names = list(fns)
    times: dict[str, list[int]] = {name: [] for name in names}
    clock = time.thread_time_ns
    for r in range(repeats):
        j = r % len(names)
        for name in names[j:] + names[:j]:
            t0 = clock()
            fns[name]()
            times[name].append(clock() - t0)
    cold: list[int] = []
    for _ in range(repeats):  # the update right after the one-pass baseline (cold caches)
        onepass_sweep_weights(flt.config, xy, w, *sweeps[0])
        t0 = clock()
        fns["update_observation"]()
        cold.append(clock() - t0)
    out = {name: statistics.median(v) / 1e3 for name, v in times.items()}
    out["update_after_onepass"] = statistics.median(cold) / 1e3
    out["loadavg_1min"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    return out


def uhf_step_side_by_side(n: int, rounds: int, seed: int) -> dict[str, float]:
    """Thread CPU (us, mean per step) of one tracked-tag step of ``n`` UHF tag filters
    (N=1000, the default compiled filter) after 10 tracking rounds: the motion, the sweep
    update and the estimate, and the same estimate in the NumPy reference form
    (``kernel="numpy"``) on the same particles (a restored copy), the two estimates timed in
    turn, alternating which goes first each round; ``max_rel_difference``: the largest
    difference of their x, y to the estimate's range."""
    rng = np.random.default_rng([seed, 7])
    filters = [UhfTagFilter(uhf_config(), seed=seed + i) for i in range(n)]
    sweeps = [sweep_for(f, (3.0, 1.5), rng) for f in filters]
    for _ in range(10):
        for f, sw in zip(filters, sweeps, strict=True):
            f.update_motion(0.05, 0.0, 0.01)
            f.update_observation(*sw)
            f.estimate()
    clock = time.thread_time_ns
    sums = dict.fromkeys(("motion", "update", "estimate", "estimate_numpy"), 0)
    worst = 0.0
    for r in range(rounds):
        for f, sw in zip(filters, sweeps, strict=True):
            t0 = clock()
            f.update_motion(0.05, 0.0, 0.01)
            t1 = clock()
            f.update_observation(*sw)
            t2 = clock()
            sums["motion"] += t1 - t0
            sums["update"] += t2 - t1
            snap = f.snapshot()
            snap["config"]["kernel"] = "numpy"
            ref = UhfTagFilter.restore(snap)
            got = {}
            for name, flt in (("estimate", f), ("estimate_numpy", ref))[:: 1 if r % 2 else -1]:
                t0 = clock()
                got[name] = flt.estimate()
                sums[name] += clock() - t0
            a, b = got["estimate"], got["estimate_numpy"]
            worst = max(worst, math.hypot(a.x - b.x, a.y - b.y) / math.hypot(b.x, b.y))
    out = {k: v / (rounds * n) / 1e3 for k, v in sums.items()}
    out["step"] = out["motion"] + out["update"] + out["estimate"]
    out["step_numpy_estimate"] = out["motion"] + out["update"] + out["estimate_numpy"]
    out["max_rel_difference"] = worst
    out["loadavg_1min"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    return out


def _traced_bytes(build: Callable[[], Any]) -> tuple[int, Any]:
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        obj = build()
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    return after - before, obj


def memory_figures(seed: int) -> dict[str, float]:
    """Bytes per particle (slope between 1,000 and 10,000 particles, state arrays kept by a
    filter) and bytes per cached matching table (values, then with its k-d tree)."""
    out: dict[str, float] = {}
    tags = tag_lattice(MCL_DENSITY, mi.FIELD_M, mi.FIELD_M)
    for name, make in (
        ("uhf", lambda n: UhfTagFilter(uhf_config(n), seed=seed)),
        ("hf_mcl", lambda n: HfMcl(mcl_config(n), tags, seed=seed)),
    ):
        b_small, keep_small = _traced_bytes(partial(make, 1000))
        b_big, keep_big = _traced_bytes(partial(make, 10_000))
        out[f"{name}_bytes_per_particle"] = (b_big - b_small) / 9000.0
        del keep_small, keep_big
    geom = map_match_config().geometry()
    b_table, pm = _traced_bytes(lambda: PowerMap(geom))
    b_tree, _ = _traced_bytes(lambda: (pm.tree, pm.distinct_tree))
    out["power_map_table_bytes"] = float(pm.powers.nbytes)
    out["power_map_build_traced_bytes"] = float(b_table)
    out["power_map_total_bytes"] = float(pm.powers.nbytes + b_tree)
    out["power_map_cells"] = float(pm.n_cells)
    return out


def _plot_scaling(plots_dir: Path, data: dict[str, Any]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots_dir.mkdir(parents=True, exist_ok=True)
    out = []
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.loglog(data["particles"], data["uhf_update_us"], "o-", label="UHF tag filter update")
    ax.loglog(data["particles"], data["uhf_kernel_us"], "o--", label="UHF sweep kernel alone")
    ax.loglog(
        data["particles"], data["uhf_onepass_numpy_us"], "x:", label="UHF one-pass NumPy weights"
    )
    ax.loglog(data["particles"], data["hf_mcl_kernels_us"], "d--", label="HF MCL kernels alone")
    ax.loglog(data["particles"], data["hf_mcl_step_us"], "s-", label="HF MCL step (NumPy)")
    ax.loglog(data["particles"], data["hf_mcl_numba_step_us"], "d-", label="HF MCL step (Numba)")
    ax.set_xlabel("particles")
    ax.set_ylabel("time per update (us)")
    ax.set_title("Cost per update against particle count")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    p = plots_dir / "bench_scaling_particles.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    out.append(p)
    fig, ax = plt.subplots(figsize=(6, 4))
    ents = data["entities"]
    ax.loglog(ents, data["map_match_update_us_per_entity"], "o-", label="map match update")
    ax.loglog(ents, data["map_match_estimate_us_per_entity"], "v-", label="map match estimate")
    ax.loglog(ents, data["map_match_batch_us_per_entity"], "^-", label="map match, batched search")
    n_mcl = len(data["hf_mcl_step_us_per_entity"])
    ax.loglog(
        ents[:n_mcl], data["hf_mcl_step_us_per_entity"], "s-", label="HF MCL step, compiled (500 p)"
    )
    ax.loglog(
        ents, data["uhf_update_us_per_entity"], "d-", label="UHF motion + sweep + estimate (1000 p)"
    )
    ax.set_xlabel("entities updated together")
    ax.set_ylabel("time per entity update (us)")
    ax.set_title("Cost per update against entity count")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    p = plots_dir / "bench_scaling_entities.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    out.append(p)
    return out


def run(
    *, quick: bool, seed: int, progress: Progress, plots_dir: Path | None
) -> tuple[list[BenchRow], dict[str, Any], list[Path]]:
    """Every estimator benchmark; returns rows, details for the document and plots."""
    rows: list[BenchRow] = []
    t0 = time.perf_counter()
    rows += bench_map_match(quick, seed, progress)
    progress(f"map_match done ({time.perf_counter() - t0:.1f} s)")
    rows += bench_uhf_update(quick, seed, progress)
    progress(f"uhf_update done ({time.perf_counter() - t0:.1f} s)")
    rows += bench_mcl_step(quick, seed, progress)
    progress(f"mcl_step done ({time.perf_counter() - t0:.1f} s)")
    srows, data, plots = bench_scaling(quick, seed, progress, plots_dir)
    rows += srows
    progress(f"scaling done ({time.perf_counter() - t0:.1f} s)")
    return rows, {"scaling": data, "wall_s": time.perf_counter() - t0}, plots
