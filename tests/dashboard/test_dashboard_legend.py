"""The dashboard as a person sees it during ``rfidloc demo``: a legend of what is drawn, status
colours from the service's vocabulary, labels that do not overlap, and the scenario's truth as
ghosts (the service forwarding truth with ``RFIDLOC_WS_TRUTH``), checked on screenshots of
headless Chromium."""

from __future__ import annotations

import io
from pathlib import Path

import httpx
from support import chromium_page
from test_dashboard import require_browser

GHOST_RGB = (0xD9, 0x46, 0xEF)  # app.js GHOST: the truth, drawn in no other colour


def ghost_pixels(png: bytes) -> int:
    """Pixels of the ghost colour (within a tolerance tight enough that the edges of the
    ambiguous status colour, the nearest of the others, blended with white, stay out)."""
    import numpy as np
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
    return int((np.abs(rgb - np.array(GHOST_RGB)).sum(axis=2) < 50).sum())


def test_legend_status_colours_labels_and_truth_ghosts(demo_service: str, tmp_path: Path) -> None:
    demo = demo_service
    require_browser()
    vocabulary = httpx.get(f"{demo}/dashboard/vocabulary.json").json()
    assert vocabulary["truth"] is True and "converged" in vocabulary["statuses"]
    errors: list[str] = []
    with chromium_page(tmp_path / "profile") as page:
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(f"{demo}/?site=warehouse")
        page.wait_for_selector('body[data-connection="open"]', timeout=30_000)
        page.wait_for_function("() => window.rfidlocDashboard.lastDraw.ghosts >= 3", timeout=60_000)
        # a converged row (the robots converge within seconds; the demo's objects, matched
        # from one antenna, mostly stay initialising: their status is honest about it)
        page.wait_for_selector('tr[data-status="converged"]', timeout=60_000)
        page.wait_for_timeout(1000)

        # the legend names every status of the service's vocabulary and every mark drawn
        legend = page.locator("#legend")
        for status in vocabulary["statuses"]:
            assert legend.locator(f'li[data-legend="status-{status}"]').count() == 1, status
        for key in ("robot", "object", "ellipse", "trail", "fixed-antenna", "floor-tag", "ghost"):
            assert legend.locator(f'li[data-legend="{key}"]').is_visible(), key
        assert "ground truth" in legend.locator('li[data-legend="ghost"]').text_content()

        # the ghosts are on the map: their colour is there, and gone with the truth switched off
        with_truth = page.locator("#map").screenshot(path=str(tmp_path / "with-truth.png"))
        page.locator("#show-truth").uncheck()
        page.wait_for_function("() => window.rfidlocDashboard.lastDraw.ghosts === 0")
        page.wait_for_timeout(300)
        without = page.locator("#map").screenshot(path=str(tmp_path / "without-truth.png"))
        assert ghost_pixels(with_truth) > 100, "no truth ghost drawn"
        assert ghost_pixels(without) == 0
        page.locator("#show-truth").check()
        page.screenshot(path=str(tmp_path / "dashboard-demo.png"))

        # labels are placed without overlapping one another
        boxes = page.evaluate("() => window.rfidlocDashboard.lastDraw.labelBoxes")
        assert len(boxes) >= 5
        for i, a in enumerate(boxes):
            for b in boxes[i + 1 :]:
                overlap = a["x0"] < b["x1"] and b["x0"] < a["x1"]
                assert not (overlap and a["y0"] < b["y1"] and b["y0"] < a["y1"]), (a, b)

        # a status's colour in the table is the legend's
        colours = page.evaluate(
            "() => [...document.querySelectorAll('#entity-rows td.status')]"
            ".map((td) => [td.textContent, getComputedStyle(td).color])"
        )
        by_status: dict[str, set[str]] = {}
        for status, colour in colours:
            by_status.setdefault(status, set()).add(colour)
        assert by_status and all(len(c) == 1 for c in by_status.values())
    assert errors == []
