"""The compiled kernels (``kernel="numba"``) against the NumPy code they replace.

HF MCL: both kernels draw the same random numbers in the same order, so on the benchmark's
recorded drive they give the same accuracy and status sequence; the numba kernel is
deterministic by seed and continues bit-exactly after a snapshot/restore (including the
variants, whose own parts stay NumPy code). UHF tag filter: the compiled sweep likelihood
gives the NumPy path's disagreement counts, hence its weights. Compilation happens once per
machine (``cache=True``).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from rfidloc.bench.estimators import (
    McLRun,
    mcl_config,
    mean_error_mm,
    naive_sweep_weights,
    record_mcl_run,
    sweep_for,
    uhf_config,
)
from rfidloc.core import kernels
from rfidloc.core.antenna import PatchPattern, TabulatedPattern
from rfidloc.core.estimators.hf_mcl import HfMcl, HfMclConfig
from rfidloc.core.estimators.uhf_tag_pf import AntennaMount, UhfTagFilter, UhfTagFilterConfig
from rfidloc.core.types import Status
from rfidloc.estimation.hf_mcl import PLUGIN as HF_MCL

VARIANTS = [v for v in HF_MCL.variants if v != "faithful"]

pytest.importorskip("numba")

RUN = record_mcl_run(seed=5, edges=1)


def _numba(cfg: HfMclConfig) -> HfMclConfig:
    return cfg.model_copy(update={"kernel": "numba"})


def _numpy(cfg: HfMclConfig) -> HfMclConfig:
    return cfg.model_copy(update={"kernel": "numpy"})


def test_the_compiled_kernels_are_the_default() -> None:
    assert HfMclConfig().compiled and UhfTagFilterConfig().compiled
    assert not HfMclConfig(kernel="numpy").compiled
    table = TabulatedPattern.from_pattern(PatchPattern())
    assert not UhfTagFilterConfig(antennas=(AntennaMount(azimuth_rad=0.0, pattern=table),)).compiled


def _drive(
    run: McLRun, cfg: HfMclConfig, seed: int, snapshot_at: int | None = None
) -> tuple[np.ndarray, list[Status], HfMcl]:
    """Estimated (x, y) and status per step; optionally continue from a JSON snapshot."""
    mcl = HfMcl(cfg, run.tag_map, seed=seed)
    est = np.empty((run.odometry.shape[0], 2))
    status = []
    for k, (o, d) in enumerate(zip(run.odometry, run.detections, strict=True)):
        if k == snapshot_at:
            mcl = HfMcl.restore(json.loads(json.dumps(mcl.snapshot())))
        mcl.update_motion(float(o[0]), float(o[1]), float(o[2]))
        mcl.update_observation(d)
        e = mcl.estimate()
        est[k] = (e.x, e.y)
        status.append(e.status)
    return est, status, mcl


def _accuracy_over_seeds(cfg: HfMclConfig, seeds: range) -> None:
    """The compiled step draws its motion noise from its own stream, so the two kernels are
    compared in distribution: the mean error over several seeds agrees within 3 standard
    errors of the difference (and within 10 % for the faithful filter, whose error barely
    depends on the draws), and both converge about as often."""
    errs: dict[str, list[float]] = {"numpy": [], "numba": []}
    conv: dict[str, list[float]] = {"numpy": [], "numba": []}
    for seed in seeds:
        for kernel, make in (("numpy", _numpy), ("numba", _numba)):
            est, status, _ = _drive(RUN, make(cfg), seed=seed)
            errs[kernel].append(mean_error_mm(RUN, est))
            conv[kernel].append(float(np.mean([s is Status.CONVERGED for s in status])))
    e_np, e_nb = np.asarray(errs["numpy"]), np.asarray(errs["numba"])
    assert e_np.mean() < 30.0 and e_nb.mean() < 30.0  # the drive is tracked at all
    se = math.sqrt((e_np.var(ddof=1) + e_nb.var(ddof=1)) / len(seeds))
    assert abs(e_nb.mean() - e_np.mean()) <= 3.0 * se + 0.02 * e_np.mean(), errs
    assert abs(np.mean(conv["numba"]) - np.mean(conv["numpy"])) <= 0.1, conv
    assert min(conv["numba"]) > 0.0


def test_numba_kernel_has_the_numpy_kernels_accuracy() -> None:
    cfg = mcl_config()
    _accuracy_over_seeds(cfg, range(2, 8))
    e_np = [mean_error_mm(RUN, _drive(RUN, _numpy(cfg), seed=s)[0]) for s in range(2, 5)]
    e_nb = [mean_error_mm(RUN, _drive(RUN, _numba(cfg), seed=s)[0]) for s in range(2, 5)]
    assert abs(np.mean(e_nb) - np.mean(e_np)) <= 0.10 * np.mean(e_np), (e_nb, e_np)


@pytest.mark.long  # the faithful filter is checked in the default suite
@pytest.mark.parametrize("variant", VARIANTS)
def test_numba_kernel_has_the_numpy_kernels_accuracy_in_every_variant(variant: str) -> None:
    _accuracy_over_seeds(HF_MCL.with_variant(mcl_config(), variant), range(2, 10))


def test_numba_kernel_localises_from_an_unknown_start_with_gaussian_likelihood() -> None:
    """Global localisation (uniform start, many eq. 4 reinitialisations), Gaussian model."""
    run = record_mcl_run(seed=6, edges=2)
    cfg = mcl_config().model_copy(update={"initial_pose": None, "likelihood": "gaussian"})
    errors = {}
    for kernel in ("numpy", "numba"):
        est, status, _ = _drive(run, cfg.model_copy(update={"kernel": kernel}), seed=4)
        late = np.hypot(*(est[-100:] - run.truth[-100:, :2]).T)  # once localised
        errors[kernel] = float(np.mean(late)) * 1000.0
        assert status[-1] is Status.CONVERGED
    assert errors["numba"] < 30.0
    assert abs(errors["numba"] - errors["numpy"]) <= 0.10 * errors["numpy"] + 1.0, errors


def test_numba_kernel_is_deterministic_by_seed() -> None:
    cfg = _numba(mcl_config())
    a, _, ma = _drive(RUN, cfg, seed=3)
    b, _, mb = _drive(RUN, cfg, seed=3)
    c, _, _ = _drive(RUN, cfg, seed=4)
    np.testing.assert_array_equal(a, b)
    for u, v in zip(ma.particles(), mb.particles(), strict=True):
        np.testing.assert_array_equal(u, v)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize(
    "cfg",
    [
        _numba(mcl_config()),
        _numba(mcl_config()).model_copy(update={"initial_pose": None}),
        _numba(HF_MCL.with_variant(HF_MCL.with_variant(mcl_config(), "negative+recovery"), "kld")),
    ],
    ids=["faithful", "unknown-start", "negative+recovery+kld"],
)
def test_numba_snapshot_restore_continues_bit_exactly(cfg: HfMclConfig) -> None:
    a, st_a, ma = _drive(RUN, cfg, seed=8)
    b, st_b, mb = _drive(RUN, cfg, seed=8, snapshot_at=120)
    np.testing.assert_array_equal(a, b)
    assert st_a == st_b
    for u, v in zip(ma.particles(), mb.particles(), strict=True):
        np.testing.assert_array_equal(u, v)
    np.testing.assert_array_equal(ma.estimate().cov, mb.estimate().cov)
    assert mb.config.kernel == "numba"


def test_numba_kernel_honours_an_explicit_dt_and_rejects_bad_detections() -> None:
    """Eq. 1's noise is sigma * dt with an explicit dt for both kernels (the compiled one
    draws its own normals, so the two agree in distribution, not draw by draw); a bad
    detection is refused before anything changes."""
    cfg = mcl_config().model_copy(update={"initial_std": (0.0, 0.0, 0.0)})
    x0, y0, t0 = cfg.initial_pose or (0.0, 0.0, 0.0)
    want = np.asarray(cfg.motion_sigma) * 0.5
    for kernel in ("numpy", "numba"):
        mcl = HfMcl(cfg.model_copy(update={"kernel": kernel}), RUN.tag_map, seed=1)
        mcl.update_motion(0.01, 0.0, 0.02, dt=0.5)
        xy, th, _ = mcl.particles()
        assert th is not None
        c, s = math.cos(t0), math.sin(t0)
        np.testing.assert_allclose(xy.mean(axis=0), [x0 + 0.01 * c, y0 + 0.01 * s], atol=3e-3)
        got = [xy[:, 0].std(), xy[:, 1].std(), th.std()]
        np.testing.assert_allclose(got, want, rtol=0.15)
        before = [np.array(a) for a in mcl.particles()]
        snap = json.dumps(mcl.snapshot())
        with pytest.raises(ValueError, match="out of range"):
            mcl.update_observation([(0, 1), (0, RUN.tag_map.shape[0])])
        for u, v in zip(before, mcl.particles(), strict=True):
            np.testing.assert_array_equal(u, v)
        assert json.dumps(mcl.snapshot()) == snap, kernel


def test_kernel_normals_are_standard_normal_and_counter_based() -> None:
    """The compiled MCL's own normals (SplitMix64 counter, Box-Muller): mean 0, variance 1,
    a Kolmogorov-Smirnov test against N(0, 1), no lag-1 correlation; the same counter gives
    the same draws, an odd count the prefix of the even one, and the counter advances by
    the count."""
    from scipy import stats

    k = kernels.compiled()
    state = np.array([2024], dtype=np.uint64)
    z = np.empty(400_000)
    k.std_normals(state, z)
    assert abs(z.mean()) < 5.0 / math.sqrt(z.size)
    assert abs(z.var() - 1.0) < 5.0 * math.sqrt(2.0 / z.size)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 5.0 / math.sqrt(z.size)
    a, b = np.array([7], dtype=np.uint64), np.array([7], dtype=np.uint64)
    x, y = np.empty(7), np.empty(8)
    k.std_normals(a, x)
    k.std_normals(b, y)
    np.testing.assert_array_equal(x, y[:7])
    assert (int(b[0]) - int(a[0])) % 2**64 == 0x9E3779B97F4A7C15
    c = np.array([7], dtype=np.uint64)
    k.std_normals(c, y)
    np.testing.assert_array_equal(x, y[:7])
    assert not np.array_equal(x, z[:7])


def test_unknown_kernel_is_rejected_by_name() -> None:
    with pytest.raises(ValidationError, match="kernel"):
        HfMclConfig(kernel="cuda")  # type: ignore[arg-type]


def test_core_imports_without_numba_and_the_error_names_it() -> None:
    """numba is imported only for a compiled kernel; without it kernel="numba" says so and
    the default ("auto") falls back to NumPy."""
    code = """
import sys
sys.modules["numba"] = None  # as if numba were not installed
from pydantic import ValidationError
from rfidloc.core.estimators.hf_mcl import HfMcl, HfMclConfig
from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilterConfig
HfMcl(HfMclConfig(), [[0.0, 0.0], [0.1, 0.0]], seed=1).update_motion(0.01, 0.0, 0.0)
for make in (HfMclConfig, UhfTagFilterConfig):
    try:
        make(kernel="numba")
    except ValidationError as exc:
        print(exc)
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.count('kernel="numba" needs the numba package') == 2, out.stdout
    lazy = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from rfidloc.core.estimators.hf_mcl import HfMcl, HfMclConfig; "
            "HfMcl(HfMclConfig(kernel='numpy'), [[0.0, 0.0]], seed=1); "
            "print('numba' in sys.modules)",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert lazy.stdout.strip() == "False"


# ------------------------------------------------------------------------- UHF tag filter

MIXED_MOUNTS = (
    AntennaMount(azimuth_rad=0.0, height_m=1.0),
    AntennaMount(azimuth_rad=math.pi / 3, height_m=1.0),
    AntennaMount(azimuth_rad=math.pi, height_m=0.5, x_m=-0.2),
    AntennaMount(azimuth_rad=-math.pi / 2, height_m=1.0, pattern=PatchPattern(hpbw_h_deg=90)),
)


@pytest.mark.parametrize(
    "update",
    [
        {},
        {"propagation": "los"},
        {"antennas": MIXED_MOUNTS, "tag_height_m": 0.7, "reflection_loss_db": 1.5},
    ],
    ids=["paper", "los", "mixed-mounts"],
)
def test_uhf_numba_kernel_counts_the_same_disagreements(update: dict[str, object]) -> None:
    cfg = uhf_config(1000, resample=False).model_copy(update=update)
    ref = UhfTagFilter(cfg.model_copy(update={"kernel": "numpy"}), seed=1)
    flt = UhfTagFilter(cfg.model_copy(update={"kernel": "numba"}), seed=1)
    rng = np.random.default_rng(3)
    xy = rng.uniform(-12.0, 12.0, (4000, 2))
    for _ in range(3):
        sweep = sweep_for(ref, (2.0, -1.0), rng, flip=0.2)
        np.testing.assert_array_equal(
            flt.sweep_disagreements(xy, *sweep), ref.sweep_disagreements(xy, *sweep)
        )
        # Only some antennas in a sweep: the others' paths are skipped, the counts agree.
        part = tuple(a[sweep[0] % 2 == 1] for a in sweep)
        np.testing.assert_array_equal(
            flt.sweep_disagreements(xy, *part), ref.sweep_disagreements(xy, *part)
        )
        xy0, _, w0 = flt.particles()
        naive = naive_sweep_weights(flt.config, xy0, w0, *sweep)
        flt.update_observation(*sweep)
        np.testing.assert_allclose(flt.particles()[2], naive, rtol=1e-9, atol=0)


def test_uhf_numba_kernel_counts_with_threshold_offsets() -> None:
    """Sens's per-particle threshold offsets: the compiled counts equal NumPy's."""
    cfg = uhf_config(1000, resample=False)
    ref = UhfTagFilter(cfg.model_copy(update={"kernel": "numpy"}), seed=1)
    flt = UhfTagFilter(cfg.model_copy(update={"kernel": "numba"}), seed=1)
    rng = np.random.default_rng(4)
    xy = rng.uniform(-12.0, 12.0, (3000, 2))
    off = rng.normal(0.0, 3.0, xy.shape[0])
    sweep = sweep_for(ref, (2.0, -1.0), rng, flip=0.2)
    got = flt.sweep_disagreements(xy, *sweep, threshold_offset_db=off)
    np.testing.assert_array_equal(got, ref.sweep_disagreements(xy, *sweep, off))
    assert not np.array_equal(got, flt.sweep_disagreements(xy, *sweep))


def test_vectorised_exp_and_atan2_match_libm() -> None:
    """The kernels' straight-line exp and atan2 (plain Python here) agree with libm to a
    few ulp over their domains, including the octant edges."""
    rng = np.random.default_rng(0)
    for x in [
        0.0,
        -1e-300,
        -0.3465,
        -0.3466,
        -1.0,
        -20.0,
        -699.0,
        -800.0,
        *-rng.exponential(5, 200),
    ]:
        want = math.exp(max(x, -700.0))
        assert kernels.exp_neg(x) == pytest.approx(want, rel=4e-16, abs=0.0), x
    pts = [(0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0), (1.0, 1.0), (-1.0, -1.0), (0.0, 0.0)]
    pts += [tuple(v) for v in rng.normal(0.0, 3.0, (300, 2))]
    for y, x in pts:
        assert kernels.atan2v(y, x) == pytest.approx(math.atan2(y, x), rel=0, abs=5e-16), (y, x)


def test_vectorised_sincos_and_mod_match_libm() -> None:
    """The kernels' straight-line sin/cos and mod 2 pi (plain Python here, compiled in the
    kernels) agree with libm and Python's ``%`` to about an ulp, quadrant edges included."""
    rng = np.random.default_rng(1)
    k = kernels.compiled()
    edges = [j * math.pi / 4 + e for j in range(-12, 13) for e in (-1e-12, 0.0, 1e-12)]
    xs = np.array([0.0, -0.0, 1e-300, *edges, *rng.uniform(-10.0, 10.0, 2000)])
    for x in xs.tolist():
        s, c = kernels.sincos(x)
        assert s == pytest.approx(math.sin(x), rel=0, abs=3e-16), x
        assert c == pytest.approx(math.cos(x), rel=0, abs=3e-16), x
        m = kernels.mod_two_pi(x)
        assert 0.0 <= m < 2.0 * math.pi and m == pytest.approx(x % (2.0 * math.pi), abs=2e-15)
    c_nb, s_nb = k.cos_sin(xs)  # the compiled loop (vectorised) gives the same values
    np.testing.assert_allclose(s_nb, np.sin(xs), rtol=0, atol=3e-16)
    np.testing.assert_allclose(c_nb, np.cos(xs), rtol=0, atol=3e-16)


def test_uhf_numba_filter_runs_exactly_as_the_numpy_filter() -> None:
    """Same counts, and everything else is shared code: the same particles bit for bit,
    also across a snapshot/restore of the numba filter."""
    cfg = uhf_config(500)
    a = UhfTagFilter(cfg.model_copy(update={"kernel": "numpy"}), seed=9)
    b = UhfTagFilter(cfg.model_copy(update={"kernel": "numba"}), seed=9)
    rng = np.random.default_rng(9)
    for k in range(12):
        odo = rng.normal([0.2, 0.0, 0.05], [0.02, 0.02, 0.02])
        sweep = sweep_for(a, (3.0 - 0.2 * k, 1.5), rng)
        for f in (a, b):
            f.update_motion(*odo)
            f.update_observation(*sweep)
        if k == 5:
            b = UhfTagFilter.restore(json.loads(json.dumps(b.snapshot())))
            assert b.config.kernel == "numba"
    for u, v in zip(a.particles(), b.particles(), strict=True):
        np.testing.assert_array_equal(u, v)
    # the estimate's sums run in order in the compiled kernel, pairwise in NumPy's
    assert a.status == b.status
    assert a.estimate().x == pytest.approx(b.estimate().x, rel=1e-12)


def _estimates_agree(a: object, b: object, rel: float = 1e-12) -> None:
    """Two estimates equal to ``rel`` of their own scale: the position to ``rel`` of the
    range plus the cloud's spread (a mean near 0 is a difference of large sums), the
    covariance to ``rel`` of its largest entry, ESS and spread to ``rel``."""
    from rfidloc.core.types import Estimate

    assert isinstance(a, Estimate) and isinstance(b, Estimate)
    scale = max(abs(a.x), abs(a.y)) + a.quality["spread_std_m"]
    assert abs(a.x - b.x) <= rel * scale and abs(a.y - b.y) <= rel * scale
    np.testing.assert_allclose(a.cov, b.cov, rtol=rel, atol=rel * np.max(np.abs(a.cov)))
    for key in ("ess", "spread_std_m"):
        assert a.quality[key] == pytest.approx(b.quality[key], rel=rel)
    assert a.status == b.status and a.t == b.t and a.theta is b.theta is None


def test_uhf_compiled_estimate_equals_the_numpy_one_to_rounding() -> None:
    """The one-call estimate (weights, mean, covariance, ESS) against the NumPy reference on
    the same particles: clouds spread and tight, far from and around the origin, weights
    flat, peaked, spanning more than exp's range, and none finite (uniform)."""
    kern = kernels.compiled()
    rng = np.random.default_rng(17)
    cfg = uhf_config(1000)
    ref = UhfTagFilter(cfg.model_copy(update={"kernel": "numpy"}), seed=1)
    fast = UhfTagFilter(cfg.model_copy(update={"kernel": "numba"}), seed=1)
    assert fast._kern is kern and ref._kern is None
    clouds = [
        rng.uniform(-10.0, 10.0, (1000, 2)),
        rng.normal([3.0, 1.5], 0.05, (1000, 2)),
        rng.normal([1e-3, -1e-3], 1e-4, (1000, 2)),
    ]
    logs = [
        np.zeros(1000),
        rng.normal(0.0, 3.0, 1000),
        np.concatenate([[0.0], rng.uniform(-2000.0, -1.0, 999)]),
        np.where(rng.random(1000) < 0.5, -800.0, 0.0),
        np.full(1000, -np.inf),
    ]
    for xy in clouds:
        for log_w in logs:
            for f in (ref, fast):
                f._xy, f._log_w = xy.copy(), log_w.copy()
            _estimates_agree(ref.estimate(), fast.estimate())
    mx, my, cxx, _, cyy, ess = kern.uhf_estimate_stats(clouds[0], logs[4])  # uniform
    assert ess == pytest.approx(1000.0) and (mx, my) == pytest.approx(np.mean(clouds[0], 0))
    assert (cxx, cyy) == pytest.approx(np.var(clouds[0], 0), rel=1e-12)


def test_uhf_compiled_update_refuses_a_bad_sweep_before_changing_anything() -> None:
    """The one-call update checks the sweep in the kernel: an antenna out of range or a
    non-finite power raises the NumPy path's error and leaves the filter (particles,
    weights, generator) as it was, so it continues as if the sweep never came."""
    cfg = uhf_config(300).model_copy(update={"kernel": "numba"})
    a, b = UhfTagFilter(cfg, seed=4), UhfTagFilter(cfg, seed=4)
    rng = np.random.default_rng(4)
    ant, tx, rd = sweep_for(a, (2.0, 1.0), rng)
    bad_ant = ant.copy()
    bad_ant[-1] = len(cfg.antennas)
    bad_tx = tx.copy()
    bad_tx[3] = np.nan
    with pytest.raises(ValueError, match="antenna indices"):
        b.update_observation(bad_ant, tx, rd)
    with pytest.raises(ValueError, match="finite"):
        b.update_observation(ant, bad_tx, rd)
    assert json.dumps(a.snapshot()) == json.dumps(b.snapshot())
    for f in (a, b):
        f.update_observation(ant, tx, rd)
    for u, v in zip(a.particles(), b.particles(), strict=True):
        np.testing.assert_array_equal(u, v)


def test_uhf_numba_kernel_refuses_tabulated_patterns_by_field() -> None:
    table = TabulatedPattern.from_pattern(PatchPattern())
    mounts = (AntennaMount(azimuth_rad=0.0), AntennaMount(azimuth_rad=1.0, pattern=table))
    UhfTagFilterConfig(antennas=mounts)  # fine with NumPy
    with pytest.raises(ValidationError, match=r"antennas\[1\]\.pattern.*patch pattern only"):
        UhfTagFilterConfig(antennas=mounts, kernel="numba")


@pytest.mark.parametrize("cell", [0.02, 0.5])
def test_compiled_mode_split_equals_the_numpy_one(cell: float) -> None:
    """Clusters, masses and Ashman's D of the compiled split equal NumPy's to rounding, on
    clouds with one, two and many modes, also with tied masses."""
    from rfidloc.core.particles import mode_split

    kern = kernels.compiled()
    rng = np.random.default_rng(11)
    clouds = [
        rng.normal(0.0, 5 * cell, (500, 2)),
        np.vstack([rng.normal(0.0, 2 * cell, (300, 2)), rng.normal(40 * cell, 3 * cell, (200, 2))]),
        rng.uniform(-100 * cell, 100 * cell, (1000, 2)),
        np.array([[0.0, 0.0], [100 * cell, 0.0]]),  # two clusters of equal mass
    ]
    for xy in clouds:
        for w in (rng.random(xy.shape[0]), np.ones(xy.shape[0])):
            want = mode_split(xy, w, cell)
            got = mode_split(xy, w, cell, kern)
            np.testing.assert_allclose(
                (got.second_weight, got.separation, got.spread),
                (want.second_weight, want.separation, want.spread),
                rtol=1e-12,
                atol=1e-15,
            )
    two = mode_split(clouds[1], np.ones(500), cell, kern)
    assert 0.3 < two.second_weight <= 0.4 and two.separation > 2.0


@pytest.mark.slow
def test_parallel_uhf_kernel_counts_as_the_serial_one() -> None:
    """The prange form (particle blocks on all cores; compiled on first use) gives the
    serial kernel's counts, also for a particle count that is not a multiple of a block."""
    flt = UhfTagFilter(uhf_config(1000, resample=False).model_copy(update={"kernel": "numba"}), 1)
    rng = np.random.default_rng(8)
    xy = np.ascontiguousarray(rng.uniform(-12.0, 12.0, (1777, 2)))
    ant, tx, rd = flt._check_sweep(*sweep_for(flt, (2.0, -1.0), rng, flip=0.2))
    args = (xy, *flt._kernel_model, ant, tx, rd, np.zeros(0))
    k = kernels.compiled()
    np.testing.assert_array_equal(k.uhf_disagreements(*args), k.uhf_disagreements_serial(*args))
