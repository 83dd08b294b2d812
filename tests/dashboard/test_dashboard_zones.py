"""Zones and the live event feed on the dashboard, in real headless Chromium, against a real
service fed over Zenoh: a crate driven into the bay turns the bay's colour to occupied, the
feed lists its events, and the empty dock stays drawn as empty."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from support import ObjectFeeder, browser_missing, chromium_page, live_service
from test_dashboard import require_browser

SITE_FILE = Path(__file__).parents[1] / "service" / "data" / "zone-yard.yaml"
INTO_BAY = threading.Event()


def crate_pose(index: int, t: float) -> tuple[float, float, float]:
    """Each crate 1.64 m in front of its antenna (no zone); crate-a moves into the bay
    (x 2.9 m) once :data:`INTO_BAY` is set."""
    x = 2.9 if index == 0 and INTO_BAY.is_set() else 1.64
    return x, 10.0 * index, 0.0


@pytest.fixture
def page(tmp_path: Path) -> Iterator[object]:
    require_browser()
    assert not browser_missing()
    with chromium_page(tmp_path / "chromium-profile") as p:
        yield p


PIXEL_JS = """([x, y]) => {
  const s = window.rfidlocDashboard, c = document.getElementById("map");
  const dpr = window.devicePixelRatio || 1;
  const px = Math.round((s.view.ox + x * s.view.scale) * dpr);
  const py = Math.round((s.view.oy - y * s.view.scale) * dpr);
  return Array.from(c.getContext("2d").getImageData(px, py, 1, 1).data);
}"""


def test_zones_are_drawn_coloured_by_occupancy_and_the_feed_shows_events(
    page, tmp_path: Path
) -> None:
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    with live_service(tmp_path, SITE_FILE) as svc:
        feeder = ObjectFeeder([svc.zenoh_endpoint], svc.site, period_s=0.1, pose_of=crate_pose)
        feeder.start()
        try:
            page.goto(f"{svc.url}/?site=zyard")
            page.wait_for_selector('body[data-connection="open"]', timeout=20_000)
            page.wait_for_selector('#zone-list li[data-zone="bay"]', timeout=20_000)
            assert page.locator("#zone-list li").count() == 2
            assert page.evaluate("() => window.rfidlocDashboard.lastDraw.zones") == 2
            assert (
                page.locator('#zone-list li[data-zone="bay"]').get_attribute("data-occupants")
                == "0"
            )
            INTO_BAY.set()  # the page is live: the events reach it over the WebSocket
            page.wait_for_selector(
                '#event-feed li[data-type="entered"][data-entity="crate-a"][data-zone="bay"]',
                timeout=30_000,
            )
            page.wait_for_selector('#zone-list li[data-zone="bay"][data-occupants="1"]')
            assert (
                page.locator('#zone-list li[data-zone="dock"]').get_attribute("data-occupants")
                == "0"
            )
            page.wait_for_function("() => !window.rfidlocDashboard.dirty")
            # inside each zone near a corner (clear of the crates): the occupied bay is
            # tinted orange, the empty dock grey
            r, g, b, _ = page.evaluate(PIXEL_JS, [5.8, -2.8])
            assert r > b + 20, (r, g, b)
            r, g, b, a = page.evaluate(PIXEL_JS, [5.8, 7.2])
            assert b > r and a > 0, (r, g, b, a)
            feed = page.locator("#event-feed li").all_text_contents()
            assert any("crate-a" in line and "Bay" in line for line in feed), feed
        finally:
            INTO_BAY.clear()
            feeder.stop()
    assert errors == []
