"""The run history's records, the re-run's check with the payload then, and the comparison of runs,
in Debian's Chromium at 1366×768 and 1024×768 against a real console.

Sources: docs/API.md ("Run records, export and comparison"): the history shows each run's payload,
controller and feedforward; re-running a run checks it with the payload it ran with and says what
changed since; the payload in force is on the run strip of the live screen; ticking two runs and pressing compare draws both on one panel with their metadata
side by side."""
from __future__ import annotations

import secrets
import time

import pytest

from support.browser import LoopbackContext
from support.wait import wait_until
from support.runs import unbalanced_document

pytestmark = pytest.mark.browser

sync_api = pytest.importorskip("playwright.sync_api")

VIEWPORTS = [pytest.param({"width": 1366, "height": 768}, id="1366x768"),
             pytest.param({"width": 1024, "height": 768}, id="1024x768")]
DOC = {"name": "history-nod", "samples": [
    {"t": 0.0, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0},
    {"t": 0.75, "x": 1.0, "y": 0, "z": 82, "alpha": 0, "beta": 1.0, "gamma": 0},
    {"t": 1.5, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0}]}


@pytest.fixture(scope="module")
def history_console(tmp_path_factory):
    """A console with two finished runs of DOC: computed force with 150 kgf at P_1, then constant
    gain on the bare platform (the payload in force at the end: none)."""
    from support.console import Console
    base = tmp_path_factory.mktemp("history-console")
    console = Console(base / "data", secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer", "--speed", "4"],
                      base / "console.log")
    with console.client() as c:
        assert c.put("/api/payload", json=unbalanced_document()).status_code == 200
        traj = c.post("/api/trajectories", json=DOC)
        assert traj.status_code == 201, traj.text
        console.runs = []
        for controller in ("computed_force", "constant"):
            if controller == "constant":
                assert c.put("/api/payload", json={"masses": []}).status_code == 200
            r = c.post("/api/runs", json={"trajectory_id": traj.json()["id"], "controller": controller})
            assert r.status_code == 201, r.text
            console.wait_run(r.json()["id"], ("done",), timeout=60)
            console.runs.append(r.json()["id"])
    yield console
    console.stop()


@pytest.fixture
def history_page(browser, history_console):
    contexts = []

    def open_page(viewport, address="#history", init: str | None = None):
        ctx = LoopbackContext(browser, viewport)
        ctx.context.add_init_script(f"localStorage.setItem('stewart-console.token', '{history_console.token}')")
        if init is not None:
            ctx.context.add_init_script(init)
        contexts.append(ctx)
        page = ctx.open_page()
        page.goto(history_console.url + "/" + address)
        if address == "#history":
            for run_id in history_console.runs:
                page.wait_for_selector(f"[data-testid=runs-table] tr[data-run='{run_id}']", state="attached",
                                       timeout=60000)
        return page

    yield open_page
    for ctx in contexts:
        try:
            assert ctx.errors == [], f"script errors in the page: {ctx.errors}"
            assert ctx.blocked == [], f"requests beyond loopback were attempted: {ctx.blocked}"
        finally:
            ctx.close()


def _row(page, run_id: str):
    return page.locator(f"[data-testid=runs-table] tr[data-run='{run_id}']")


@pytest.mark.parametrize("viewport", VIEWPORTS)
def test_the_history_shows_each_run_s_payload_and_a_re_run_says_what_changed(history_page, history_console, viewport):
    page = history_page(viewport)
    heavy, bare = history_console.runs
    assert _row(page, heavy).locator("[data-payload]").inner_text() == "150.0 kgf (1 mass)"
    assert _row(page, bare).locator("[data-payload]").inner_text() == "none (bare platform)"
    assert "150.0 kgf at (" in _row(page, heavy).locator("[data-payload]").get_attribute("title")
    assert "computed force" in _row(page, heavy).inner_text() and "feedforward off" in _row(page, heavy).inner_text()
    assert "constant, k = 1.8 V/cm" in _row(page, bare).inner_text()
    assert _row(page, heavy).locator("[data-calibration]").inner_text() == "no calibration"
    # The whole row in view at this width: the files and the re-run button not scrolled away.
    box = page.locator("#history .scroll-box")
    assert box.evaluate("n => n.scrollWidth <= n.clientWidth"), box.evaluate("n => [n.scrollWidth, n.clientWidth]")

    _row(page, heavy).locator(f"[data-rerun='{heavy}']").click(timeout=60000)
    note = page.locator("[data-testid=rerun-note]")
    note.wait_for(state="visible", timeout=60000)
    page.wait_for_function("document.getElementById('rerun-note').dataset.recheck !== undefined", timeout=60000)
    assert note.get_attribute("data-recheck") == "pass" and note.get_attribute("data-changes") == "payload"
    text = note.inner_text()
    assert f"Re-run of run {heavy}" in text and "payload it ran with (150.0 kgf)" in text and "PASS" in text, text
    assert "Changed since: payload changed since: 150 → 0 kgf" in text and "now none" in text, text
    box = note.bounding_box()
    assert box["width"] <= viewport["width"] and note.evaluate("n => n.scrollWidth <= n.clientWidth")

    _row(page, bare).locator(f"[data-rerun='{bare}']").click(timeout=60000)
    page.wait_for_function(f"document.getElementById('rerun-note').dataset.rerun === '{bare}'", timeout=60000)
    assert note.get_attribute("data-changes") == "" and "Nothing changed since" in note.inner_text()


@pytest.mark.parametrize("viewport", VIEWPORTS)
def test_the_payload_in_force_is_on_the_live_screen(history_page, history_console, viewport):
    page = history_page(viewport)
    live = page.locator("[data-testid=payload-live]")
    page.wait_for_function("document.getElementById('payload-live').textContent.includes('none')", timeout=30000)
    assert live.inner_text() == "Payload: none (bare platform)"
    box = live.bounding_box()
    assert box["y"] + box["height"] <= viewport["height"] and box["x"] + box["width"] <= viewport["width"]
    assert live.evaluate("n => n.scrollWidth <= n.clientWidth")
    # Another client changes the payload: the live screen follows within its poll.
    with history_console.client() as c:
        try:
            assert c.put("/api/payload", json={"masses": [{"weight_kgf": 120, "position_cm": [0, 0, 0]}]}).status_code == 200
            page.wait_for_function("document.getElementById('payload-live').textContent.includes('120.0 kgf')",
                                   timeout=30000)
            assert live.inner_text() == "Payload: 120.0 kgf (1 mass)"
            assert "120.0 kgf at (0.0, 0.0, 0.0) cm in {P}" in live.get_attribute("title")
        finally:
            assert c.put("/api/payload", json={"masses": []}).status_code == 200


@pytest.mark.parametrize("viewport", VIEWPORTS)
def test_two_runs_compared_on_one_panel(history_page, history_console, viewport):
    page = history_page(viewport)
    heavy, bare = history_console.runs
    button = page.locator("[data-testid=runs-compare]")
    assert button.is_disabled()
    _row(page, heavy).locator(f"[data-compare='{heavy}']").check()
    assert button.is_disabled()          # one run is no comparison
    _row(page, bare).locator(f"[data-compare='{bare}']").check()
    assert button.is_enabled() and button.inner_text() == "compare ticked (2)"
    button.click()
    panel = page.locator("[data-testid=compare]")
    panel.wait_for(state="visible", timeout=30000)
    page.wait_for_selector("[data-testid=compare-meta] thead th[data-run]", timeout=30000)
    heads = page.locator("[data-testid=compare-meta] thead th[data-run]")
    assert [heads.nth(i).get_attribute("data-run") for i in range(heads.count())] == [heavy, bare]
    payload = page.locator("[data-testid=compare-meta] tr[data-field='payload'] td")
    assert [payload.nth(i).inner_text() for i in range(2)] == ["150.0 kgf (1 mass)", "none (bare platform)"]
    controller = page.locator("[data-testid=compare-meta] tr[data-field='controller'] td")
    assert "computed force" in controller.nth(0).inner_text() and "constant" in controller.nth(1).inner_text()
    for chart in ("compare-spread", "compare-error", "compare-force", "compare-valve"):
        node = page.locator(f"[data-testid={chart}]")
        assert node.get_attribute("data-series") == "2"
        drawn = [int(n) for n in node.get_attribute("data-drawn").split(",")]
        assert len(drawn) == 2 and all(n >= 10 for n in drawn), (chart, drawn)   # both runs drawn
        canvas = node.locator("canvas").first
        box = canvas.bounding_box()
        assert box["width"] >= 250 and box["height"] >= 150 and box["x"] + box["width"] <= viewport["width"] + 1
    assert panel.evaluate("n => n.scrollWidth <= n.clientWidth + 1")
    page.select_option("[data-testid=compare-link]", "4")
    page.wait_for_function("document.querySelector('#compare-error .u-title')?.textContent.includes('link 4')",
                           timeout=15000)


@pytest.mark.parametrize("viewport", VIEWPORTS)
def test_a_comparison_has_an_address_of_its_own(history_page, history_console, viewport):
    heavy, bare = history_console.runs
    page = history_page(viewport, f"#compare={heavy},{bare}")
    page.wait_for_function("document.querySelectorAll('#compare-meta thead th[data-run]').length === 2", timeout=30000)
    for chart in ("compare-spread", "compare-error", "compare-force", "compare-valve"):
        assert page.get_attribute(f"[data-testid={chart}]", "data-series") == "2"
    address = page.get_attribute("[data-testid=compare-address]", "href")
    assert address == f"{history_console.url}/#compare={heavy},{bare}"
    page.click("#compare-close")
    assert page.locator("[data-testid=compare]").is_hidden() and page.evaluate("location.hash") == ""


@pytest.mark.parametrize("address,status,words", [
    ("#compare=nope,{bare}", "404", "nope"),
    ("#compare={bare}", "422", "2 to 6"),
    ("#compare={bare},{bare}", "422", "different runs")])
def test_a_bad_comparison_address_says_what_was_wrong(history_page, history_console, address, status, words):
    bare = history_console.runs[1]
    page = history_page({"width": 1366, "height": 768}, address.format(bare=bare))
    page.wait_for_function("document.getElementById('compare-msg').textContent.includes('refused')", timeout=30000)
    msg = page.inner_text("#compare-msg")
    assert f"Comparison refused ({status})" in msg and words in msg, msg
    assert page.locator("[data-testid=compare-meta] thead th[data-run]").count() == 0



def test_a_run_that_ends_during_a_history_refresh_is_refreshed_again_at_once(history_page, history_console):
    """The history asked for while its refresh is in flight (the run's end arriving as the page
    waits for the answer, which then predates it) asks again as soon as that answer is in, not at
    the next periodic refresh (every 5 s): the row does not go on saying "running". The periodic
    refresh is kept out of the way here, so that only the refresh asked for again can answer."""
    no_periodic = """const every = window.setInterval;
        window.setInterval = (f, ms, ...rest) => (f && f.name === 'refreshRuns') ? 0 : every(f, ms, ...rest);"""
    page = history_page({"width": 1366, "height": 768}, init=no_periodic)
    held: dict = {}

    def on_runs(route):
        if route.request.method != "GET" or "route" in held:
            if "answered" in held and "again" not in held:
                held["again"] = time.monotonic()
            route.continue_()
            return
        held["route"], held["answer"] = route, route.fetch()   # the history now, answered later

    slow = {"name": "history-slow", "samples": [      # 12 s of trajectory: 3 s at the console's speed 4
        {"t": t, "x": 0, "y": 0, "z": 80 + 0.1 * t, "alpha": 0, "beta": 0, "gamma": 0} for t in (0.0, 6.0, 12.0)]}
    with history_console.client() as c:
        traj = c.post("/api/trajectories", json=slow)
        assert traj.status_code == 201, traj.text
        page.route("**/api/runs", on_runs)
        r = c.post("/api/runs", json={"trajectory_id": traj.json()["id"], "controller": "constant"})
        assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    page.wait_for_function("window.dashboard.lastFrame && window.dashboard.lastFrame.state === 'running'", timeout=30000)
    wait_until(lambda: page.wait_for_timeout(50) or "route" in held, timeout=30, what="a history refresh held")
    stale = {run["id"]: run["status"] for run in held["answer"].json()}
    assert stale.get(run_id) == "running", stale
    history_console.wait_run(run_id, ("done",), timeout=60)
    page.wait_for_function("window.dashboard.lastFrame.state === 'done'", timeout=30000)   # asked again, in flight
    held["answered"] = time.monotonic()
    held["route"].fulfill(response=held["answer"])
    row = f"[data-testid=runs-table] tr[data-run='{run_id}']"
    page.wait_for_function(f"""() => {{ const r = document.querySelector("{row}");
        return r && r.innerText.includes('done'); }}""", timeout=10000)
    assert "again" in held and held["again"] - held["answered"] < 2.0, held
