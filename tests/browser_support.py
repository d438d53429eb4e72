"""Shared by the browser tests: Debian's Chromium launched through Playwright, a browser context
that records every request and aborts any beyond 127.0.0.1, and a real `stewart-console serve` on
loopback ports. The `browser` fixture (tests/conftest.py) launches Chromium once per module with
this module's `CHROMIUM_ARGS`, or the test module's own `CHROMIUM_ARGS` when it sets one."""
from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest

REPO = Path(__file__).resolve().parent.parent
LOOPBACK = "127.0.0.1"
CHROMIUM = "/usr/bin/chromium"
#: Chromium for pages that need no GPU and must not reach the network by themselves.
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync")
#: Chromium with a software WebGL renderer (the 3D view).
WEBGL_ARGS = ("--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox")
CONSOLE_START_S = 60.0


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
        if urlsplit(url).hostname == LOOPBACK or url.startswith(("data:", "blob:")):
            route.continue_()
        else:
            self.blocked.append(url)
            route.abort()

    def close(self) -> None:
        self.context.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serve(data: Path, plant: str, token: str, *, new_session: bool = False):
    """A real console (`stewart-console serve`) on loopback with `token`, its log in
    ``data/server.log``: (base URL, process). Terminated at the end if still running."""
    exe = shutil.which("stewart-console") or shutil.which("stewart-console", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.fail("stewart-console is not installed (pip install -e .)")
    port, viser_port = free_port(), free_port()
    log_path = data / "server.log"
    env = {**os.environ, "STEWART_TOKEN": token}
    from conftest import lenient_stall_config  # a browser test is not about stalls either

    config = lenient_stall_config(data)
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [exe, "serve", "--host", LOOPBACK, "--port", str(port), "--viser-port", str(viser_port),
             "--data", str(data), "--plant", plant, "--config", str(config)],
            stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO, start_new_session=new_session)
    base = f"http://{LOOPBACK}:{port}"
    try:
        _wait_healthy(base, proc, log_path)
        yield base, proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)


def _wait_healthy(base: str, proc: subprocess.Popen, log_path: Path) -> None:
    deadline = time.monotonic() + CONSOLE_START_S
    while True:
        if proc.poll() is not None:
            pytest.fail(f"the console exited with {proc.returncode}:\n{log_path.read_text()[-3000:]}")
        try:
            if httpx.get(f"{base}/api/health", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            pytest.fail(f"the console did not answer /api/health in {CONSOLE_START_S:g} s:\n"
                        f"{log_path.read_text()[-3000:]}")
        time.sleep(0.2)
