"""Site documents: YAML loading, cross-field validation, lattices, routing, estimator configs."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import ValidationError

from rfidloc.estimation import Route, resolve_site, routes
from rfidloc.sites import Lattice, Site, dump_site, load_site

LAB = Path(__file__).parent / "data" / "lab.yaml"


@pytest.fixture
def lab_doc() -> dict[str, Any]:
    return yaml.safe_load(LAB.read_text())


def _error(doc: dict[str, Any]) -> str:
    with pytest.raises(ValidationError) as info:
        Site.model_validate(doc)
    return str(info.value)


def test_lab_site_loads_and_round_trips_through_yaml(tmp_path: Path) -> None:
    site = load_site(LAB)
    assert [r.id for r in site.robots] == ["r1"]
    path = tmp_path / "again.yaml"
    path.write_text(dump_site(site))
    assert load_site(path) == site


def test_routing_follows_the_issue_rules() -> None:
    site = load_site(LAB)
    assert routes(site, "hf0", 1) == [Route("hf_mcl", "r1")]
    assert routes(site, "uhf0", 2) == [Route("uhf_tag_pf", "r1")]
    assert routes(site, "fix0", 1) == [Route("map_match", "box")]
    assert routes(site, "fix0", 9) == [] and routes(site, "nobody", 1) == []


def test_object_on_unknown_reader_is_named(lab_doc: dict[str, Any]) -> None:
    lab_doc["objects"][0]["observed_by"] = {"reader": "ghost", "antenna": 1}
    assert "objects[0].observed_by.reader" in _error(lab_doc)


def test_object_on_unknown_antenna_is_named(lab_doc: dict[str, Any]) -> None:
    lab_doc["objects"][0]["observed_by"]["antenna"] = 7
    assert "objects[0].observed_by.antenna" in _error(lab_doc)


def test_two_objects_claiming_one_epc(lab_doc: dict[str, Any]) -> None:
    other = copy.deepcopy(lab_doc["objects"][0])
    other["id"] = "crate"
    other["tags"][0]["epc"] = lab_doc["objects"][0]["tags"][2]["epc"]
    other["tags"][1]["epc"] = "C0C0002"
    other["tags"][2]["epc"] = "C0C0003"
    lab_doc["objects"].append(other)
    message = _error(lab_doc)
    assert "objects[1].tags" in message and "'box'" in message


def test_robot_without_readers(lab_doc: dict[str, Any]) -> None:
    lab_doc["robots"].append({"id": "r2", "estimators": [{"kind": "uhf_tag_pf"}]})
    assert "robots[1]: robot 'r2' has no readers" in _error(lab_doc)


def test_reader_on_unknown_robot(lab_doc: dict[str, Any]) -> None:
    lab_doc["readers"][0]["robot"] = "r9"
    assert "readers[0].robot" in _error(lab_doc)


def test_lattice_of_zero_spacing_is_refused() -> None:
    with pytest.raises(ValidationError) as info:
        Lattice(nx=2, ny=2, spacing_m=0.0)
    assert "spacing_m" in str(info.value)


def test_lattice_from_density_and_unique_epcs() -> None:
    lat = Lattice(nx=4, ny=3, density_per_m2=16.0, origin_x=1.0)
    tags = lat.tags()
    assert len(tags) == 12 and len({t.epc for t in tags}) == 12
    assert tags[1].x - tags[0].x == pytest.approx(0.25)
    assert tags[4].y - tags[0].y == pytest.approx(0.25)


def test_duplicate_ids_and_ports(lab_doc: dict[str, Any]) -> None:
    dup = copy.deepcopy(lab_doc)
    dup["readers"].append(copy.deepcopy(dup["readers"][0]))
    assert "readers[3].id" in _error(dup)
    lab_doc["readers"][0]["antennas"][1]["port"] = 1
    assert "port 1 listed twice" in _error(lab_doc)


def test_unknown_fields_are_refused(lab_doc: dict[str, Any]) -> None:
    lab_doc["robots"][0]["wheels"] = 4
    assert "wheels" in _error(lab_doc)


def test_estimator_params_are_validated_by_the_estimators_own_config(
    lab_doc: dict[str, Any],
) -> None:
    lab_doc["robots"][0]["estimators"][1]["params"]["p_miss"] = 7.0
    with pytest.raises(ValueError, match=r"robots\[0\]\.estimators\[1\]\.params\.p_miss"):
        resolve_site(Site.model_validate(lab_doc))


def test_unknown_variant_is_named(lab_doc: dict[str, Any]) -> None:
    lab_doc["robots"][0]["estimators"][0]["variant"] = "magic"
    with pytest.raises(ValueError, match=r"robots\[0\]\.estimators\[0\]\.variant.*magic"):
        resolve_site(Site.model_validate(lab_doc))


def test_site_variants_overlay_params(lab_doc: dict[str, Any]) -> None:
    lab_doc["variants"] = [
        {"name": "wide", "kind": "uhf_tag_pf", "params": {"init_size_m": 30.0, "p_miss": 0.5}}
    ]
    lab_doc["robots"][0]["estimators"][1]["variant"] = "wide"
    lab_doc["robots"][0]["estimators"][1]["params"]["p_miss"] = 0.55
    specs = {s.kind: s for s in resolve_site(Site.model_validate(lab_doc))}
    config = specs["uhf_tag_pf"].config
    assert config.init_size_m == 30.0  # type: ignore[attr-defined]
    assert config.p_miss == 0.55  # type: ignore[attr-defined]  # entity params win


def test_site_derives_estimator_geometry() -> None:
    specs = {s.kind: s for s in resolve_site(load_site(LAB))}
    hf = specs["hf_mcl"].config
    assert hf.reader_positions_m == ((0.1, 0.1), (-0.1, -0.1))  # type: ignore[attr-defined]
    uhf = specs["uhf_tag_pf"].config
    assert [a.azimuth_rad for a in uhf.antennas] == [0.0, 3.14159]  # type: ignore[attr-defined]
    mm = specs["map_match"].config
    assert mm.tag_epcs == ("B0B0001", "B0B0002", "B0B0003")  # type: ignore[attr-defined]
    assert mm.tags_xy[1] == (0.8, 0.0)  # type: ignore[attr-defined]


def test_built_in_variants_keep_the_sites_own_settings(lab_doc: dict[str, Any]) -> None:
    lab_doc["robots"][0]["estimators"][0]["variant"] = "recovery"
    lab_doc["robots"][0]["estimators"][1]["variant"] = "kld"
    lab_doc["objects"][0]["estimator"]["variant"] = "refine+temporal"
    specs = {s.kind: s for s in resolve_site(Site.model_validate(lab_doc))}
    hf = specs["hf_mcl"].config.filter  # type: ignore[attr-defined]
    assert hf.recovery_alpha_fast > 0 and hf.max_particles == 200  # site's count kept
    uhf = specs["uhf_tag_pf"].config
    assert uhf.resample_min_ess_fraction == 0.5  # type: ignore[attr-defined]  # kld's own
    assert not uhf.particles.adaptive  # type: ignore[attr-defined]  # the entity's 200 win
    mm = specs["map_match"].config
    assert mm.refine and mm.temporal and mm.point == "cell"  # type: ignore[attr-defined]
    assert {s.variant for s in specs.values()} == {"recovery", "kld", "refine+temporal"}


def test_a_floor_lattice_too_large_to_hold_is_refused_naming_nx_ny() -> None:
    """An estimator holds every lattice tag: nx x ny is bounded."""
    from pydantic import ValidationError

    from rfidloc.sites import MAX_LATTICE_TAGS, FloorMap

    ok = FloorMap.model_validate({"id": "f", "lattice": {"nx": 10, "ny": 10, "spacing_m": 0.1}})
    assert len(ok.all_tags()) == 100
    with pytest.raises(ValidationError, match=r"nx, ny: a lattice of at most 1,000,000 tags"):
        FloorMap.model_validate(
            {"id": "f", "lattice": {"nx": 10**9, "ny": 10**9, "spacing_m": 0.1}}
        )
    side = int(MAX_LATTICE_TAGS**0.5)
    with pytest.raises(ValidationError, match="nx, ny"):
        FloorMap.model_validate(
            {"id": "f", "lattice": {"nx": side + 1, "ny": side, "spacing_m": 0.1}}
        )


def test_floor_map_validation_checks_epcs_without_generating_the_lattice() -> None:
    """Generating a 1,000,000-tag lattice in the request's event loop stalled the service;
    explicit tags are checked against the lattice's EPC pattern instead."""
    from rfidloc import sites
    from rfidloc.sites import FloorMap

    before = len(sites._LATTICE_TAGS)
    lattice = {"nx": 1000, "ny": 1000, "spacing_m": 0.1, "epc_prefix": "f1"}
    fm = FloorMap.model_validate(
        {"id": "f", "lattice": lattice, "tags": [{"epc": "F1FFFFF", "x": 0, "y": 0}]}
    )
    assert len(sites._LATTICE_TAGS) == before, "validating generated the lattice"
    del fm
    with pytest.raises(ValidationError, match="tags: EPC F1F423F is also one of the lattice's"):
        FloorMap.model_validate(
            {"id": "f", "lattice": lattice, "tags": [{"epc": "f1f423f", "x": 0, "y": 0}]}
        )
    small = FloorMap.model_validate(
        {
            "id": "f",
            "lattice": {"nx": 2, "ny": 2, "spacing_m": 1.0},
            "tags": [{"epc": "F1000004", "x": 9, "y": 9}],
        }
    )
    generated = {t.epc for t in small.lattice.tags()}  # type: ignore[union-attr]
    assert generated == {"F1000000", "F1000001", "F1000002", "F1000003"}
    assert all(small.lattice.contains_epc(e) for e in generated)  # type: ignore[union-attr]
    assert not small.lattice.contains_epc("F1000004")  # type: ignore[union-attr]
    assert not small.lattice.contains_epc("F10000")  # type: ignore[union-attr]


LATTICE_ORDERS = {
    # order: the tag numbers of a 3 x 2 lattice, laid out row by row (j = 0 first, x fastest)
    "x_fastest": [0, 1, 2, 3, 4, 5],
    "y_fastest": [0, 2, 4, 1, 3, 5],
    "serpentine_x": [0, 1, 2, 5, 4, 3],
    "serpentine_y": [0, 3, 4, 1, 2, 5],
}


@pytest.mark.parametrize("order", sorted(LATTICE_ORDERS))
def test_a_lattice_numbers_its_epcs_in_the_order_the_site_gives(
    order: str, lab_doc: dict[str, Any]
) -> None:
    lattice = {"nx": 3, "ny": 2, "spacing_m": 0.5, "epc_prefix": "F2", "order": order}
    lab_doc["floor_maps"] = [{"id": "floor", "lattice": lattice}]
    site = Site.model_validate(lab_doc)
    fmap = site.floor_map("floor")
    assert fmap is not None and fmap.lattice is not None
    tags = fmap.all_tags()
    assert [(t.x, t.y) for t in tags] == [(i * 0.5, j * 0.5) for j in range(2) for i in range(3)]
    assert [t.epc for t in tags] == [f"F2{n:04X}" for n in LATTICE_ORDERS[order]]
    assert all(fmap.lattice.contains_epc(t.epc) for t in tags)
    assert not fmap.lattice.contains_epc("F20006") and not fmap.lattice.contains_epc("F2006")
    # an explicit tag that takes a lattice EPC is refused in every order, by name
    corner = tags[3].epc  # (0, 0.5): a different number in each order
    lab_doc["floor_maps"][0]["tags"] = [{"epc": corner, "x": 9.0, "y": 9.0}]
    assert f"tags: EPC {corner} is also one of the lattice's" in _error(lab_doc)


@pytest.mark.parametrize("order", sorted(LATTICE_ORDERS))
def test_an_epc_pattern_over_column_row_and_number(order: str) -> None:
    by_cell = Lattice(nx=3, ny=2, spacing_m=1.0, epc_pattern="E2{j:02d}{i:02d}", first_index=1)
    assert [t.epc for t in by_cell.tags()] == [f"E20{j}0{i}" for j in (1, 2) for i in (1, 2, 3)]
    assert by_cell.contains_epc("E20203") and not by_cell.contains_epc("E20204")
    assert not by_cell.contains_epc("E20003") and not by_cell.contains_epc("E2020A")
    both = Lattice(nx=3, ny=2, spacing_m=1.0, epc_pattern="E2{j:01X}{i:01X}{n:02X}", order=order)
    epcs = [t.epc for t in both.tags()]
    assert epcs == [
        f"E2{j}{i}{n:02X}"
        for (j, i), n in zip(
            [(j, i) for j in range(2) for i in range(3)], LATTICE_ORDERS[order], strict=True
        )
    ]
    assert all(both.contains_epc(e) for e in epcs)
    wrong_number = f"E210{LATTICE_ORDERS[order][3] + 1:02X}"  # cell (0, 1), the next number
    assert not both.contains_epc(wrong_number)


def test_a_pattern_lattice_is_checked_without_generating_it() -> None:
    from rfidloc import sites
    from rfidloc.sites import FloorMap

    before = len(sites._LATTICE_TAGS)
    lattice = {"nx": 1000, "ny": 1000, "spacing_m": 0.1, "epc_pattern": "F1{i:03d}{j:03d}"}
    fm = FloorMap.model_validate(
        {"id": "f", "lattice": lattice, "tags": [{"epc": "F1999A00", "x": 0, "y": 0}]}
    )
    assert len(sites._LATTICE_TAGS) == before, "validating generated the lattice"
    del fm
    with pytest.raises(ValidationError, match="tags: EPC F1999000 is also one of the lattice's"):
        FloorMap.model_validate(
            {"id": "f", "lattice": lattice, "tags": [{"epc": "F1999000", "x": 0, "y": 0}]}
        )


@pytest.mark.parametrize(
    ("pattern", "message"),
    [
        ("F1{i}{j:02d}", r"epc_pattern: \{i\} needs a zero-padded width"),
        ("F1{k:02d}{j:02d}", r"epc_pattern: unknown field \{k\}"),
        ("G1{n:04X}", "epc_pattern: 'G1' is not hex digits"),
        ("F1{i:02d}", r"two tags would share an EPC: use \{n\}, or both \{i\} and \{j\}"),
        ("F1{i:01d}{j:02d}", r"\{i\} reaches 11, wider than 1 digits"),
        ("{n:03X}", "EPCs of 3 hex digits"),
        ("F1{n:04X", "epc_pattern: unmatched"),
    ],
)
def test_a_bad_epc_pattern_is_refused_naming_what_is_wrong(pattern: str, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        Lattice(nx=12, ny=3, spacing_m=1.0, epc_pattern=pattern)


def test_a_lattice_takes_a_prefix_or_a_pattern_not_both_and_round_trips(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="give either epc_prefix or epc_pattern"):
        Lattice(nx=2, ny=2, spacing_m=1.0, epc_prefix="F1", epc_pattern="F1{n:04X}")
    doc = yaml.safe_load(LAB.read_text())
    doc["floor_maps"][0]["lattice"] = {
        "nx": 4,
        "ny": 3,
        "spacing_m": 0.1,
        "epc_pattern": "F1{n:04X}",
        "order": "serpentine_y",
    }
    site = Site.model_validate(doc)
    path = tmp_path / "again.yaml"
    path.write_text(dump_site(site))
    again = load_site(path)
    assert again == site
    assert [t.epc for t in again.floor_maps[0].all_tags()] == [
        t.epc for t in site.floor_maps[0].all_tags()
    ]


def _hf_antennas_at(lab_doc: dict[str, Any], height_m: float, **radius: float) -> None:
    """The lab robot's HF antennas at ``height_m``, their sphere radius given as ``radius``
    (one field name and value), the MCL's own geometry params removed."""
    for antenna in lab_doc["readers"][1]["antennas"]:
        antenna["pose"]["z"] = height_m
        antenna.update(radius)
    params = lab_doc["robots"][0]["estimators"][0]["params"]
    for name in ("reader_height_m", "detection_radius_m"):
        params.pop(name, None)


def test_the_former_name_of_the_sphere_radius_is_read_with_a_note_naming_the_field(
    lab_doc: dict[str, Any], tmp_path: Path
) -> None:
    _hf_antennas_at(lab_doc, 0.03, detection_radius_m=0.035)
    site = Site.model_validate(lab_doc)
    antenna = site.readers[1].antennas[1]
    assert antenna.detection_sphere_radius_m == 0.035
    notes = site.deprecations()
    assert len(notes) == 2 and notes[1].startswith(
        "readers[1].antennas[1].detection_radius_m: deprecated name, read as "
        "detection_sphere_radius_m"
    )
    path = tmp_path / "again.yaml"
    path.write_text(dump_site(site))
    assert load_site(path) == site  # the dump keeps both names, equal: it loads again
    new = copy.deepcopy(lab_doc)
    _hf_antennas_at(new, 0.03, detection_sphere_radius_m=0.035)
    for antenna_doc in new["readers"][1]["antennas"]:
        del antenna_doc["detection_radius_m"]
    assert Site.model_validate(new).deprecations() == []
    assert [s.config for s in resolve_site(Site.model_validate(new))] == [
        s.config for s in resolve_site(site)
    ]
    lab_doc["readers"][1]["antennas"][0]["detection_sphere_radius_m"] = 0.02
    message = _error(lab_doc)
    assert "readers.1.antennas.0" in message
    assert "detection_radius_m: the former name of detection_sphere_radius_m" in message


@pytest.mark.parametrize("height_m", [0.024, 0.05])
def test_validation_reports_the_floor_disc_the_sphere_cuts_at_the_antenna_height(
    lab_doc: dict[str, Any], height_m: float
) -> None:
    """The sphere radius is not the disc's: a higher antenna shrinks the disc, and the
    service says by how much."""
    from rfidloc.core.estimators.hf_mcl import HfMclConfig
    from rfidloc.service.api.sites import floor_discs

    radius = 0.035
    _hf_antennas_at(lab_doc, height_m, detection_sphere_radius_m=radius)
    depth = lab_doc["robots"][0]["estimators"][0]["params"]["detection_centre_depth_m"]
    (disc,) = floor_discs(resolve_site(Site.model_validate(lab_doc)))
    assert disc.robot_id == "r1" and disc.sphere_radius_m == radius
    assert disc.antenna_height_m == height_m and disc.centre_depth_m == depth
    assert disc.radius_m == pytest.approx((radius**2 - (height_m - depth) ** 2) ** 0.5)
    assert disc.radius_m < radius or height_m == depth
    assert f"HF floor disc radius {disc.radius_m * 1000:.1f} mm" in disc.text()
    assert HfMclConfig.model_fields["detection_radius_m"].default != radius  # not a default


def test_calibrated_rf_fields_round_trip_and_feed_the_object_matcher(
    lab_doc: dict[str, Any], tmp_path: Path
) -> None:
    """rssi_model, gain offsets, tag offsets and phase offsets survive YAML; the object
    matcher without its own path_loss takes its reader's model and antenna gain offset."""
    fix = lab_doc["readers"][2]
    fix["rssi_model"] = {
        "p_r_d0_dbm": -47.5,
        "q": 1.8,
        "sigma_db": 2.5,
        "angle_loss": {"kind": "tabulated", "angles_deg": [0, 30, 60], "loss_db_values": [0, 1, 5]},
        "channel_offsets_db": {920.625: 0.4, 921.125: -0.4},
    }
    fix["antennas"][0]["gain_offset_db"] = -1.5
    fix["phase_offsets_rad"] = {"1": {920.625: 1.0, 921.125: 2.0}}
    lab_doc["tag_offsets_db"] = {"b0b0001": 0.9}
    del lab_doc["objects"][0]["path_loss"]
    site = Site.model_validate(lab_doc)
    assert site.tag_offsets_db == {"B0B0001": 0.9}  # EPC keys normalised like every EPC
    path = tmp_path / "cal.yaml"
    path.write_text(dump_site(site))
    again = load_site(path)
    assert again == site
    assert again.readers[2].rssi_model is not None
    assert again.readers[2].rssi_model.channel_offsets_db == {920.625: 0.4, 921.125: -0.4}
    mm = {s.kind: s for s in resolve_site(again)}["map_match"].config
    assert mm.path_loss.p_r_d0_dbm == pytest.approx(-47.5 - 1.5)  # type: ignore[attr-defined]
    assert mm.path_loss.q == pytest.approx(1.8)  # type: ignore[attr-defined]
    assert mm.path_loss.angle_loss.kind == "tabulated"  # type: ignore[attr-defined]
    assert mm.sigma_db == pytest.approx(2.5)  # type: ignore[attr-defined]
    # the object's own path_loss still wins
    lab_doc["objects"][0]["path_loss"] = {"p_r_d0_dbm": -40.0, "q": 2.0}
    mm = {s.kind: s for s in resolve_site(Site.model_validate(lab_doc))}["map_match"].config
    assert mm.path_loss.p_r_d0_dbm == pytest.approx(-40.0)  # type: ignore[attr-defined]


def test_calibrated_rf_field_errors_are_named(lab_doc: dict[str, Any]) -> None:
    lab_doc["readers"][2]["phase_offsets_rad"] = {"3": {920.0: 0.1}}
    assert "phase_offsets_rad" in _error(lab_doc) and "'3'" in _error(lab_doc)
    del lab_doc["readers"][2]["phase_offsets_rad"]
    lab_doc["tag_offsets_db"] = {"not-hex": 1.0}
    assert "tag_offsets_db" in _error(lab_doc)
    lab_doc["tag_offsets_db"] = {"B0B0001": float("inf")}
    assert "tag_offsets_db" in _error(lab_doc)
    del lab_doc["tag_offsets_db"]
    lab_doc["readers"][2]["antennas"][0]["gain_offset_db"] = float("nan")
    assert "gain_offset_db" in _error(lab_doc)
