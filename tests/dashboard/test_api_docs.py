"""The API docs pages (/docs Swagger UI, /redoc) and the favicon in headless Chromium, offline.

Every request the page makes to another origin is refused (as on a machine without a network),
so the pages render only if the service serves their assets itself.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from support import LiveService, chromium_page, live_service
from test_dashboard import require_browser

REDOC_FOOTER_LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    with live_service(tmp_path_factory.mktemp("docs")) as svc:
        yield svc


@pytest.fixture
def offline_page(tmp_path: Path, service: LiveService) -> Iterator[tuple[object, list[str]]]:
    """A page that may reach only the service; the URLs it tried elsewhere, and its errors."""
    require_browser()
    own = urlsplit(service.url).netloc
    problems: list[str] = []
    with chromium_page(tmp_path / "profile") as page:

        def route(r) -> None:  # type: ignore[no-untyped-def]
            if urlsplit(r.request.url).netloc == own:
                r.continue_()
            else:
                problems.append(f"refused {r.request.url}")
                r.abort()

        page.route("**/*", route)
        page.on("pageerror", lambda exc: problems.append(f"page error: {exc}"))
        page.on(
            "response",
            lambda resp: (
                problems.append(f"{resp.status} {resp.url}") if resp.status >= 400 else None
            ),
        )
        yield page, problems  # filled as the page loads


def test_swagger_ui_renders_the_operations_offline(offline_page, service: LiveService) -> None:
    page, problems = offline_page
    page.goto(f"{service.url}/docs")
    page.wait_for_selector(".opblock", timeout=20_000)
    paths = page.locator(".opblock-summary-path").all_text_contents()
    operations = set(httpx.get(f"{service.url}/openapi.json").json()["paths"])
    assert {p.replace("\u200b", "") for p in paths} >= operations
    assert page.locator(".info .title").text_content().startswith("rfidloc")
    assert problems == []


def test_redoc_renders_the_operations_offline(offline_page, service: LiveService) -> None:
    page, problems = offline_page
    page.goto(f"{service.url}/redoc")
    page.wait_for_selector("[data-section-id^='operation/']", timeout=30_000)
    assert page.locator("[data-section-id^='operation/']").count() >= 10
    # ReDoc's "API docs by Redocly" footer logo is always fetched from its CDN and hides
    # itself when that fails; nothing else may leave the machine
    assert problems in ([], [f"refused {REDOC_FOOTER_LOGO}"])


def test_dashboard_and_favicon_load_without_a_404(offline_page, service: LiveService) -> None:
    page, problems = offline_page
    page.goto(f"{service.url}/")
    page.wait_for_selector('body[data-connection="open"]', timeout=20_000)
    page.wait_for_timeout(500)  # the browser asks for the icon after the load
    # truth is opt-in (RFIDLOC_WS_TRUTH): off here, and the page offers no truth switch
    assert httpx.get(f"{service.url}/dashboard/vocabulary.json").json()["truth"] is False
    assert page.locator("#show-truth").is_hidden()
    icon = httpx.get(f"{service.url}/favicon.ico")
    assert icon.status_code == 200 and icon.headers["content-type"].startswith("image/svg")
    assert problems == []
