"""A site's floor plan: a Nav2 map beside the site file, served by a real service and drawn
under the map by headless Chromium where the map says (occupied black, free white, unknown
grey), a zone drawn over it; refused, with one line naming the field, where it cannot be read."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import yaml
from PIL import Image
from support import YARD, chromium_page, live_service
from test_dashboard import require_browser

from rfidloc.floorplan import FREE, OCCUPIED, UNKNOWN, load_floor_plan
from rfidloc.sites import FloorPlan

RES, ORIGIN = 0.05, (-2.0, -2.0, 0.0)  # 200 x 100 px: x -2..8 m, y -2..3 m


def write_map(folder: Path) -> Path:
    """A Nav2 map: free, a block occupied at x 3..4 m, y 1..2 m, an unknown band y 2.5..3."""
    grey = np.full((100, 200), 254, dtype=np.uint8)  # white: free
    grey[20:40, 100:120] = 0  # rows from the top: y 2.0 .. 1.0
    grey[0:10, :] = 128  # p = 0.5: unknown
    Image.fromarray(grey, mode="L").save(folder / "warehouse.pgm")
    doc = {"image": "warehouse.pgm", "resolution": RES, "origin": list(ORIGIN), "negate": 0,
           "occupied_thresh": 0.65, "free_thresh": 0.196}  # fmt: skip
    (folder / "map.yaml").write_text(yaml.safe_dump(doc))
    return folder / "map.yaml"


def test_a_nav2_map_reads_as_rviz_shows_it(tmp_path: Path) -> None:
    write_map(tmp_path)
    plan = load_floor_plan(FloorPlan(nav2_map="map.yaml"), tmp_path)
    assert (plan.width_px, plan.height_px, plan.resolution_m, plan.origin) == (
        200,
        100,
        RES,
        ORIGIN,
    )
    from io import BytesIO

    grey = np.asarray(Image.open(BytesIO(plan.png)))
    assert grey[30, 110] == OCCUPIED and grey[60, 10] == FREE and grey[5, 5] == UNKNOWN
    negated = yaml.safe_load((tmp_path / "map.yaml").read_text()) | {"negate": 1}
    (tmp_path / "neg.yaml").write_text(yaml.safe_dump(negated))
    inverse = np.asarray(
        Image.open(BytesIO(load_floor_plan(FloorPlan(nav2_map="neg.yaml"), tmp_path).png))
    )
    assert inverse[30, 110] == FREE and inverse[60, 10] == OCCUPIED


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"nav2_map": "../map.yaml"}, "floor_plan.nav2_map: '../map.yaml' is outside"),
        ({"image": "missing.png", "resolution_m": 0.1}, "floor_plan.image: no file 'missing.png'"),
        ({"image": "map.yaml", "resolution_m": 0.1}, "floor_plan.image: map.yaml: not an image"),
    ],
)
def test_unreadable_plans_name_the_field(
    tmp_path: Path, spec: dict[str, Any], message: str
) -> None:
    write_map(tmp_path)
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        load_floor_plan(FloorPlan.model_validate(spec), tmp_path)


def test_the_plan_model_wants_one_source_and_a_resolution() -> None:
    for bad in ({}, {"image": "a.png"}, {"image": "a.png", "nav2_map": "m.yaml", "resolution_m": 1},
                {"nav2_map": "m.yaml", "resolution_m": 0.1}):  # fmt: skip
        with pytest.raises(ValueError):
            FloorPlan.model_validate(bad)


def _site_with_plan(folder: Path) -> Path:
    write_map(folder)
    doc = yaml.safe_load(YARD.read_text())
    doc["floor_plan"] = {"nav2_map": "map.yaml", "opacity": 1.0}
    # a zone over the plan's occupied block and the free floor beside it (x 3..5.5 m)
    ring = [[3.0, 0.5], [5.5, 0.5], [5.5, 2.4], [3.0, 2.4], [3.0, 0.5]]
    doc["zones"] = [{"id": "bay", "geometry": {"type": "Polygon", "coordinates": [ring]}}]
    path = folder / "yard.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


PIXEL_JS = """([x, y]) => {
  const s = window.rfidlocDashboard, dpr = window.devicePixelRatio || 1;
  const c = document.getElementById('map');
  const px = Math.round((s.view.ox + x * s.view.scale) * dpr);
  const py = Math.round((s.view.oy - y * s.view.scale) * dpr);
  return Array.from(c.getContext('2d').getImageData(px, py, 1, 1).data);
}"""


def test_the_dashboard_draws_the_floor_plan_where_the_map_says(tmp_path: Path) -> None:
    require_browser()
    with live_service(tmp_path, _site_with_plan(tmp_path)) as svc:
        info = httpx.get(f"{svc.url}/api/v1/sites/yard/floor-plan", timeout=5).json()
        assert info == {"url": "floor-plan.png", "width_px": 200, "height_px": 100,
                        "resolution_m": RES, "origin": list(ORIGIN), "opacity": 1.0}  # fmt: skip
        png = httpx.get(f"{svc.url}/api/v1/sites/yard/floor-plan.png", timeout=5)
        assert png.headers["content-type"] == "image/png" and png.content[:4] == b"\x89PNG"
        doc = httpx.get(f"{svc.url}/api/v1/sites/yard", timeout=5).json()
        refused = httpx.put(f"{svc.url}/api/v1/sites/yard", json=doc, timeout=10)
        assert refused.status_code == 422 and "floor_plan" in refused.text
        with chromium_page(tmp_path / "profile") as page:
            page.goto(f"{svc.url}/?site=yard")
            page.wait_for_function("() => window.rfidlocDashboard.lastDraw.floorPlan === true",
                                   timeout=30_000)  # fmt: skip
            page.wait_for_timeout(500)
            occupied = page.evaluate(PIXEL_JS, [3.5, 1.5])
            free = page.evaluate(PIXEL_JS, [-1.5, 2.2])
            unknown = page.evaluate(PIXEL_JS, [6.5, 2.75])
            page.wait_for_function("() => window.rfidlocDashboard.lastDraw.zones === 1")
            zoned_free = page.evaluate(PIXEL_JS, [4.7, 0.8])
            page.screenshot(path=str(tmp_path / "floor-plan.png"))
    assert max(occupied[:3]) < 60, occupied
    assert min(free[:3]) > 225, free
    assert all(180 < v < 225 for v in unknown[:3]), unknown
    # the empty zone's tint (rgba(100,116,139,0.07)) over the plan's free white, and the
    # plan's occupied black still showing through it at (3.5, 1.5)
    tint = [0.93 * 254 + 0.07 * c for c in (100, 116, 139)]
    assert all(abs(v - w) <= 3 for v, w in zip(zoned_free[:3], tint, strict=True)), zoned_free
