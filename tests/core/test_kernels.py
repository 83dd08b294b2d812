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


@pytest.mark.parametrize("variant", ["faithful", *VARIANTS])
def test_numba_kernel_has_the_numpy_kernels_accuracy(variant: str) -> None:
    cfg = HF_MCL.with_variant(mcl_config(), variant)
    est_np, st_np, _ = _drive(RUN, _numpy(cfg), seed=2)
    est_nb, st_nb, _ = _drive(RUN, _numba(cfg), seed=2)
    e_np, e_nb = mean_error_mm(RUN, est_np), mean_error_mm(RUN, est_nb)
    assert e_np < 30.0  # the drive is tracked at all
    assert abs(e_nb - e_np) <= 0.10 * e_np, (e_nb, e_np)
    agree = np.mean([a is b for a, b in zip(st_np, st_nb, strict=True)])
    assert agree >= 0.9, agree
    assert Status.CONVERGED in st_nb
    # Same draws in the same order: the early estimates agree to rounding.
    np.testing.assert_allclose(est_nb[:50], est_np[:50], rtol=0, atol=1e-6)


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
    runs = {}
    for kernel in ("numpy", "numba"):
        mcl = HfMcl(mcl_config().model_copy(update={"kernel": kernel}), RUN.tag_map, seed=1)
        mcl.update_motion(0.01, 0.0, 0.02, dt=0.5)
        runs[kernel] = mcl.particles()
        with pytest.raises(ValueError, match="out of range"):
            mcl.update_observation([(0, RUN.tag_map.shape[0])])
    np.testing.assert_allclose(runs["numba"][0], runs["numpy"][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(runs["numba"][1], runs["numpy"][1], rtol=0, atol=1e-12)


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
    assert (a.estimate().x, a.status) == (b.estimate().x, b.status)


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
