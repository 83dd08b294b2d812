"""HF physics: eq. 5 detection sphere, eq. 2 reader positions, layouts, lattices, disc index."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from rfidloc.core.hf import (
    TagDiscIndex,
    TagField,
    cross_layout_8,
    cross_layout_96,
    detection_matrix,
    horizontal_detection_radius,
    lattice_pitch,
    reader_positions_world,
    tag_lattice,
)


def test_eq5_by_hand_eight_reader_sphere() -> None:
    # z_r = 24 mm, h_c = 24 mm: sphere centre on the floor, R = 30 mm.
    reader = np.array([[1.0, 2.0, 0.024]])
    tags = np.array([[1.029, 2.0, 0.0], [1.031, 2.0, 0.0], [1.0, 1.971, 0.0], [1.02, 2.02, 0.0]])
    hit = detection_matrix(reader, tags, centre_depth_m=0.024, radius_m=0.030)
    # 29 mm in, 31 mm out, 29 mm in, sqrt(800) = 28.3 mm in.
    assert hit.tolist() == [[True, False, True, True]]


def test_eq5_by_hand_small_antenna_includes_height() -> None:
    # 96-reader system: z_r = 20 mm, h_c = 8 mm, so the centre is 12 mm above the tag and
    # the disc radius on the floor is sqrt(15^2 - 12^2) = 9 mm.
    assert math.isclose(horizontal_detection_radius(0.020, 0.008, 0.015), 0.009)
    reader = np.array([[0.0, 0.0, 0.020]])
    tags = np.array([[0.0089, 0.0, 0.0], [0.0091, 0.0, 0.0], [0.0, 0.0, 0.012 + 0.0149]])
    hit = detection_matrix(reader, tags, centre_depth_m=0.008, radius_m=0.015)
    assert hit.tolist() == [[True, False, True]]


def test_eq5_is_vectorised_readers_by_tags() -> None:
    readers = np.array([[0.0, 0.0, 0.024], [0.1, 0.0, 0.024]])
    tags = np.array([[0.0, 0.0, 0.0], [0.1, 0.01, 0.0], [0.5, 0.5, 0.0]])
    hit = detection_matrix(readers, tags, 0.024, 0.030)
    assert hit.shape == (2, 3)
    assert hit.tolist() == [[True, False, False], [False, True, False]]


def test_eq2_by_hand() -> None:
    pose = np.array([1.0, 2.0, math.pi / 2])
    readers = np.array([[0.1, 0.0], [0.0, 0.2], [-0.1, 0.05]])
    world = reader_positions_world(pose, readers)
    np.testing.assert_allclose(world, [[1.0, 2.1], [0.8, 2.0], [0.95, 1.9]], atol=1e-12)
    many = reader_positions_world(np.array([pose, [0.0, 0.0, 0.0]]), readers)
    assert many.shape == (2, 3, 2)
    np.testing.assert_allclose(many[0], world, atol=1e-12)
    np.testing.assert_allclose(many[1], readers, atol=1e-12)


def test_96_reader_layout_is_a_cross_with_the_stated_intervals() -> None:
    lay = cross_layout_96()
    p = lay.positions_xy
    assert lay.n_readers == 96
    assert np.unique(np.round(p, 6), axis=0).shape[0] == 96
    np.testing.assert_allclose(p.mean(axis=0), 0.0, atol=1e-12)
    xs, ys = np.unique(np.round(p[:, 0], 6)), np.unique(np.round(p[:, 1], 6))
    np.testing.assert_allclose(np.diff(xs), 0.0445, atol=1e-9)
    np.testing.assert_allclose(np.diff(ys), 0.0375, atol=1e-9)
    # A cross: the corners of the bounding box are empty.
    assert not np.any((np.abs(p[:, 0]) > 0.1) & (np.abs(p[:, 1]) > 0.1))
    assert math.isclose(lay.horizontal_radius(), 0.009)


def test_8_reader_layout() -> None:
    lay = cross_layout_8()
    p = lay.positions_xy
    assert lay.n_readers == 8
    assert np.all((p[:, 0] == 0) | (p[:, 1] == 0))
    np.testing.assert_allclose(np.sort(np.hypot(p[:, 0], p[:, 1])), [0.1] * 4 + [0.2] * 4)
    assert math.isclose(lay.horizontal_radius(), 0.030)
    assert math.isclose(cross_layout_8(0.015).horizontal_radius(), math.sqrt(0.03**2 - 0.009**2))


@pytest.mark.parametrize("density", [400, 100, 25, 16])
def test_lattice_density_and_pitch(density: int) -> None:
    xy = tag_lattice(density, 2.0, 2.0)
    pitch = lattice_pitch(density)
    assert math.isclose(pitch, 1.0 / math.sqrt(density))
    n_side = round(2.0 / pitch) + 1
    assert xy.shape == (n_side * n_side, 2)
    d, _ = cKDTree(xy).query(xy, k=2)
    np.testing.assert_allclose(d[:, 1], pitch, rtol=1e-9)


def test_lattice_jitter_is_gaussian_with_the_given_std() -> None:
    nominal = tag_lattice(100, 5.0, 5.0)
    jittered = tag_lattice(100, 5.0, 5.0, jitter_std_m=0.005, rng=np.random.default_rng(3))
    dev = jittered - nominal
    assert abs(dev.std() - 0.005) < 0.0005
    assert abs(dev.mean()) < 0.0005
    with pytest.raises(ValueError, match="rng"):
        tag_lattice(100, 1.0, 1.0, jitter_std_m=0.005)


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(0.0, 2.0),
    y=st.floats(0.0, 2.0),
    theta=st.floats(-math.pi, math.pi),
    big=st.booleans(),
)
def test_tag_field_detect_matches_brute_force_eq5(
    x: float, y: float, theta: float, big: bool
) -> None:
    lay = cross_layout_8() if big else cross_layout_96()
    xy = tag_lattice(400, 2.0, 2.0)
    field = TagField(xy)
    got = set(field.detect(np.array([x, y, theta]), lay))
    rxy = reader_positions_world(np.array([x, y, theta]), lay.positions_xy)
    rxyz = np.column_stack([rxy, np.full(lay.n_readers, lay.antenna_height_m)])
    hit = detection_matrix(rxyz, field.tag_xyz, lay.centre_depth_m, lay.radius_m)
    want = {(int(i), int(j)) for i, j in zip(*np.nonzero(hit), strict=True)}
    assert got == want


@pytest.mark.parametrize("jitter", [0.0, 0.01])
@pytest.mark.parametrize("density", [400, 16])
@pytest.mark.parametrize("radius", [0.009, 0.03, 0.3])
def test_disc_index_matches_kd_tree(jitter: float, density: int, radius: float) -> None:
    rng = np.random.default_rng(11)
    tags = tag_lattice(density, 2.0, 2.0, origin_xy=(0.3, -0.2), jitter_std_m=jitter, rng=rng)
    index = TagDiscIndex(tags, radius)
    assert index.uses_lattice == (jitter == 0.0 and radius < lattice_pitch(density))
    pts = rng.uniform(-0.5, 2.5, size=(3000, 2))
    d, _ = cKDTree(tags).query(pts, k=1)
    np.testing.assert_array_equal(index.any_within(pts), d < radius)
