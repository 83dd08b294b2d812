"""The compiled validity-set evidence of the map matcher against the NumPy reference."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from rfidloc.core import kernels
from rfidloc.core.estimators.map_match import MapMatchConfig, MapMatcher, PowerMapCache
from rfidloc.core.pathloss import PathLossModel, QuadraticLoss, simulate_rss
from rfidloc.estimation.map_match import PLUGIN as MAP_MATCH

pytestmark = pytest.mark.skipif(not kernels.numba_available(), reason="needs numba")

TRIANGLE = ((0.0, 0.0), (0.8, 0.0), (0.0, 0.8))
MODEL = PathLossModel(p_r_d0_dbm=-40.0, q=2.0, angle_loss=QuadraticLoss(coeff_db_per_deg2=5e-3))
CASES: dict[str, dict[str, Any]] = {
    "triangle": {"tags_xy": TRIANGLE},
    "offset pivot, turned antenna": {
        "tags_xy": ((0.3, -0.2), (0.8, 0.0), (0.0, 0.8)),
        "antenna_xy": (1.0, -2.0),
        "antenna_boresight_rad": 2.3,
    },
    "four tags, coarse 16": {
        "tags_xy": ((0.0, 0.0), (0.6, 0.0), (0.6, 0.5), (0.0, 0.5)),
        "cov_q_levels": 16,
    },
    "line, coarse 12": {"tags_xy": ((0.0, 0.0), (0.4, 0.0), (0.8, 0.0)), "cov_q_levels": 12},
    "80 headings (the search table's parts cell by cell, not by theta runs)": {
        "tags_xy": TRIANGLE,
        "q_theta": 80,
        "cov_q_levels": 10,
    },
    "search table of 223,260 cells (its origin poses not cached)": {
        "tags_xy": TRIANGLE,
        "q_levels": 60,
        "cov_q_levels": 12,
    },
}


def _config(kernel: str, variant: str = "faithful", **kw: object) -> MapMatchConfig:
    base: dict[str, object] = {"path_loss": MODEL, "q_levels": 30, "kernel": kernel}
    base.update(MAP_MATCH.variants[variant])
    base.update(kw)
    return MapMatchConfig.model_validate(base)


def _readings(m: MapMatcher, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        pose = m.poses_of_cells(np.array([int(rng.integers(m.power_map.n_cells))]))[0]
        d, phi = m.polar_of_tags(pose)
        sigma = float(rng.choice([0.0, 1.0, 3.0]))
        out.append(
            simulate_rss(m.config.path_loss, d, phi, sigma_db=sigma, delta_p_db=1.0, rng=rng)
        )
    return out


def _rows_of(m: MapMatcher, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` readings for ``m`` and the compiled call's rows for them on its covariance
    table (``set_evidence_many``, ``m``'s C for every row)."""
    pm, kern = m._cov_map, m._kern
    assert kern is not None
    g, frames = pm.geometry, pm.origin_frames(m.config.tags_xy[0])
    readings = np.array(_readings(m, n, seed))
    c2 = np.full(len(readings), m._c**2)
    rows = kern.set_evidence_many(
        pm.powers, readings, c2, frames, g.n_d, g.n_phi, g.n_theta, pm.block_bounds
    )
    return readings, rows


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_set_evidence_equals_the_reference(case: str) -> None:
    """On many readings the kernel finds the same cells, parts and counts as the k-d
    search and labelling, and the same covariance and mode split to 1e-9."""
    cache = PowerMapCache(8)
    m = MapMatcher(_config("numba", **CASES[case]), 0, cache)
    compiled = parts = small = 0
    for reading in _readings(m, 150, 7):
        m._valid_reading = np.asarray(reading, dtype=float)
        ref_cov, ref_n, ref_modes = m._evidence_reference()
        found = m._evidence_compiled()
        if found is None:  # the reference's own: a set thinned in the k-d tree's order
            cells = m._cov_map.cells_within(m._valid_reading, m._c)
            assert cells.size > m.config.cov_max_cells
            continue
        small += m._cov_map.cells_within(m._valid_reading, m._c, exact=False).size < 32
        cov, n, modes = found
        compiled += 1
        parts += modes.second_weight > 0.0
        assert n == ref_n
        np.testing.assert_allclose(cov, ref_cov, rtol=1e-9, atol=1e-15)
        assert modes.second_weight == ref_modes.second_weight  # the same parts, exactly
        np.testing.assert_allclose(
            [modes.separation, modes.spread],
            [ref_modes.separation, ref_modes.spread],
            rtol=1e-9,
            atol=1e-15,
        )
    assert compiled >= 100
    assert parts >= 3
    assert small >= 10  # sets on the search table (too few coarse cells)


def test_the_kernel_sums_as_numpy_does() -> None:
    """The means' sums equal ``numpy.sum`` bit for bit, for sizes around every block edge."""
    kern: Any = MapMatcher(_config("numba", tags_xy=TRIANGLE), 0, PowerMapCache(2))._kern
    rng = np.random.default_rng(2)
    for n in [*range(1, 300), 1000, 4000, 5001]:
        a = rng.normal(size=n) * 10.0 ** rng.uniform(-5, 5, size=n)
        assert kern._pairwise(a, n) == np.sum(a)


@pytest.mark.parametrize("q", [2, 3, 6])
def test_the_kernel_finds_the_references_parts_on_tiny_tables(q: int) -> None:
    """Directly on tables of 2-6 headings (theta wrapping round within a few cells) and
    any threshold: the same cells within C, the same parts (sizes, order) and moments as
    the k-d search, ``ndimage.label`` and the NumPy moments."""
    from rfidloc.core import kernels_map_match as km

    m = MapMatcher(_config("numba", tags_xy=TRIANGLE, cov_q_levels=q), 0, PowerMapCache(8))
    pm, kern, rng = m._cov_map, m._kern, np.random.default_rng(5)
    assert kern is not None
    g, frames = pm.geometry, pm.origin_frames(TRIANGLE[0])
    split = 0
    for reading in _readings(m, 60, 3):
        c = float(rng.uniform(0.5, 12.0))
        out = kern.set_evidence(
            pm.powers, reading, c * c, frames, g.n_d, g.n_phi, g.n_theta, pm.block_bounds
        )
        cells = np.sort(pm.cells_within(reading, c, exact=False))
        assert out[km.N_CELLS] == cells.size
        if cells.size < 2:
            continue
        mean, cov = m._set_moments(cells, pm)
        assert list(out[km.MEAN : km.MEAN + 3]) == list(mean)  # NumPy's sums, bit for bit
        np.testing.assert_allclose(out[km.COV : km.COV + 9], cov.ravel(), rtol=1e-9, atol=1e-15)
        modes = m._set_modes(cells, pm)
        if out[km.N_PARTS] < 2:
            assert modes.second_weight == 0.0
            continue
        split += 1
        assert out[km.SIZE_2] / cells.size == modes.second_weight
        m1, s1 = out[km.MEAN_1 : km.MEAN_1 + 3], out[km.COV_1 : km.COV_1 + 9].reshape(3, 3)
        m2, s2 = out[km.MEAN_2 : km.MEAN_2 + 3], out[km.COV_2 : km.COV_2 + 9].reshape(3, 3)
        from rfidloc.core.estimators.map_match import _mode_split

        got = _mode_split(m1, s1, m2, s2, modes.second_weight, g)
        np.testing.assert_allclose(
            [got.separation, got.spread], [modes.separation, modes.spread], rtol=1e-9
        )
    assert split >= 1


@pytest.mark.parametrize("variant", ["faithful", "temporal", "posterior"])
def test_matchers_of_both_kernels_give_the_same_estimates(variant: str) -> None:
    """Fed the same rounds, a compiled and a reference matcher publish the same poses,
    statuses and quality, and covariances equal to 1e-9."""
    cache = PowerMapCache(8)
    kw = {"tags_xy": TRIANGLE, "antenna_xy": (1.0, -2.0), "antenna_boresight_rad": 0.7}
    a = MapMatcher(_config("numba", variant, **kw), 3, cache)
    b = MapMatcher(_config("numpy", variant, **kw), 3, cache)
    assert a._kern is not None and b._kern is None
    rng = np.random.default_rng(11)
    pose = a.poses_of_cells(np.array([12_345]))[0]
    statuses = set()
    for i in range(60):
        if i == 30:  # the object moves
            pose = a.poses_of_cells(np.array([20_000]))[0]
        d, phi = a.polar_of_tags(pose)
        r = list(simulate_rss(MODEL, d, phi, sigma_db=1.0, delta_p_db=1.0, rng=rng))
        a.update_observation(r, t=float(i))
        b.update_observation(r, t=float(i))
        ea, eb = a.estimate(), b.estimate()
        assert (ea.x, ea.y, ea.theta, ea.status) == (eb.x, eb.y, eb.theta, eb.status)
        np.testing.assert_allclose(ea.cov, eb.cov, rtol=1e-9, atol=1e-15)
        assert ea.quality.keys() == eb.quality.keys()
        np.testing.assert_allclose(
            list(ea.quality.values()), list(eb.quality.values()), rtol=1e-9, atol=1e-12
        )
        statuses.add(ea.status)
    assert len(statuses) >= 2


def test_the_same_reading_reuses_the_set_after_the_refresh_count() -> None:
    """A refresh due by count on an unchanged reading keeps the set (it would be the same)
    and restarts the count, as a recomputation would."""
    m = MapMatcher(_config("numba", tags_xy=TRIANGLE, cov_refresh_valid=2), 0, PowerMapCache(4))
    pose = m.poses_of_cells(np.array([12_345]))[0]
    d, phi = m.polar_of_tags(pose)
    r = list(MODEL.mean_rss_dbm(d, phi))
    calls = []
    real = m._evidence_compiled

    def counted() -> Any:
        calls.append(1)
        return real()

    m._evidence_compiled = counted  # type: ignore[method-assign]
    for _ in range(5):
        m.update_observation(r)
        m.estimate()
    assert len(calls) == 1
    assert m._cov_memo is not None and m._cov_memo[0] >= 4


WARM_SCRIPT = """
import json, sys
import numpy as np
from rfidloc.core.estimators.map_match import MapMatchConfig, MapMatcher
from rfidloc.core.pathloss import simulate_rss

config = MapMatchConfig.model_validate(json.loads(sys.argv[1]))
m = MapMatcher(config)
kern, names = m._kern, ("set_evidence", "set_evidence_many", "set_evidence_cells")
compiled = {n: getattr(kern, n) for n in names}
made = [len(compiled[n].signatures) for n in names]
calls = dict.fromkeys(names, 0)
for n in names:  # count the calls of the estimates below
    def counted(*a, _f=compiled[n], _n=n):
        calls[_n] += 1
        return _f(*a)
    setattr(kern, n, counted)
rng = np.random.default_rng(3)
for i in range(40):
    pose = m.poses_of_cells(np.array([int(rng.integers(m.power_map.n_cells))]))[0]
    d, phi = m.polar_of_tags(pose)
    sigma = (0.0, 3.0)[i % 2]  # small sets (the search table's) and large (the coarse one's)
    rss = simulate_rss(config.path_loss, d, phi, sigma_db=sigma, delta_p_db=1.0, rng=rng)
    m.update_observation(rss)
    if i >= 20:  # the later rounds as a feeder runs them, batched per reader round
        MapMatcher.prepare_evidence([m])
    m.estimate()
print(json.dumps([made, [len(compiled[n].signatures) for n in names], calls]))
"""


def test_a_new_matcher_has_its_kernels_compiled_before_its_first_estimate() -> None:
    """In a fresh process, making a matcher compiles (or loads from numba's cache) and calls
    its kernels (one set, the batch of a reader round, a set of given cells), so its
    estimates compile nothing: a compile in the first estimate held
    a service worker for seconds (tens on a loaded host) and the queued rounds were shed."""
    config = _config("numba", tags_xy=TRIANGLE).model_dump_json()
    out = subprocess.run(
        [sys.executable, "-c", WARM_SCRIPT, config],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    made, after, calls = json.loads(out.stdout.splitlines()[-1])
    assert all(calls.values()), calls  # the estimates used every kernel
    assert made == after and min(made) >= 1, (made, after)


def test_evidence_prepared_for_many_matchers_equals_their_own() -> None:
    """``MapMatcher.prepare_evidence`` (one compiled call for the matchers of a round) and
    each matcher's own evidence give the same estimates bit for bit, over rounds where
    some matchers recompute their set and others keep it; the batched kernel equals the
    single one row by row."""
    from rfidloc.core import kernels_map_match as km

    cache = PowerMapCache(8)
    kws: list[dict[str, Any]] = [
        {"tags_xy": TRIANGLE, "antenna_xy": (1.0, -2.0), "antenna_boresight_rad": 0.7},
        {"tags_xy": TRIANGLE, "antenna_xy": (0.0, 0.0), "antenna_boresight_rad": -1.2},
        {"tags_xy": TRIANGLE, "antenna_xy": (3.0, 1.0), "antenna_boresight_rad": 2.0},
    ]
    batched = [MapMatcher(_config("numba", **kw), i, cache) for i, kw in enumerate(kws)]
    single = [MapMatcher(_config("numba", **kw), i, cache) for i, kw in enumerate(kws)]
    rng = np.random.default_rng(4)
    poses = [
        m.poses_of_cells(np.array([int(rng.integers(m.power_map.n_cells))]))[0] for m in single
    ]
    prepared = 0
    for i in range(40):
        for a, b, pose in zip(batched, single, poses, strict=True):
            d, phi = a.polar_of_tags(pose)
            r = list(simulate_rss(MODEL, d, phi, sigma_db=1.0, delta_p_db=1.0, rng=rng))
            a.update_observation(r, t=float(i))
            b.update_observation(r, t=float(i))
        due = [m._kernel_due() is not None for m in batched]
        MapMatcher.prepare_evidence(batched)
        prepared += sum(m._pending is not None for m in batched)
        assert [m._pending is not None for m in batched] == due
        for a, b in zip(batched, single, strict=True):
            ea, eb = a.estimate(), b.estimate()
            assert (ea.x, ea.y, ea.theta, ea.status, ea.quality) == (
                eb.x,
                eb.y,
                eb.theta,
                eb.status,
                eb.quality,
            )
            assert np.array_equal(ea.cov, eb.cov)
    assert 5 <= prepared < 3 * 40  # some rounds recompute, others keep the set
    pm, kern = batched[0]._cov_map, batched[0]._kern
    assert kern is not None
    g, frames = pm.geometry, pm.origin_frames(TRIANGLE[0])
    readings, many = _rows_of(batched[0], 20, 9)
    c2 = np.full(len(readings), batched[0]._c ** 2)
    for r, row in zip(readings, many, strict=True):
        one = kern.set_evidence(
            pm.powers, r, c2[0], frames, g.n_d, g.n_phi, g.n_theta, pm.block_bounds
        )
        assert np.array_equal(row, one)
    assert any(row[km.N_CELLS] >= 2 for row in many)


def test_evidence_of_many_rows_equals_each_rows_own() -> None:
    """The covariances and mode splits of a round's kernel rows, derived with their 3x3
    products and solves stacked (``_evidence_many``), equal each row's own
    ``_evidence_of`` bit for bit, for matchers of different antennas, rows of one and two
    parts, and rows the compiled path does not take as they are (None)."""
    from rfidloc.core import kernels_map_match as km
    from rfidloc.core.estimators.map_match import _evidence_many

    cache = PowerMapCache(8)
    ms = [
        MapMatcher(_config("numba", tags_xy=TRIANGLE, antenna_boresight_rad=b), 0, cache)
        for b in (0.7, -1.2, 2.0)
    ]
    pm = ms[0]._cov_map
    _, rows = _rows_of(ms[0], 90, 5)
    owners = [ms[i % 3] for i in range(len(rows))]
    got = _evidence_many(owners, rows, pm)
    taken = two = 0
    for m, row, ev in zip(owners, rows, got, strict=True):
        if not m._evidence_rows_of(row):
            assert ev is None
            continue
        taken += 1
        two += row[km.N_PARTS] >= 2
        cov, n, modes = m._evidence_of(row, pm)
        assert ev is not None and np.array_equal(ev[0], cov) and (ev[1], ev[2]) == (n, modes)
    assert taken > two > 0 and taken < len(rows)


def test_skipping_runs_outside_c_finds_the_full_scans_cells() -> None:
    """The (d, phi) runs the block bounds rule out hold no cell within C: with bounds that
    rule nothing out the kernel's result is the same, bit for bit."""
    m = MapMatcher(_config("numba", tags_xy=TRIANGLE, cov_q_levels=16), 0, PowerMapCache(8))
    pm, kern = m._cov_map, m._kern
    assert kern is not None
    g, frames = pm.geometry, pm.origin_frames(TRIANGLE[0])
    open_bounds = np.empty_like(pm.block_bounds)
    open_bounds[:, 0, :], open_bounds[:, 1, :] = -np.inf, np.inf
    for reading in _readings(m, 60, 12):
        c2 = float(np.random.default_rng(len(reading)).uniform(0.5, 6.0)) ** 2
        args = (pm.powers, reading, c2, frames, g.n_d, g.n_phi, g.n_theta)
        assert np.array_equal(
            kern.set_evidence(*args, pm.block_bounds), kern.set_evidence(*args, open_bounds)
        )
