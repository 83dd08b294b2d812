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

    before = sites._lattice_tags.cache_info()
    lattice = {"nx": 1000, "ny": 1000, "spacing_m": 0.1, "epc_prefix": "f1"}
    FloorMap.model_validate(
        {"id": "f", "lattice": lattice, "tags": [{"epc": "F1FFFFF", "x": 0, "y": 0}]}
    )
    after = sites._lattice_tags.cache_info()
    assert (after.hits, after.misses) == (before.hits, before.misses)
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
