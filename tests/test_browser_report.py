"""The safety report as pictures and the workspace map in Debian's Chromium, driven by Playwright
at 1366x768 and 1024x768, against a real `stewart-console serve --plant ideal` on loopback
(docs/API.md "Workspace map", its Dashboard section, and the safety report).

What is shown here: an out-of-stroke trajectory uploaded as a file is stored with its full report
(the stored record's check names the link, the time and the length past the stroke), the run
strip names what failed first, the violations table and the closest-approach table name the same
link and time as the report, and the length chart shades the violation; the workspace map is
drawn (grey out of stroke, coloured inside), the loaded trajectory's path is overlaid, and the
live pose marker moves across the map as the platform engages from rest to the neutral pose
(z 92.65 cm, the configured mid-stroke). Screenshots go to test-artifacts/.
"""
from __future__ import annotations

import json

import httpx
import pytest

from control_core.config import load_config
from support.dashboard import ARTIFACTS, TOKEN, Page, auth, ensure_idle
from support.wait import wait_until

pytestmark = pytest.mark.browser

pytest.importorskip("playwright.sync_api")

CFG = load_config()
NEUTRAL_Z = CFG.motion.neutral_pose[2]            # 92.65 cm, the configured mid-stroke
STROKE = CFG.links.max_length_cm - CFG.links.min_length_cm
SIZES = [(1366, 768), (1024, 768)]
#: Playwright's wait for an element (the default 30 s is short on a shared, loaded machine).
PAGE_TIMEOUT_MS = 90000
PARKED_BELOW_Z = 70.0                             # cm: at rest or parked (park pose z = 65 cm)


@pytest.fixture
def open_page(browser, browser_console):
    ensure_idle(browser_console)
    pages: list[Page] = []

    def open_(width: int, height: int) -> Page:
        p = Page(browser, browser_console, TOKEN)
        p.page.set_viewport_size({"width": width, "height": height})
        p.page.set_default_timeout(PAGE_TIMEOUT_MS)
        pages.append(p)
        return p

    yield open_
    for p in pages:
        p.close()


def _out_of_stroke(path) -> None:
    """Up from the park height to z = 140 cm over 4 s, past every link's 142.5 cm stroke end near
    its end, then back: a readable document whose poses leave the workspace."""
    samples = [{"t": t, "x": 0, "y": 0, "z": z, "alpha": 0, "beta": 0, "gamma": 0}
               for t, z in ((0, 65), (2, 100), (4, 140), (6, 100), (8, 65))]
    path.write_text(json.dumps({"name": "out-of-stroke", "samples": samples}))


def _wait_wired(page) -> None:
    """The page's controls wired (the workspace panel is built after the upload's input) and
    telemetry flowing."""
    page.wait_for_function("window.dashboard.workspace !== null && window.dashboard.frames > 3")


def _scroll_to(page, element_id: str) -> None:
    """The element into view at once (no wait for the page's layout to settle: the live values
    above it keep changing while the platform moves)."""
    page.evaluate("id => document.getElementById(id).scrollIntoView({block: 'start'})", element_id)


def _shot(page, name: str, element_id: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    _scroll_to(page, element_id)
    page.locator(f"#{element_id}").screenshot(path=str(ARTIFACTS / f"report-{name}.png"), timeout=60000)


@pytest.mark.parametrize("width,height", SIZES)
def test_an_out_of_stroke_upload_gets_a_stored_report_with_the_failing_link_and_time(
        open_page, browser_console, tmp_path, width, height):
    d = open_page(width, height)
    page = d.page
    d.wait_state("idle", "done", "parked")
    _wait_wired(page)
    doc = tmp_path / "out-of-stroke.json"
    _out_of_stroke(doc)
    with page.expect_response(lambda r: r.request.method == "POST" and r.url.endswith("/api/trajectories"),
                              timeout=PAGE_TIMEOUT_MS) as answer:
        page.set_input_files("[data-testid=file-input]", str(doc))
    assert answer.value.status == 201, answer.value.text()
    uploaded = answer.value.json()
    page.wait_for_selector("[data-testid=safety-summary][data-ok=false]")

    # Stored with its full report: the record's check is the failing one, its first violation a
    # link past the stroke's end, with the link, the time and the length.
    stored = httpx.get(f"{browser_console}/api/trajectories/{uploaded['id']}").json()
    check = stored["check"]
    assert check["ok"] is False and stored["id"] == uploaded["id"]
    assert check["violations"] == uploaded["check"]["violations"] and check["headline"] == uploaded["check"]["headline"]
    first = check["violations"][0]
    assert first["kind"] == "length" and first["value"] > CFG.links.max_length_cm
    assert 2.0 < first["t_start"] <= first["t"] <= first["t_end"] < 6.0
    assert check["headline"].startswith(f"FAIL — first at t = {first['t_start']:.2f} s: link {first['link']} length")

    # The run strip names what failed first; the panel gives the whole headline.
    summary = page.inner_text("[data-testid=safety-summary]")
    assert summary == f"FAIL — link {first['link']} length at t = {first['t_start']:.2f} s", summary
    assert page.eval_on_selector("[data-testid=safety-summary]", "n => n.scrollWidth <= n.clientWidth")
    assert page.inner_text("[data-testid=safety-detail]").startswith(check["headline"])

    # The violations table: the failing link and time, the value with its unit.
    row = page.locator("[data-testid=violations] tbody tr[data-kind=length]").first
    cells = row.locator("td").all_inner_texts()
    assert cells[0] == f"{first['t']:.2f}" and cells[3] == str(first["link"]), cells
    assert cells[4] == f"{first['value']:.2f} cm" and cells[5] == f"{first['limit']:.2f} cm", cells

    # The closest-approach table: the longest link is the report's, with its time and value.
    s = check["summary"]
    longest = page.locator("[data-testid=closest-table] tbody tr", has_text="longest link").locator("td").all_inner_texts()
    assert longest[1] == f"{s['length_max_cm']:.2f} cm" and longest[2] == str(s["length_max_link"])
    assert longest[3] == f"{s['length_max_t']:.2f}" and longest[5].startswith("-"), longest
    speed = page.locator("[data-testid=closest-table] tbody tr", has_text="link speed").locator("td").all_inner_texts()
    assert speed[2] == str(s["speed_use_max_link"]) and speed[3] == f"{s['speed_use_max_t']:.2f}", speed
    assert f"{s['speed_use_max_limit_cm_s']:.2f} cm/s available" in speed[4], speed

    # The charts: every sample of the upload's answer drawn (the stored record keeps only a
    # few), the length violations shaded on the length chart.
    assert page.evaluate("window.dashboard.safetyChartPoints()") == len(uploaded["check"]["samples"])
    shaded = page.evaluate("window.dashboard.safetyShaded()")
    lengths = [[v["t_start"], v["t_end"]] for v in check["violations"] if v["kind"] == "length"]
    assert shaded["length"] == lengths and shaded["cond"] == []
    for chart in ("cond", "length", "margin", "speed"):
        box = page.locator(f"[data-testid=safety-{chart}-chart] canvas").first.bounding_box()
        assert box and box["width"] > 150 and box["height"] > 100, (chart, box)
    assert page.evaluate("document.documentElement.scrollWidth") <= width
    _shot(page, f"out-of-stroke-{width}x{height}", "safety-panel")


def _pixel(page, x: float, y: float) -> list[int]:
    """The RGB of the map canvas at (x, y) CSS px."""
    return page.evaluate("""([x, y]) => {
        const c = document.getElementById('ws-canvas'), dpr = devicePixelRatio || 1;
        return [...c.getContext('2d').getImageData(Math.round(x * dpr), Math.round(y * dpr), 1, 1).data].slice(0, 3);
    }""", [x, y])


@pytest.mark.parametrize("width,height", SIZES)
def test_the_map_is_drawn_with_the_live_pose_moving_across_it(open_page, browser_console, width, height):
    with httpx.Client(base_url=browser_console, headers=auth(), timeout=10) as c:
        if c.get("/api/state").json()["pose"]["z"] > PARKED_BELOW_Z:   # an earlier test left it engaged
            assert c.post("/api/park").status_code == 200
            wait_until(lambda: c.get("/api/state").json()["state"] == "parked", timeout=60, interval=0.2,
                       what="parked")
    d = open_page(width, height)
    page = d.page
    d.wait_state("idle", "done", "parked")
    _wait_wired(page)
    page.select_option("[data-testid=ws-plane]", "xz")
    _scroll_to(page, "workspace-panel")
    page.wait_for_function("(w => w && w.plane === 'xz' && w.marker)(window.dashboard.workspace)", timeout=15000)
    info = page.evaluate("window.dashboard.workspace")
    assert info["resolution"] == 60 and info["error"] is None
    start = info["marker"]
    pose = httpx.get(f"{browser_console}/api/state").json()["pose"]
    assert start["a"] == pytest.approx(pose["x"], abs=0.05) and start["b"] == pytest.approx(pose["z"], abs=0.5)

    # The map itself: grey out of stroke (a corner: x 60 cm, z at the span's top), coloured at
    # the neutral pose, the marker's dot black.
    box = page.locator("[data-testid=ws-canvas]").bounding_box()
    assert box["width"] > 250 and box["height"] >= 280
    top = NEUTRAL_Z + 0.75 * STROKE                        # the xz span's top (docs/SPEC.md section 14b)
    corner = page.evaluate("([a, b]) => window.dashboard.workspacePixel(a, b)", [1.2 * STROKE - 1, top - 1])
    assert corner["inside"] and _pixel(page, corner["px"], corner["py"]) == [200, 203, 208]
    assert _pixel(page, start["px"], start["py"]) == [0, 0, 0]

    # Engage: from rest to the neutral pose; the marker follows the live pose up the z axis.
    with httpx.Client(base_url=browser_console, headers=auth(), timeout=10) as c:
        r = c.post("/api/engage")
        assert r.status_code == 200, r.text
        seen = []

        def moved():
            m = page.evaluate("window.dashboard.workspace.marker")
            seen.append(m["b"])
            return m["b"] > start["b"] + 5 and m["b"] < NEUTRAL_Z - 2

        wait_until(moved, timeout=30, interval=0.1, what="the marker between rest and the neutral pose",
                   detail=lambda: seen[-5:])
        wait_until(lambda: page.evaluate("window.dashboard.workspace.marker.b") == pytest.approx(NEUTRAL_Z, abs=0.2),
                   timeout=60, interval=0.2, what="the marker at the neutral pose")
        end = page.evaluate("window.dashboard.workspace")
        assert end["marker"]["py"] < start["py"] - 40        # up the canvas: z grows upward
        assert end["markerDraws"] > info["markerDraws"] + 3
        assert end["fetches"] == info["fetches"]             # x, y and the angles held: the same plane
        neutral = end["marker"]
        assert _pixel(page, neutral["px"], neutral["py"]) == [0, 0, 0]
        # beside the marker, the reachable neutral pose is coloured (neither grey nor the singular black)
        beside = _pixel(page, neutral["px"] + 12, neutral["py"])
        assert beside not in ([200, 203, 208], [20, 20, 24]), beside
    assert page.evaluate("document.documentElement.scrollWidth") <= width
    _shot(page, f"workspace-map-{width}x{height}", "workspace-panel")


def test_the_loaded_trajectory_s_path_is_overlaid(open_page, tmp_path):
    d = open_page(1366, 768)
    page = d.page
    d.wait_state("idle", "done", "parked")
    _wait_wired(page)
    page.select_option("[data-testid=ws-plane]", "xz")
    doc = tmp_path / "path.json"
    doc.write_text(json.dumps({"name": "square-in-xz", "samples": [
        {"t": t, "x": x, "y": 0, "z": z, "alpha": 0, "beta": 0, "gamma": 0}
        for t, (x, z) in enumerate([(0, 80), (10, 80), (10, 100), (-10, 100), (-10, 80), (0, 80)])]}))
    page.set_input_files("[data-testid=file-input]", str(doc))
    page.wait_for_function("(w => w && w.plane === 'xz' && w.pathPoints === 6)(window.dashboard.workspace)",
                           timeout=20000)
    _scroll_to(page, "workspace-panel")
    # a point on the path's top edge (x 0 cm, z 100 cm) is drawn in the path's blue, the
    # square's centre (x 0 cm, z 90 cm) is not
    on = page.evaluate("([a, b]) => window.dashboard.workspacePixel(a, b)", [0, 100])
    off = page.evaluate("([a, b]) => window.dashboard.workspacePixel(a, b)", [0, 90])
    wait_until(lambda: _pixel(page, on["px"], on["py"]) == [31, 95, 168], timeout=5, what="the path drawn")
    assert _pixel(page, off["px"], off["py"]) != [31, 95, 168]
