"""The 3D view in Debian's Chromium: viser's own page halts with a click on HALT, and a page from
another origin cannot open the view's websocket (what a malicious site would try).

Screenshots of the embedded-size view go to $VIEWER_SCREENSHOTS (default: the test's tmp dir).
"""
from __future__ import annotations

import http.server
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from control_core.config import load_config
from control_core.model.kinematics import Geometry
from server.viewer import HALT_REASON, Viewer
from support.browser import WEBGL_ARGS
from support.viewer import make_frame

pytestmark = pytest.mark.browser
sync_api = pytest.importorskip("playwright.sync_api")

#: The 3D view needs WebGL: Chromium's software renderer (the `browser` fixture reads this).
CHROMIUM_ARGS = WEBGL_ARGS


@pytest.fixture
def view():
    cfg = load_config()
    geom = Geometry.from_config(cfg)
    frame = make_frame(cfg, geom, np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0]), state="holding")
    halts: list[str] = []
    v = Viewer(cfg, lambda: frame, halts.append, port=0, rate_hz=30.0)
    v.start()
    v.halts = halts
    try:
        yield v
    finally:
        v.stop()


def test_a_click_on_halt_in_the_views_own_page_halts(browser, view, tmp_path):
    """viser's client, embedded size (620×380): HALT visible without opening any panel; a click
    calls halt('operator halt (3D view)')."""
    shots = Path(os.environ.get("VIEWER_SCREENSHOTS", tmp_path))
    shots.mkdir(parents=True, exist_ok=True)
    page = browser.new_page(viewport={"width": 620, "height": 380})
    page.set_default_timeout(90_000)
    try:
        page.goto(view.url)
        button = page.get_by_role("button", name="HALT")
        button.wait_for(state="visible")
        box = button.bounding_box()
        assert box is not None and box["x"] + box["width"] <= 620 and box["y"] + box["height"] <= 380
        time.sleep(2.0)
        page.screenshot(path=str(shots / "viewer_embedded_620x380.png"))
        button.click()
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not view.halts:
            time.sleep(0.02)
        assert view.halts == [HALT_REASON]
    finally:
        page.close()


def test_a_page_from_another_origin_cannot_open_the_views_websocket(browser, view, tmp_path):
    """A page served from another port (another origin) tries viser's websocket the way viser's
    own client does; the browser reports the connection failed, and the view counts it refused."""
    (tmp_path / "index.html").write_text("<!doctype html><title>elsewhere</title>")

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, directory=str(tmp_path), **kwargs)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    page = browser.new_page()
    page.set_default_timeout(60_000)
    try:
        page.goto(f"http://127.0.0.1:{server.server_address[1]}/index.html")
        outcome = page.evaluate(
            """([port, proto]) => new Promise(done => {
                 const ws = new WebSocket(`ws://127.0.0.1:${port}`, [proto]);
                 ws.onopen = () => { ws.close(); done("open"); };
                 ws.onerror = () => done("error");
                 setTimeout(() => done("timeout"), 20000);
               })""",
            [view.port, f"viser-v{__import__('viser').__version__}"])
        assert outcome == "error"
        assert view.halts == []
    finally:
        page.close()
        server.shutdown()
        server.server_close()
