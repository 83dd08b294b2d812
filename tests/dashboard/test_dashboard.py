"""The dashboard in real headless Chromium against a real service fed over Zenoh.

Chromium is Debian's (/usr/bin/chromium) driven by Playwright; ``playwright install`` is never
needed. Without Chromium the test skips locally but fails under CI (``CI=true``), where
``.ci/run`` installs it.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from support import ObjectFeeder, live_service

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
DOCS_SCREENSHOT = Path(__file__).parents[2] / "docs" / "img" / "dashboard.png"
IN_CI = os.environ.get("CI", "").lower() == "true"


def _require_browser() -> None:
    missing = []
    if not Path(CHROMIUM).exists():
        missing.append("chromium (apt-get install chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("playwright (pip install playwright)")
    if missing and not IN_CI:
        pytest.skip(f"dashboard browser test needs {' and '.join(missing)}")
    assert not missing, f"CI must provide {missing}"


@pytest.fixture
def browser_page(tmp_path: Path) -> Iterator[object]:
    _require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"),
            executable_path=CHROMIUM,
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 760},
        )
        try:
            yield context.pages[0] if context.pages else context.new_page()
        finally:
            context.close()


def _row(page, entity: str):  # type: ignore[no-untyped-def]
    return page.locator(f'tr[data-entity="{entity}"]')


def test_dashboard_shows_entities_moving_and_changing_status(browser_page, tmp_path: Path) -> None:
    page = browser_page
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    with live_service(tmp_path) as svc:
        feeder = ObjectFeeder([svc.zenoh_endpoint], svc.site, period_s=0.25).start()
        try:
            page.goto(f"{svc.url}/?site=yard")
            page.wait_for_selector('body[data-connection="open"]', timeout=20_000)
            # every entity of the site is listed, the objects converge
            page.wait_for_selector('tr[data-entity="bot"]', timeout=10_000)
            for name in ("crate", "pallet"):
                page.wait_for_selector(
                    f'tr[data-entity="{name}"][data-status="converged"]', timeout=20_000
                )
            assert _row(page, "bot").get_attribute("data-kind") == "robot"

            # they move: the row's position follows the live stream
            x0 = float(_row(page, "crate").get_attribute("data-x"))
            y0 = float(_row(page, "crate").get_attribute("data-y"))
            page.wait_for_function(
                "([x0, y0]) => { const r = document.querySelector('tr[data-entity=\"crate\"]');"
                " return Math.hypot(r.dataset.x - x0, r.dataset.y - y0) > 0.05; }",
                arg=[x0, y0],
                timeout=15_000,
            )

            # selecting shows its numbers and a trail
            _row(page, "crate").click()
            page.wait_for_selector("#details:not([hidden])")
            assert page.locator("#details-title").text_content() == "crate"
            page.wait_for_function(
                "() => window.rfidlocDashboard.entities.get('crate').trail.length >= 5",
                timeout=10_000,
            )
            status = page.locator('#details-body dd[data-key="status"]').text_content()
            assert status == "converged"
            page.wait_for_timeout(500)
            shot = tmp_path / "dashboard.png"
            page.screenshot(path=str(shot))
            DOCS_SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, DOCS_SCREENSHOT)
            assert shot.stat().st_size > 10_000

            # the robot's MCL particle cloud comes from the particles endpoint
            _row(page, "bot").click()
            page.wait_for_function(
                "() => { const c = window.rfidlocDashboard.particles.get('bot');"
                " return c && c.xy.length > 50; }",
                timeout=10_000,
            )

            # no pose explains the RSSI any more: the objects turn lost on the page
            feeder.jam()
            for name in ("crate", "pallet"):
                page.wait_for_selector(
                    f'tr[data-entity="{name}"][data-status="lost"]', timeout=20_000
                )
            page.screenshot(path=str(tmp_path / "dashboard-lost.png"))
        finally:
            feeder.stop()
        # the service goes away: a clear banner, and the page keeps trying
        svc.proc.stop()
        page.wait_for_selector('body[data-connection="closed"]', timeout=15_000)
        banner = page.locator("#banner")
        assert banner.is_visible() and "unreachable" in banner.text_content()
        page.screenshot(path=str(tmp_path / "dashboard-offline.png"))
    assert errors == []
