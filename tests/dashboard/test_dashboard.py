"""The dashboard in real headless Chromium against a real service fed over Zenoh.

Chromium is Debian's (/usr/bin/chromium) driven by Playwright; ``playwright install`` is never
needed. Without Chromium the test skips locally but fails under CI (``CI=true``), where
``.ci/run`` installs it. The emulator-fed run of the dashboard is in tests/deploy (it shares
the compose topology's processes).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from support import (
    FRAME_STATS_JS,
    ObjectFeeder,
    browser_missing,
    chromium_page,
    live_service,
    many_objects_site,
)

IN_CI = os.environ.get("CI", "").lower() == "true"
N_OBJECTS = 99  # plus the robot: 100 entities


def require_browser() -> None:
    missing = browser_missing()
    if missing and not IN_CI:
        pytest.skip(f"dashboard browser test needs {' and '.join(missing)}")
    assert not missing, f"CI must provide {missing}"


@pytest.fixture
def page(tmp_path: Path) -> Iterator[object]:
    require_browser()
    with chromium_page(tmp_path / "chromium-profile") as p:
        yield p


def _row(page, entity: str):  # type: ignore[no-untyped-def]
    return page.locator(f'tr[data-entity="{entity}"]')


def test_dashboard_with_100_entities_moving_and_changing_status(page, tmp_path: Path) -> None:
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    site = many_objects_site(tmp_path / "many.yaml", N_OBJECTS)
    with live_service(tmp_path, site) as svc:
        feeder = ObjectFeeder([svc.zenoh_endpoint], svc.site, period_s=0.4).start()
        try:
            page.goto(f"{svc.url}/?site=yard")
            page.wait_for_selector('body[data-connection="open"]', timeout=20_000)
            # every entity is listed (from /entities before any pose), then poses stream in
            page.wait_for_function(
                f"() => document.querySelectorAll('#entity-rows tr').length === {N_OBJECTS + 1}",
                timeout=20_000,
            )
            assert _row(page, "bot").get_attribute("data-kind") == "robot"
            page.wait_for_selector('tr[data-entity="box-000"][data-x]')
            page.wait_for_function(
                f"() => document.querySelectorAll('tr[data-x]').length === {N_OBJECTS}",
                timeout=30_000,
            )
            rows_before = page.evaluate(
                "() => { window.__rows = [...document.querySelectorAll('#entity-rows tr')];"
                " return window.__rows.length; }"
            )

            # box-000 moves on the page as the stream updates it
            x0 = float(_row(page, "box-000").get_attribute("data-x"))
            y0 = float(_row(page, "box-000").get_attribute("data-y"))
            page.wait_for_function(
                "([x0, y0]) => { const r = document.querySelector('tr[data-entity=\"box-000\"]');"
                " return Math.hypot(r.dataset.x - x0, r.dataset.y - y0) > 0.05; }",
                arg=[x0, y0],
                timeout=20_000,
            )

            # smooth by construction: at most one canvas draw per animation frame, and the
            # rows are patched in place (the same DOM nodes), never re-rendered
            stats = page.evaluate(FRAME_STATS_JS)
            assert stats["messages"] > 0
            assert stats["draws"] <= stats["frames"] + 1
            same_rows = page.evaluate(
                "() => window.__rows.every((r, i) =>"
                " r === document.querySelectorAll('#entity-rows tr')[i])"
            )
            assert same_rows and rows_before == N_OBJECTS + 1
            (tmp_path / "frame-stats.json").write_text(json.dumps(stats))
            print(f"\nframe stats with {N_OBJECTS + 1} entities: {stats}")

            # selecting shows its numbers and trail; the robot shows its MCL particle cloud
            # dispatch the DOM click: Playwright's click() also waits for navigations, which a
            # busy page (100 entities streaming) can hold past its timeout; nothing navigates here
            _row(page, "box-000").dispatch_event("click")
            page.wait_for_selector("#details:not([hidden])")
            assert page.locator("#details-title").text_content() == "box-000"
            page.wait_for_function(
                "() => window.rfidlocDashboard.entities.get('box-000').trail.length >= 5",
                timeout=15_000,
            )
            assert page.locator('#details-body dd[data-key="status"]').text_content() in (
                "initialising",
                "converged",
                "ambiguous",
                "lost",
            )
            page.screenshot(path=str(tmp_path / "dashboard-100.png"))
            _row(page, "bot").dispatch_event("click")
            page.wait_for_function(
                "() => { const c = window.rfidlocDashboard.particles.get('bot');"
                " return c && c.xy.length > 50; }",
                timeout=10_000,
            )

            # RSSI no pose explains: matched objects turn lost on the page
            page.wait_for_selector('tr[data-entity="box-001"][data-x]:not([data-status="lost"])')
            feeder.jam()
            for name in ("box-000", "box-001"):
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
