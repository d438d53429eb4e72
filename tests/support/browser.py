"""Shared by the browser tests: Debian's Chromium launched through Playwright, a browser context
that records every request and aborts any beyond 127.0.0.1, and a real `stewart-console serve` on
loopback ports (support.console.serve). The `browser` fixture (tests/conftest.py) launches
Chromium once per module with this module's `CHROMIUM_ARGS`, or the test module's own
`CHROMIUM_ARGS` when it sets one."""
from __future__ import annotations

import contextlib
import os
from urllib.parse import urlsplit

import pytest

from support.console import LOOPBACK, free_port, serve  # noqa: F401  (the browser tests' console)

CHROMIUM = "/usr/bin/chromium"
#: Chromium for pages that need no GPU and must not reach the network by themselves.
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync")
#: The host names of loopback a page may reach: the dashboard's, and the other name the page gives
#: the 3D view's frame (another site, so the browser renders it in a process of its own).
LOOPBACK_HOSTS = (LOOPBACK, "localhost")
#: Chromium with a software WebGL renderer (the 3D view).
WEBGL_ARGS = ("--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox")


@contextlib.contextmanager
def chromium(args=CHROMIUM_ARGS):
    """Debian's Chromium under Playwright (fails, saying how to install it, when it is missing)."""
    sync_api = pytest.importorskip("playwright.sync_api")
    if not os.access(CHROMIUM, os.X_OK):
        pytest.fail(f"Debian's Chromium is not at {CHROMIUM}: apt-get install chromium (./scripts/test does)")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(args))
        try:
            yield browser
        finally:
            browser.close()


class LoopbackContext:
    """A fresh browser context that records every request it attempts (``requested``) and aborts,
    recording them in ``blocked``, those that would leave 127.0.0.1; script errors in ``errors``."""

    def __init__(self, browser, viewport: dict[str, int]):
        self.context = browser.new_context(viewport=viewport)
        self.requested: list[str] = []
        self.blocked: list[str] = []
        self.errors: list[str] = []
        self.context.route("**/*", self._route)

    def open_page(self):
        page = self.context.new_page()
        page.on("pageerror", lambda exc: self.errors.append(str(exc)))
        return page

    def _route(self, route):
        url = route.request.url
        self.requested.append(url)
        if urlsplit(url).hostname in LOOPBACK_HOSTS or url.startswith(("data:", "blob:")):
            route.continue_()
        else:
            self.blocked.append(url)
            route.abort()

    def close(self) -> None:
        self.context.close()

