"""The map matcher over the tags read (``missing_tags``): poses an object with an unread tag."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rfidloc import wire
from rfidloc.core.estimators.map_match import MapMatchConfig, MapMatcher, PowerMapCache
from rfidloc.core.estimators.map_match_missing import MissingTagsMatcher, make_matcher
from rfidloc.core.pathloss import PathLossModel, QuadraticLoss, simulate_rss
from rfidloc.core.types import Status
from rfidloc.estimation import Feeder, Resources, resolve_site
from rfidloc.estimation.map_match import PLUGIN as MAP_MATCH
from rfidloc.scoring import StatusScore
from rfidloc.sites import Site, load_site

EXAMPLES = Path(__file__).parents[2] / "examples" / "sites"

# a square with a fifth tag at its centre; tag 4 (index 4) is never read
PENTA = ((0.0, 0.0), (0.8, 0.0), (0.8, 0.8), (0.0, 0.8), (0.4, 0.4))
MODEL = PathLossModel(p_r_d0_dbm=-40.0, q=2.0, angle_loss=QuadraticLoss(coeff_db_per_deg2=5e-3))


def config(variant: str, **kw: object) -> MapMatchConfig:
    base: dict[str, object] = {
        "tags_xy": PENTA,
        "path_loss": MODEL,
        "q_levels": 30,
        "sigma_db": 1.0,
        "delta_p_db": 1.0,
    }
    base.update(MAP_MATCH.variants[variant])
    base.update(kw)
    return MapMatchConfig.model_validate(base)


@pytest.fixture(scope="module")
def cache() -> PowerMapCache:
    return PowerMapCache(max_entries=8)


def reading(m: MapMatcher, pose: np.ndarray, rng: np.random.Generator, unread: set[int]):
    d, phi = m.polar_of_tags(pose)
    r = simulate_rss(MODEL, d, phi, sigma_db=1.0, delta_p_db=1.0, rng=rng)
    return [None if j in unread else float(v) for j, v in enumerate(r)]


def test_an_object_with_a_tag_never_read_is_posed_by_the_variant_only(
    cache: PowerMapCache,
) -> None:
    faithful = make_matcher(config("faithful"), 0, cache)
    variant = make_matcher(config("missing_tags"), 0, cache)
    assert isinstance(faithful, MapMatcher) and isinstance(variant, MissingTagsMatcher)
    pose = faithful.poses_of_cells(np.array([20_000]))[0]
    d, phi = faithful.polar_of_tags(pose)
    exact = [float(v) for v in MODEL.mean_rss_dbm(d, phi)]
    exact[4] = None  # type: ignore[call-overload]
    for _ in range(12):
        faithful.update_observation(exact)
        variant.update_observation(exact)
    assert faithful.current_pose() is None and faithful.status == Status.INITIALISING
    est = variant.estimate()
    assert (est.x, est.y) == pytest.approx(tuple(pose[:2]), abs=1e-6)
    assert est.quality["n_tags_read"] == 4.0
    assert variant.last_valid


@pytest.mark.parametrize("point", ["cell", "posterior"])
def test_all_tags_read_gives_the_faithful_pose(point: str, cache: PowerMapCache) -> None:
    rng = np.random.default_rng(3)
    faithful = MapMatcher(config("faithful", point=point, averaging_window=3), 0, cache)
    variant = MissingTagsMatcher(config("missing_tags", point=point, averaging_window=3), 0, cache)
    pose = faithful.poses_of_cells(np.array([12_345]))[0]
    for _ in range(5):
        r = reading(faithful, pose, rng, set())
        faithful.update_observation(r)
        variant.update_observation(r)
        a, b = faithful.estimate(), variant.estimate()
        assert (a.x, a.y, a.theta, a.status) == (b.x, b.y, b.theta, b.status)
        np.testing.assert_array_equal(a.cov, b.cov)


def test_two_tags_pose_but_never_converge_and_one_tag_gives_nothing(
    cache: PowerMapCache,
) -> None:
    rng = np.random.default_rng(5)
    m = MissingTagsMatcher(config("missing_tags"), 0, cache)
    pose = m.full.poses_of_cells(np.array([15_000]))[0]
    for _ in range(10):
        m.update_observation(reading(m.full, pose, rng, {1, 2, 3, 4}))
    assert m.current_pose() is None and m.status == Status.INITIALISING
    for _ in range(30):
        m.update_observation(reading(m.full, pose, rng, {2, 3, 4}))
        assert m.status != Status.CONVERGED
    assert m.current_pose() is not None and m.n_read == 2
    for _ in range(10):  # back to one tag: lost
        m.update_observation(reading(m.full, pose, rng, {1, 2, 3, 4}))
    assert m.status == Status.LOST


def test_converged_poses_with_a_tag_unread_lie_in_their_2sigma_ellipse(
    cache: PowerMapCache,
) -> None:
    """Noisy single readings anywhere on the map with tag 4 never read: many converge, and
    most of those have the true pose inside the published 95 % ellipse."""
    cfg = config("missing_tags")
    rng = np.random.default_rng(1)
    score = StatusScore()
    for _ in range(60):
        m = MissingTagsMatcher(cfg, 0, cache)
        pose = m.full.poses_of_cells(np.array([int(rng.integers(m.power_map.n_cells))]))[0]
        m.update_observation(reading(m.full, pose, rng, {4}))
        if m.last_valid:
            e = m.estimate()
            dtheta = float(np.remainder(e.theta - pose[2] + np.pi, 2 * np.pi) - np.pi)
            score.add(str(e.status), (e.x - pose[0], e.y - pose[1]), e.cov, dtheta)
    assert score.n_converged >= 10
    assert score.converged_in_2sigma >= 0.85


def test_snapshot_restore_continues_exactly(cache: PowerMapCache) -> None:
    cfg = config("missing_tags", averaging_window=3)
    rng = np.random.default_rng(9)
    a = MissingTagsMatcher(cfg, 7, cache)
    pose = a.full.poses_of_cells(np.array([22_000]))[0]
    rs = [reading(a.full, pose, rng, {4} if i % 4 else {1, 4}) for i in range(12)]

    def run(m: MissingTagsMatcher, part: list) -> list[tuple]:
        out = []
        for r in part:
            m.update_observation(r)
            e = m.estimate()
            out.append((e.x, e.y, e.theta, e.cov.tobytes(), e.status))
        return out

    ref = run(MissingTagsMatcher(cfg, 7, cache), rs)
    run(a, rs[:5])
    b = MissingTagsMatcher.restore(json.loads(json.dumps(a.snapshot())), cache)
    assert run(b, rs[5:]) == ref[5:]


def _dock(variant: str) -> Site:
    """The map-match example site (a 3-tag pallet), coarse table, the given variant."""
    doc = load_site(EXAMPLES / "map-match.yaml").model_dump(mode="json")
    doc["objects"][0]["estimator"] = {
        "kind": "map_match",
        "variant": variant,
        "params": {"q_levels": 30},
    }
    return Site.model_validate(doc)


def test_the_site_variant_poses_a_pallet_with_a_tag_never_read_through_the_feeders() -> None:
    """Rounds of the fixed reader with tag A0A00003 never read: the faithful plug-in gives
    no pose, the site's `missing_tags` variant one per round (never converged on 2 tags),
    and its group feeder resumes from a snapshot."""
    rounds = [
        wire.QueuedRound.of(
            wire.ReadRound.model_validate(
                {
                    "reader_id": "dock0",
                    "seq": k,
                    "t": float(k),
                    "antenna": 1,
                    "reads": [
                        {"epc": "A0A00001", "rssi_dbm": -44.0 + 0.1 * (k % 3)},
                        {"epc": "A0A00002", "rssi_dbm": -46.0},
                    ],
                }
            )
        )
        for k in range(8)
    ]

    def run(feeder: Feeder[Any], part: list[wire.QueuedRound]) -> list[tuple]:
        out = []
        for rnd in part:
            out += [
                (o.estimate.x, o.estimate.y, o.estimate.status)
                for o in feeder.outputs(feeder.on_rounds([rnd], batch=False))
            ]
        return out

    outs = {}
    for variant in ("faithful", "missing_tags"):
        specs = resolve_site(_dock(variant))
        (feeder,) = MAP_MATCH.feeders(specs, seed=1, resources=Resources())
        first = run(feeder, rounds[:5])
        again = MAP_MATCH.feeders(specs, seed=1, resources=Resources())[0]
        again.restore(json.loads(json.dumps(feeder.snapshot())))
        outs[variant] = (first, run(feeder, rounds[5:]), run(again, rounds[5:]))
    assert outs["faithful"] == ([], [], [])
    first, rest, rest_again = outs["missing_tags"]
    assert len(first) == 5 and rest == rest_again and len(rest) == 3
    assert all(s != Status.CONVERGED for _, _, s in first + rest)
