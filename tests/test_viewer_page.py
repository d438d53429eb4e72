"""The 3D view inside the dashboard, in Debian's Chromium with software WebGL (a machine without
a GPU) at 1366x768 and 1920x1080: large, uncovered (the dashboard covers nothing of it, and
inside it viser's panels and notices leave the platform's middle free), in a frame of another
site than the page (so the browser renders it in a process of its own), drawn only while in
sight; and HALT with the view shown still reaches HALTED.

What it costs (the tab's CPU, the browser's, the charts' rate and HALT's latency with the view
shown and paused) is measured by bench/bench_viewer_page.py."""
from __future__ import annotations

from urllib.parse import urlsplit

import httpx
import pytest

from support.browser import WEBGL_ARGS, serve
from support.dashboard import ARTIFACTS, TOKEN, Page, auth, ensure_idle
from support.viewer_page import press_halt_ms, show_view

pytestmark = pytest.mark.browser

#: The 3D view needs WebGL: Chromium's software renderer (the `browser` fixture reads this).
CHROMIUM_ARGS = WEBGL_ARGS
SIZES = [(1366, 768), (1920, 1080)]
#: The box is at least this fraction of the window's width, and of the height below the header.
MIN_WIDTH_FRACTION, MIN_HEIGHT_FRACTION = 0.9, 0.75
#: Points of the view (fractions of its width and height) that must show the scene, not a panel.
MIDDLE = [(0.5, 0.5), (0.3, 0.5), (0.7, 0.5), (0.5, 0.3), (0.5, 0.75)]


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    with serve(tmp_path_factory.mktemp("viewer-page"), "ideal", TOKEN) as (base, _proc):
        yield base


@pytest.fixture
def dashboard(browser, console):
    ensure_idle(console)
    d = Page(browser, console, TOKEN)
    try:
        yield d
    finally:
        d.close()


def _rect(page, selector: str) -> dict:
    return page.evaluate("s => { const r = document.querySelector(s).getBoundingClientRect(); "
                         "return {x: r.x, y: r.y, w: r.width, h: r.height}; }", selector)


@pytest.mark.parametrize("width, height", SIZES, ids=[f"{w}x{h}" for w, h in SIZES])
def test_the_view_is_large_uncovered_and_drawn_only_in_sight(dashboard, width, height):
    page = dashboard.page
    page.set_viewport_size({"width": width, "height": height})
    dashboard.wait_state("idle", "done", "parked")
    page.wait_for_selector("[data-testid=viewer-toggle]:visible")
    assert page.locator("[data-testid=viewer-iframe]").count() == 0, "drawn while out of sight"

    show_view(page)
    box, top = _rect(page, "#viewer-box"), _rect(page, "#top")
    assert box["w"] >= MIN_WIDTH_FRACTION * width, box
    assert box["h"] >= MIN_HEIGHT_FRACTION * (height - top["h"] - 60), (box, top)
    assert box["y"] >= top["y"] + top["h"] - 1 and box["y"] + box["h"] <= height + 1, "the whole box in sight"
    hit = page.evaluate("([x, y]) => document.elementFromPoint(x, y)?.dataset.testid",
                        [box["x"] + box["w"] / 2, box["y"] + box["h"] / 2])
    assert hit == "viewer-iframe"

    iframe = page.locator("[data-testid=viewer-iframe]")
    src = urlsplit(iframe.get_attribute("src"))
    assert src.hostname in ("localhost", "127.0.0.1") and src.hostname != urlsplit(page.url).hostname
    assert "fixedDpr=0.5" in src.query          # software WebGL: drawn at half resolution
    frame = iframe.element_handle().content_frame()
    frame.get_by_role("button", name="HALT").wait_for(state="visible", timeout=90_000)
    frame.get_by_text("Reachable volume").wait_for(state="visible")
    # viser's own notice of software rendering is taken down by the view as the client connects.
    frame.wait_for_function("() => !document.body.innerText.includes('Software WebGL rendering detected')",
                            timeout=15_000)
    hits = frame.evaluate("""pts => pts.map(([fx, fy]) =>
        document.elementFromPoint(fx * innerWidth, fy * innerHeight)?.tagName)""", MIDDLE)
    assert hits == ["CANVAS"] * len(MIDDLE), dict(zip(map(str, MIDDLE), hits))
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"dashboard-viewer-{width}x{height}.png"))

    page.evaluate("window.scrollTo(0, 0)")
    page.wait_for_selector("[data-testid=viewer-iframe]", state="detached", timeout=15_000)
    assert "out of sight" in page.inner_text("[data-testid=viewer-msg]")


def test_halt_with_the_view_shown_reaches_halted(dashboard, console):
    """1366x768, the view shown and drawing: HALT in the page's banner still halts at once."""
    page = dashboard.page
    page.set_viewport_size({"width": 1366, "height": 768})
    dashboard.wait_state("idle", "done", "parked")
    show_view(page)
    frame = page.locator("[data-testid=viewer-iframe]").element_handle().content_frame()
    frame.get_by_role("button", name="HALT").wait_for(state="visible", timeout=90_000)
    latency = press_halt_ms(page)
    assert latency < 2000.0, f"press to HALTED took {latency:.0f} ms"
    assert httpx.get(f"{console}/api/state").json()["state"] == "halted"
    assert page.locator("[data-testid=viewer-iframe]").count() == 1, "the view stays shown"
    assert httpx.post(f"{console}/api/halt/reset", headers=auth()).status_code == 200


def test_paused_by_the_operator_it_stays_paused_in_sight(dashboard):
    page = dashboard.page
    page.set_viewport_size({"width": 1366, "height": 768})
    dashboard.wait_state("idle", "done", "parked")
    show_view(page)
    show_view(page, shown=False)
    page.wait_for_selector("[data-testid=viewer-iframe]", state="detached")
    assert "Paused" in page.inner_text("[data-testid=viewer-msg]")
    page.reload()
    page.locator("[data-testid=viewer-box]").scroll_into_view_if_needed()
    page.wait_for_selector("[data-testid=viewer-toggle]:visible")
    assert page.get_attribute("[data-testid=viewer-box]", "data-shown") == "false"
    assert page.locator("[data-testid=viewer-iframe]").count() == 0
    show_view(page)                      # leave the choice as the other tests expect it
