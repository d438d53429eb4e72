"""The API documentation works offline: /docs (Swagger UI) and /redoc (ReDoc) in Debian's
Chromium render every operation of the console's OpenAPI schema with every request beyond
127.0.0.1 blocked, their pages reference no external URL, and no script comes from outside
the console (its Content-Security-Policy)."""
from __future__ import annotations

import re

import httpx
import pytest

from support.browser import LoopbackContext

pytestmark = pytest.mark.browser

sync_api = pytest.importorskip("playwright.sync_api")

_URL = re.compile(r"""(?:src|href|url)\s*[=(]\s*["']?\s*((?:https?:)?//[^"')\s>]+)""", re.I)


def _operations(console) -> int:
    schema = httpx.get(console.url + "/openapi.json").json()
    return sum(1 for item in schema["paths"].values() for method in item
               if method in ("get", "put", "post", "delete", "patch"))


class OfflinePage(LoopbackContext):
    """A browser context whose every request beyond 127.0.0.1 is aborted (and recorded)."""

    def __init__(self, browser):
        super().__init__(browser, {"width": 1400, "height": 1000})
        self.console: list[str] = []
        self.page = self.open_page()
        self.page.on("console", lambda msg: self.console.append(msg.text))


@pytest.mark.parametrize("path", ["/docs", "/redoc"])
def test_docs_pages_reference_nothing_outside_the_console(shared_console, path):
    r = httpx.get(shared_console.url + path)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert _URL.findall(r.text) == [], "the page names an external URL"
    assert "://" not in r.text
    csp = r.headers["content-security-policy"]
    assert "default-src 'self'" in csp and "script-src 'self'" in csp and "http" not in csp
    for asset in re.findall(r'(?:src|href)="(/[^"]+)"', r.text):
        got = httpx.get(shared_console.url + asset)
        assert got.status_code == 200 and len(got.content) > 500, asset


def test_swagger_ui_renders_every_operation_offline(shared_console, browser):
    expected = _operations(shared_console)
    view = OfflinePage(browser)
    try:
        view.page.goto(shared_console.url + "/docs")
        view.page.wait_for_function(f"() => document.querySelectorAll('.opblock').length >= {expected}",
                                    timeout=30_000)
        assert view.page.locator(".opblock").count() == expected
        assert view.page.get_by_text("/api/halt", exact=True).count() >= 1
        assert view.page.get_by_text("/api/events", exact=True).count() == 1
        assert view.blocked == [] and view.errors == []
        assert not [m for m in view.console if "script-src" in m], view.console
    finally:
        view.close()


def test_redoc_renders_every_operation_offline(shared_console, browser):
    expected = _operations(shared_console)
    view = OfflinePage(browser)
    try:
        view.page.goto(shared_console.url + "/redoc")
        # ReDoc shows each operation twice (side menu and content), under one section id.
        sections = ("() => new Set([...document.querySelectorAll('[data-section-id*=\"operation/\"]')]"
                    ".map(e => e.dataset.sectionId.replace(/^.*operation\\//, ''))).size")
        view.page.wait_for_function(f"() => ({sections})() >= {expected}", timeout=30_000)
        assert view.page.evaluate(sections) == expected
        assert view.page.get_by_text("/api/events").count() >= 1
        assert view.blocked == [] and view.errors == []
        assert not [m for m in view.console if "script-src" in m], view.console
    finally:
        view.close()
