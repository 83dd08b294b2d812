"""The site-load warm-ups reach every compiled kernel an estimator kind can call.

``kernels.ESTIMATOR_KERNELS`` lists them per kind; the list is held against the estimator
modules' calls (read from their source), and, in a fresh interpreter, against what the
warm-ups compile: each listed kernel has a compiled signature after its kind's warm-up, and
a live-like run of the filters after it (reinitialisations, resampling, sweeps through the
general path) compiles nothing more.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from rfidloc.core import kernels

CORE = Path(kernels.__file__).parent / "estimators"
#: The core estimator modules of each kind.
MODULES = {
    "hf_mcl": ("hf_mcl",),
    "uhf_tag_pf": ("uhf_tag_pf",),
    "phase_track": ("phase_track", "phase_track_rigid"),
    "fixed_tag": ("fixed_tag",),
    "map_match": ("map_match", "map_match_missing"),
}
_CALL = re.compile(r"\b(?:self\._kern|kern)\.(\w+)\(")
_MODE_SPLIT = re.compile(r"\bmode_split\([^)]*kern\)")  # particles.mode_split's kernel


def _called(kind: str) -> set[str]:
    names: set[str] = set()
    for mod in MODULES[kind]:
        src = (CORE / f"{mod}.py").read_text()
        names |= set(_CALL.findall(src))
        if _MODE_SPLIT.search(src):
            names.add("mode_split_stats")
    return names


@pytest.mark.parametrize("kind", sorted(MODULES))
def test_the_list_is_the_kernels_the_estimator_calls(kind: str) -> None:
    assert set(kernels.ESTIMATOR_KERNELS[kind]) == _called(kind)


def test_every_kind_is_listed() -> None:
    from rfidloc.estimation import _BUILT_IN

    assert set(kernels.ESTIMATOR_KERNELS) == set(MODULES) == {p.kind for p in _BUILT_IN}


# Run in a fresh interpreter: no kernel compiled by another test, so a signature is there
# only when the warm-up (or the run after it) compiled it.
_SCRIPT = r"""
import json
import numpy as np
from rfidloc.core import kernels, kernels_map_match
from rfidloc.core.estimators import fixed_tag, hf_mcl, map_match, phase_track, uhf_tag_pf
from rfidloc.estimation import phase_track as phase_track_plugin

k, km = kernels.compiled(), kernels_map_match.compiled()
def sigs():
    return {kind: {n: len((km if kind == "map_match" else k).__dict__[n].signatures)
                   for n in names} for kind, names in kernels.ESTIMATOR_KERNELS.items()}

rng = np.random.default_rng(0)
tags = np.array([(x, y) for x in np.arange(0.0, 3.0, 0.3) for y in np.arange(0.0, 3.0, 0.3)])
hf_cfg = hf_mcl.HfMclConfig()
uhf_cfg = uhf_tag_pf.UhfTagFilterConfig()
hf_mcl.warm_kernels(hf_cfg, tags)
uhf_tag_pf.warm_kernels(uhf_cfg)
phase_track_plugin._warm_kernels(phase_track.PhaseTrackConfig())
fixed_tag._warm(k)
map_match._compiled_evidence()
warm = sigs()

# live-like: reads far from the belief (eq. 4's reinitialisation), one and several a period
f = hf_mcl.HfMcl(hf_cfg, tags, 1)
n_readers = len(hf_cfg.reader_positions_m)
for i in range(12):
    f.update_motion(0.05, 0.0, 0.02)
    d = [(int(rng.integers(n_readers)), int(rng.integers(len(tags)))) for _ in range(1 + i % 3)]
    f.update_observation(d, t=0.1 * i)
    f.estimate()
# sweeps of several antennas, plain and as lists (the general path's checks)
u = uhf_tag_pf.UhfTagFilter(uhf_cfg, seed=1)
n_ant = len(uhf_cfg.antennas)
for i in range(6):
    ant = np.arange(4, dtype=np.intp) % n_ant
    tx = np.array([15.0, 20.0, 25.0, 30.0])
    read = np.array([False, i % 2 == 0, True, True])
    u.update_motion(0.1, 0.0, 0.05)
    if i % 2:
        u.update_observation(ant.tolist(), tx.tolist(), read.tolist())
    else:
        u.update_observation(ant, tx, read)
    u.estimate()
print(json.dumps({"warm": warm, "after": sigs()}))
"""


@pytest.mark.skipif(not kernels.numba_available(), reason=kernels.NEEDS_NUMBA)
def test_warm_ups_compile_every_kernel_the_live_path_calls() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _SCRIPT], capture_output=True, text=True, timeout=600, check=True
    )
    got = json.loads(out.stdout.strip().splitlines()[-1])
    missing = {kind: [n for n, c in s.items() if not c] for kind, s in got["warm"].items()}
    assert missing == {kind: [] for kind in kernels.ESTIMATOR_KERNELS}
    assert got["after"] == got["warm"]  # nothing compiled after the warm-ups
