"""A site is budgeted as a whole before anything is built; lattices are freed with it."""

from __future__ import annotations

import gc
from pathlib import Path

import httpx
import pytest
import yaml
from service_support import LAB, WRITE, Server

from rfidloc import sites
from rfidloc.estimation import resolve_site
from rfidloc.site_budget import TAG_BYTES, check_budget, site_costs
from rfidloc.sites import Site, load_site


def _lab_doc(**changes: object) -> dict[str, object]:
    doc = yaml.safe_load(LAB.read_text())
    doc.update(changes)
    return doc


def _big_lattices(n_maps: int, side: int) -> dict[str, object]:
    """The lab with ``n_maps`` extra floor maps of ``side`` x ``side`` lattices."""
    doc = _lab_doc()
    extra = [
        {"id": f"big{k}", "lattice": {"nx": side, "ny": side, "spacing_m": 0.1,
                                      "epc_prefix": f"C{k}"}}
        for k in range(n_maps)
    ]  # fmt: skip
    doc["floor_maps"] = [*doc["floor_maps"], *extra]  # type: ignore[list-item]
    return doc


def test_ten_million_tag_lattices_are_counted_not_generated() -> None:
    """The issue's document: 10 lattices of 1M tags. Budgeting it generates no tag."""
    site = Site.model_validate(_big_lattices(10, 1000))
    before = len(sites._LATTICE_TAGS)
    resolved = resolve_site(site)
    with pytest.raises(ValueError, match=r"^floor_maps\[\d+\]: the site is estimated at"):
        check_budget(site, resolved, 2 * 1024**3)
    assert len(sites._LATTICE_TAGS) == before, "no lattice was generated to budget it"
    total = sum(c.n_bytes for c in site_costs(site, resolved))
    assert total >= 10 * 1_000_000 * TAG_BYTES


def test_particles_are_budgeted_per_estimator() -> None:
    doc = _lab_doc()
    doc["robots"][0]["estimators"][0]["params"]["filter"] = {  # type: ignore[index]
        "min_particles": 200, "max_particles": 1_000_000}  # fmt: skip
    site = Site.model_validate(doc)
    with pytest.raises(ValueError, match=r"^robots\[0\]\.estimators\[0\]\.params: .*1,000,000"):
        check_budget(site, resolve_site(site), 50 * 1024**2)
    assert check_budget(site, resolve_site(site), 0) > 0  # 0: no limit


def test_a_lattice_s_tags_go_with_its_site() -> None:
    site = load_site(LAB)
    gc.collect()  # memos of other tests' sites that are garbage but not yet collected go now
    before = len(sites._LATTICE_TAGS)
    (fm,) = [f for f in site.floor_maps if f.lattice]
    assert fm.all_tags() == fm.all_tags()
    assert len(sites._LATTICE_TAGS) == before + 1
    assert site == load_site(LAB), "the memo is not part of the document"
    del site, fm
    gc.collect()
    assert len(sites._LATTICE_TAGS) == before


def test_an_over_budget_put_is_a_422_naming_the_field(tmp_path: Path) -> None:
    """Real service, a 16 MiB budget: a site of four 250,000-tag lattices is refused with
    the field and the estimate, and nothing is stored; the lab alone is accepted."""
    srv = Server(
        db=tmp_path / "db.sqlite3",
        log=tmp_path / "server.log",
        sites=[],
        env={"RFIDLOC_SITE_MAX_BYTES": str(16 * 1024**2), "RFIDLOC_MAX_BODY_BYTES": "100000"},
    )
    srv.start()
    try:
        with httpx.Client(base_url=srv.url, headers=WRITE, timeout=30) as http:
            r = http.put("/api/v1/sites/lab", json=_big_lattices(4, 500))
            assert r.status_code == 422, r.text
            detail = r.json()["detail"]
            assert detail.startswith("floor_maps[") and "MiB" in detail
            assert "RFIDLOC_SITE_MAX_BYTES" in detail and "250,000 tags" in detail
            assert http.get("/api/v1/sites/lab").status_code == 404
            assert http.put("/api/v1/sites/lab", json=_lab_doc()).status_code in (200, 201)
    finally:
        srv.stop()


def test_a_start_up_site_file_over_budget_stops_serve_with_one_line(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    env = os.environ | {"RFIDLOC_SITE_MAX_BYTES": "1000"}
    out = subprocess.run(
        [sys.executable, "-m", "rfidloc.cli", "serve", "--site", str(LAB), "--port", "0",
         "--db", str(tmp_path / "db.sqlite3")],
        capture_output=True, text=True, timeout=60, env=env,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert "floor_maps[0]: the site is estimated at" in out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "db.sqlite3").exists()
