"""The pure zone logic (rfidloc.zones): geometry validation, the inside probability, and the
event tracker's hysteresis, dwell, moved, appeared and lost."""

from __future__ import annotations

import math
from pathlib import Path
from statistics import NormalDist

import numpy as np
import pytest
import yaml
from shapely.geometry import box

from rfidloc.sites import Site, load_site
from rfidloc.yamldoc import DocumentError
from rfidloc.zones import (
    SIGMA_POINTS,
    EventTracker,
    MovedRule,
    Zone,
    inside_probability,
    zone_geometry,
)

EXAMPLE = Path(__file__).parents[2] / "examples" / "sites" / "warehouse-zones.yaml"
SQUARE = {"type": "Polygon", "coordinates": [[[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]]]}


def pose(t: float, x: float, y: float = 1.0, std: float = 0.1, **kw: object) -> dict:
    doc = {
        "entity_id": "e1",
        "kind": "robot",
        "frame": "world",
        "t_update": t,
        "x": x,
        "y": y,
        "cov": [[std**2, 0.0, 0.0], [0.0, std**2, 0.0], [0.0, 0.0, 0.1]],
        "status": "converged",
    }
    return doc | kw


def run(tracker: EventTracker, poses: list[dict]) -> list[tuple[str, str | None]]:
    return [(e.type, e.zone) for p in poses for e in tracker.update(p)]


# ---------------------------------------------------------------- geometry


@pytest.mark.parametrize(
    ("geometry", "message"),
    [
        (
            {"type": "Polygon", "coordinates": [[[0, 0], [2, 2], [2, 0], [0, 2], [0, 0]]]},
            "invalid polygon: Self-intersection",
        ),
        ({"type": "Polygon", "coordinates": [[[0, 0], [2, 0], [2, 2], [0, 2]]]}, "not closed"),
        ({"type": "Polygon", "coordinates": [[[0, 0], [2, 0], [0, 0]]]}, "at least 4"),
        ({"type": "Point", "coordinates": [0, 0]}, "neither Polygon nor MultiPolygon"),
        ({"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [2, 0], [0, 0]]]}, "invalid"),
    ],
)
def test_invalid_geometries_are_refused_with_one_line(geometry: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message) as info:
        zone_geometry(geometry)
    assert "\n" not in str(info.value)


def test_a_site_with_a_self_intersecting_zone_names_the_zone_in_one_line(tmp_path) -> None:
    doc = yaml.safe_load(EXAMPLE.read_text())
    doc["zones"][0]["geometry"]["coordinates"] = [[[0, 0], [2, 2], [2, 0], [0, 2], [0, 0]]]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(DocumentError) as info:
        load_site(path)
    text = str(info.value)
    assert "\n" not in text and "zones.0" in text and "Self-intersection" in text


def test_zone_ids_are_unique_and_hysteresis_is_ordered() -> None:
    site = load_site(EXAMPLE).model_dump(mode="json")
    twice = site | {"zones": site["zones"] + site["zones"][:1]}
    with pytest.raises(ValueError, match=r"zones\[3\]\.id: 'aisle-east' is used twice"):
        Site.model_validate(twice)
    flipped = site | {"zones": [site["zones"][0] | {"p_in": 0.3, "p_out": 0.5}]}
    with pytest.raises(ValueError, match=r"p_out: 0\.5 must be below p_in 0\.3"):
        Site.model_validate(flipped)
    reserved = site | {"zones": [site["zones"][0] | {"id": "_"}]}
    with pytest.raises(ValueError, match="reserved"):
        Site.model_validate(reserved)


# ---------------------------------------------------------------- probability


def test_sigma_points_are_a_standard_normal_sample() -> None:
    assert SIGMA_POINTS.shape == (128, 2)
    assert np.allclose(SIGMA_POINTS.mean(axis=0), 0.0, atol=1e-12)
    assert np.allclose(np.cov(SIGMA_POINTS.T, bias=True), np.eye(2), atol=0.08)


@pytest.mark.parametrize("d", [-0.2, -0.1, -0.05, 0.0, 0.05, 0.1, 0.2])
def test_inside_probability_at_a_straight_border_is_the_normal_cdf(d: float) -> None:
    geom = box(0.0, -50.0, 50.0, 50.0)  # the half-plane x > 0, as far as 0.1 m sees
    sigma = 0.1
    p = inside_probability(geom, d, 0.0, np.diag([sigma**2, sigma**2]))
    assert p == pytest.approx(NormalDist().cdf(d / sigma), abs=0.04)


def test_inside_probability_far_inside_far_outside_and_exact_means() -> None:
    geom = box(0, 0, 2, 2)
    cov = np.diag([0.01, 0.01])
    assert inside_probability(geom, 1.0, 1.0, cov) == 1.0
    assert inside_probability(geom, 5.0, 1.0, cov) == 0.0
    assert inside_probability(geom, 1.0, 1.0, np.zeros((2, 2))) == 1.0
    assert inside_probability(geom, 3.0, 1.0, np.zeros((2, 2))) == 0.0
    # a wide Gaussian centred in the square holds less than all of its mass there
    wide = inside_probability(geom, 1.0, 1.0, np.diag([1.0, 1.0]))
    assert 0.3 < wide < 0.6
    # the shape of the covariance counts: in a long thin zone, an ellipse along it stays in
    strip = box(0, 0, 4, 0.5)
    along, across = np.diag([0.5, 1e-4]), np.diag([1e-4, 0.5])
    assert inside_probability(strip, 2.0, 0.25, along) > 0.9
    assert inside_probability(strip, 2.0, 0.25, across) < 0.4


# ---------------------------------------------------------------- tracker


def tracker(**zone: object) -> EventTracker:
    return EventTracker([Zone("z", "area", zone_geometry(SQUARE), **zone)])  # type: ignore[arg-type]


def test_border_flicker_gives_one_entered_and_one_exited() -> None:
    t = tracker()
    poses = [pose(0.0, -1.0), pose(1.0, 1.0)]
    poses += [pose(2.0 + 0.1 * i, 2.0 + (0.02 if i % 2 else -0.02)) for i in range(50)]
    poses += [pose(10.0, 3.0)]
    poses += [pose(11.0 + 0.1 * i, 2.0 + (0.02 if i % 2 else -0.02)) for i in range(50)]
    assert run(t, poses) == [("appeared", None), ("entered", "z"), ("exited", "z")]
    assert t.occupants() == {"z": []}


def test_exit_delay_holds_an_excursion_shorter_than_it() -> None:
    t = tracker(exit_delay_s=1.0)
    poses = [pose(0.0, 1.0), pose(1.0, 3.0), pose(1.5, 3.0), pose(1.9, 1.0)]  # out 0.9 s
    assert run(t, poses) == [("appeared", None), ("entered", "z")]
    assert t.occupants() == {"z": ["e1"]}
    out = run(t, [pose(3.0, 3.0), pose(3.5, 3.0), pose(4.0, 3.0)])
    assert out == [("exited", "z")]  # at 4.0: 1.0 s below p_out
    exited = t.update(pose(5.0, 1.0))
    assert [(e.type, e.zone) for e in exited] == [("entered", "z")]


def test_dwell_once_per_stay() -> None:
    t = tracker(dwell_s=2.0)
    poses = [pose(0.1 * i, 1.0) for i in range(50)]  # 4.9 s inside
    assert run(t, poses) == [("appeared", None), ("entered", "z"), ("dwell", "z")]
    t2 = tracker(dwell_s=2.0)
    events = [e for p in poses for e in t2.update(p)]
    assert events[2].duration_s == pytest.approx(2.0)
    again = [pose(6.0, 5.0)] + [pose(7.0 + 0.5 * i, 1.0) for i in range(6)]
    assert run(t, again) == [("exited", "z"), ("entered", "z"), ("dwell", "z")]


def test_appeared_on_converged_lost_once_and_appeared_again() -> None:
    t = tracker()
    poses = [
        pose(0.0, 5.0, status="initialising"),
        pose(1.0, 5.0),
        pose(2.0, 5.0, status="ambiguous"),
        pose(3.0, 5.0, status="lost"),
        pose(4.0, 5.0, status="lost"),
        pose(5.0, 5.0, status="initialising"),
        pose(6.0, 5.0),
    ]
    assert run(t, poses) == [("appeared", None), ("lost", None), ("appeared", None)]


def test_a_lost_pose_holds_membership() -> None:
    t = tracker()
    assert run(t, [pose(0.0, 1.0), pose(1.0, 9.0, status="lost")]) == [
        ("appeared", None),
        ("entered", "z"),
        ("lost", None),
    ]
    assert t.occupants() == {"z": ["e1"]}


def test_moved_needs_a_displacement_beyond_both_uncertainties_on_confirm_poses() -> None:
    t = EventTracker([], MovedRule(confirm=3))
    rng = np.random.default_rng(5)
    still = [
        pose(0.1 * i, *(rng.normal(0.0, 0.05, 2) + 5.0), std=0.05, kind="object")
        for i in range(200)
    ]
    assert run(t, still) == [("appeared", None)]
    outlier = [pose(30.0, 6.0, 5.0, std=0.05, kind="object"), pose(30.1, 5.0, 5.0, kind="object")]
    assert run(t, outlier) == []
    moved_to = [pose(31.0 + 0.1 * i, 5.5, 5.0, std=0.05, kind="object") for i in range(10)]
    events = [e for p in moved_to for e in t.update(p)]
    assert [e.type for e in events] == ["moved"]
    assert events[0].distance_m == pytest.approx(0.5, abs=0.2)
    assert events[0].t == pytest.approx(31.2)  # the third pose in a row beyond it
    # robots are not static: they never move in this sense
    r = EventTracker([])
    assert run(r, [pose(0.0, 0.0), pose(1.0, 5.0), pose(2.0, 9.0), pose(3.0, 12.0)]) == [
        ("appeared", None)
    ]


def test_only_new_world_poses_count_and_the_result_is_deterministic() -> None:
    poses = [pose(0.0, -1.0), pose(1.0, 1.0), pose(0.5, -1.0), pose(1.0, -1.0)]
    poses.append(pose(2.0, 1.0, frame="robot/r1", entity_id="r1/tags/AA"))
    a, b = tracker(), tracker()
    assert run(a, poses) == run(b, poses) == [("appeared", None), ("entered", "z")]
    assert math.isclose(a.update(pose(3.0, 3.0))[0].probability or 0.0, 0.0)
