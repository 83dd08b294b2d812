"""The compiled HF MCL step (``HfMclConfig.kernel="numba"``) against the NumPy step.

Both kernels draw the same random numbers in the same order, so on the benchmark's recorded
drive they give the same accuracy and status sequence; the numba kernel is deterministic by
seed and continues bit-exactly after a snapshot/restore (including the variants, whose own
parts stay NumPy code). Compilation happens once per machine (``cache=True``).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from rfidloc.bench.estimators import McLRun, mcl_config, mean_error_mm, record_mcl_run
from rfidloc.core.estimators.hf_mcl import VARIANTS, HfMcl, HfMclConfig, apply_variant
from rfidloc.core.types import Status

pytest.importorskip("numba")

RUN = record_mcl_run(seed=5, edges=1)


def _numba(cfg: HfMclConfig) -> HfMclConfig:
    return cfg.model_copy(update={"kernel": "numba"})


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
    cfg = apply_variant(mcl_config(), variant)
    est_np, st_np, _ = _drive(RUN, cfg, seed=2)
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
        _numba(apply_variant(apply_variant(mcl_config(), "negative+recovery"), "kld")),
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
    """numba is imported only for kernel="numba"; without it that config says so."""
    code = """
import sys
sys.modules["numba"] = None  # as if numba were not installed
from pydantic import ValidationError
from rfidloc.core.estimators.hf_mcl import HfMcl, HfMclConfig
HfMcl(HfMclConfig(), [[0.0, 0.0], [0.1, 0.0]], seed=1).update_motion(0.01, 0.0, 0.0)
try:
    HfMclConfig(kernel="numba")
except ValidationError as exc:
    print(exc)
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert 'kernel="numba" needs the numba package' in out.stdout
    lazy = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from rfidloc.core.estimators.hf_mcl import HfMcl, HfMclConfig; "
            "HfMcl(HfMclConfig(), [[0.0, 0.0]], seed=1); print('numba' in sys.modules)",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert lazy.stdout.strip() == "False"
