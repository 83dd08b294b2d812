"""History replay: the site-wide history over REST (JSON, CSV, GeoJSON) and the dashboard's
time slider, which shows each entity where the history says it was at the slider's time
(a real service fed over Zenoh, headless Chromium)."""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from support import ObjectFeeder, chromium_page, live_service
from test_dashboard import require_browser

from rfidloc.procs import wait_for


def _history(url: str, **params: Any) -> httpx.Response:
    return httpx.get(f"{url}/api/v1/sites/yard/history", params=params, timeout=10)


def _at(poses: list[dict[str, Any]], entity: str, t: float) -> dict[str, Any]:
    """The entity's latest pose with t_update <= t."""
    return [p for p in poses if p["entity_id"] == entity and p["t_update"] <= t][-1]


def test_the_slider_shows_each_entity_where_the_history_says(tmp_path: Path) -> None:
    require_browser()
    with live_service(tmp_path) as svc:
        feeder = ObjectFeeder([svc.zenoh_endpoint], svc.site).start()
        try:
            t0 = time.time()

            def moved() -> bool:
                poses = _history(svc.url, **{"from": t0}).json()
                return len({p["entity_id"] for p in poses}) >= 2 and len(poses) >= 40

            wait_for(moved, 40.0, what="a history of two objects")
        finally:
            feeder.stop()
        t1 = time.time()
        poses = _history(svc.url, **{"from": t0 - 60, "to": t1}).json()
        stamps = [p["t_update"] for p in poses]
        assert stamps == sorted(stamps) and len({p["entity_id"] for p in poses}) >= 2
        objects = _history(svc.url, **{"from": t0 - 60, "to": t1, "kinds": "object"}).json()
        assert objects and {p["kind"] for p in objects} == {"object"}
        rows = list(csv.DictReader(io.StringIO(
            _history(svc.url, **{"from": t0 - 60, "to": t1, "format": "csv"}).text)))  # fmt: skip
        assert len(rows) == len(poses) and rows[0]["entity_id"] == poses[0]["entity_id"]
        geo = _history(svc.url, **{"from": t0 - 60, "to": t1, "format": "geojson"}).json()
        assert geo["type"] == "FeatureCollection" and len(geo["features"]) == len(poses)
        assert geo["features"][0]["geometry"]["coordinates"] == [poses[0]["x"], poses[0]["y"]]
        bad = _history(svc.url, kinds="pallet")
        assert bad.status_code == 422 and "kinds" in bad.text

        with chromium_page(tmp_path / "profile") as page:
            page.goto(f"{svc.url}/?site=yard")
            page.wait_for_selector('body[data-connection="open"]', timeout=30_000)
            page.select_option("#replay-range", "300")
            page.click("#replay-load")
            page.wait_for_selector("#replay-controls:not([hidden])", timeout=15_000)
            # the slider at 60 % of the range
            page.evaluate(
                "() => { const s = document.getElementById('replay-time'); s.value = '600';"
                " s.dispatchEvent(new Event('input')); }"
            )
            page.wait_for_timeout(300)
            shown = page.evaluate("() => window.rfidlocDashboard.lastDraw.replayPoses")
            t_replay = page.evaluate("() => window.rfidlocDashboard.replay.t")
            csv_href = page.get_attribute("#replay-csv", "href")
            page.screenshot(path=str(tmp_path / "replay.png"))
            page.click("#replay-play")
            page.wait_for_function(
                f"() => window.rfidlocDashboard.replay.t > {t_replay} + 0.5", timeout=10_000
            )
            rates = {}  # replay seconds per wall second at 1x and 5x, over 1 s from the
            for speed in ("1", "5"):  # range's start (the range holds about 10 s)
                page.select_option("#replay-speed", speed)
                rates[speed] = page.evaluate(
                    "async () => { const r = window.rfidlocDashboard.replay;"
                    " r.t = r.t0; const a = r.t, w = performance.now();"
                    " await new Promise(ok => setTimeout(ok, 1000));"
                    " return [(r.t - a) / ((performance.now() - w) / 1000), r.t1 - r.t0,"
                    " r.playing]; }"
                )
            page.click("#replay-play")  # pause
            assert page.text_content("#replay-play") == "play", rates
            paused_at = page.evaluate("() => window.rfidlocDashboard.replay.t")
            page.wait_for_timeout(500)
            still = page.evaluate("() => window.rfidlocDashboard.replay.t")
            page.click("#replay-live")
            page.wait_for_function("() => window.rfidlocDashboard.replay === null")
            # any time range: from/to in the browser's local time
            page.select_option("#replay-range", "range")
            local = "%Y-%m-%dT%H:%M:%S"
            page.fill("#replay-from", time.strftime(local, time.localtime(t0 - 2)))
            page.fill("#replay-to", time.strftime(local, time.localtime(t1 + 1)))
            page.click("#replay-load")
            page.wait_for_function("() => window.rfidlocDashboard.replay !== null")
            window = page.evaluate(
                "() => { const r = window.rfidlocDashboard.replay;"
                " return [r.t0, r.t1, [...r.byId.values()].reduce((n, l) => n + l.length, 0)]; }"
            )
        everything = _history(svc.url, **{"from": t0 - 60}).json()  # with any pose since
    assert shown, "nothing drawn at the replay time"
    for speed, (rate, span, playing) in rates.items():  # the speed chosen
        assert playing and span > float(speed), rates
        assert 0.6 * float(speed) < rate < 1.3 * float(speed), rates
    assert still == paused_at, "the replay moved while paused"
    for entity, (x, y, t_update) in shown.items():
        expected = _at(everything, entity, t_replay)
        assert (x, y, t_update) == (expected["x"], expected["y"], expected["t_update"]), entity
    assert len(shown) >= 2
    assert csv_href is not None and "format=csv" in csv_href
    in_window = [p for p in everything if int(t0 - 2) <= p["t_update"] <= int(t1 + 1)]
    assert window[0] >= int(t0 - 2) and window[1] == pytest.approx(int(t1 + 1), abs=1.0)
    assert window[2] == len(in_window) > 0
