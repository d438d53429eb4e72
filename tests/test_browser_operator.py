"""The dashboard as an operator of a motion platform uses it, in Debian's Chromium driven by
Playwright, against real `stewart-console serve` processes on loopback.

What is shown here: the server killed while the page is open gives a lost-connection alarm
within 1 s and every live value greyed with its age, and a HALT pressed then shows "HALT NOT
CONFIRMED — USE THE HARDWARE E-STOP" for as long as it is not acknowledged (>= 10 s here); a halt
during a run is a latched alarm with its time, trajectory time, cause and next step that stays in
the alarm list after the reset; lowering the halt threshold mid-run asks first (Esc cancels) and
says when the platform would halt; a gain of 18 V/cm is refused in the page with the range; the
layout fits 1366x768 and 1024x768 without horizontal scroll; idle at park on the realistic plant
(LVDT noise) no link cell is amber or red; the safety report explains itself. Screenshots go to
test-artifacts/ for review.
"""
from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import httpx
import pytest

from support.console import serve
from support.dashboard import ARTIFACTS, TOKEN, Page, auth as _auth, choose_preset as _choose_preset  # noqa: F401
from support.dashboard import ensure_idle as _ensure_idle
from support.timing import within
from support.wait import hold_for, wait_until

pytestmark = pytest.mark.browser

UNCONFIRMED_HOLD_S = 10.5     # "HALT NOT CONFIRMED" must stay at least 10 s until acknowledged
LOST_ALARM_LIMIT_MS = 1000.0  # a lost connection is an alarm within 1 s


def _serve(data: Path, plant: str):
    """A console on loopback in a session of its own (a test kills it): (base URL, process)."""
    return serve(data, plant, TOKEN, new_session=True)


@pytest.fixture(scope="module")
def operator_console(tmp_path_factory):
    """The realistic plant (LVDT noise, valve lag): what colours at rest must withstand."""
    with _serve(tmp_path_factory.mktemp("operator-console"), "realistic") as (base, _):
        yield base


@pytest.fixture
def dashboard(browser, operator_console):
    _ensure_idle(operator_console)
    pages: list[Page] = []

    def open_page(width: int = 1366, height: int = 768, token: str | None = TOKEN) -> Page:
        p = Page(browser, operator_console, token)
        p.page.set_viewport_size({"width": width, "height": height})
        pages.append(p)
        return p

    yield open_page
    for p in pages:
        p.close()


def _shot(page, name: str, full_page: bool = False) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(ARTIFACTS / f"operator-{name}.png"), full_page=full_page)


def _wait_frames(page, n: int = 10) -> None:
    page.wait_for_function("n => window.dashboard.frames >= n", arg=n, timeout=15000)


def _in_viewport(page, selector: str) -> dict:
    box = page.locator(selector).bounding_box()
    assert box is not None, selector
    size = page.viewport_size
    assert box["x"] >= 0 and box["y"] >= 0, (selector, box)
    assert box["x"] + box["width"] <= size["width"] + 0.5, (selector, box, size)
    assert box["y"] + box["height"] <= size["height"] + 0.5, (selector, box, size)
    return box


def test_connection_lost_alarm_then_unconfirmed_halt_stays(browser, tmp_path, host_noise):
    """The server killed with the page open: a lost-connection alarm within 1 s, every value
    greyed with its age; HALT then cannot be confirmed and says so, loudest, until acknowledged."""
    with _serve(tmp_path, "ideal") as (base, proc):
        d = Page(browser, base, TOKEN)
        try:
            page = d.page
            page.set_viewport_size({"width": 1366, "height": 768})
            d.wait_state("idle", "done", "parked")
            _wait_frames(page, 15)
            assert not page.evaluate("window.dashboard.stale")

            killed_at = page.evaluate("Date.now()")
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
            page.wait_for_selector("[data-testid=alarm-bar][data-kind=connection]", timeout=5000)
            alarm = next(a for a in page.evaluate("window.dashboard.alarms") if a["kind"] == "connection")
            delay_ms = alarm["raisedAt"] - killed_at
            print(f"server killed -> lost-connection alarm in the page: {delay_ms:.0f} ms; {host_noise.summary()}")
            assert within(delay_ms / 1e3, LOST_ALARM_LIMIT_MS / 1e3, host_noise), delay_ms
            assert "lost" in page.inner_text("[data-testid=alarm-bar-text]").lower()

            # Stale: greyed with the age; the banner says there is no connection.
            page.wait_for_function("document.body.classList.contains('stale')", timeout=2000)
            age = wait_until(lambda: re.search(r"NOT LIVE — values [1-9]\d*(\.\d)? s old",
                                               page.inner_text("[data-testid=links-age]")), timeout=10,
                             what="the age of the values shown (at least 1 s old)",
                             detail=lambda: page.inner_text("[data-testid=links-age]")).group(0)
            grey = page.eval_on_selector("[data-testid=links-table] td[data-col=length]", "n => getComputedStyle(n).color")
            assert grey == "rgb(107, 114, 128)", grey
            d.wait_state("unknown", timeout_ms=5000)
            assert "last known: IDLE" in page.inner_text("[data-testid=state-phase]")
            _shot(page, "connection-lost")

            # HALT now: nothing confirms it.
            page.keyboard.press("F9")
            box = page.wait_for_selector("[data-testid=halt-unconfirmed]", state="visible", timeout=8000)
            assert "HALT NOT CONFIRMED — USE THE HARDWARE E-STOP" in box.inner_text()
            t_shown = time.monotonic()
            _shot(page, "halt-not-confirmed")
            while time.monotonic() - t_shown < UNCONFIRMED_HOLD_S:
                assert page.locator("[data-testid=halt-unconfirmed]").is_visible()
                assert page.get_attribute("[data-testid=alarm-bar]", "data-level") == "critical"
                time.sleep(0.5)
            # The page kept trying to send it.
            assert len(page.evaluate("window.dashboard.haltTimings")) >= 3

            page.click("[data-testid=halt-unconfirmed-ack]")
            page.wait_for_selector("[data-testid=halt-unconfirmed]", state="hidden", timeout=2000)
            kinds = {(a["kind"], a["acked"]) for a in page.evaluate("window.dashboard.alarms")}
            assert ("halt_unconfirmed", True) in kinds and ("connection", False) in kinds
            assert page.locator("[data-testid=alarm-list] tr[data-kind=halt_unconfirmed]").count() == 1
        finally:
            d.context.close()


# Timing: the threshold is changed while the run is still running, at a trajectory time the
# page reads; beside other tests a starved page reaches that step after the run has ended.
@pytest.mark.timing
def test_halt_mid_run_is_a_latched_alarm_and_threshold_asks_first(dashboard, operator_console, tmp_path):
    """Gain 18 V/cm refused in the page with the range; during a run, a lower halt threshold asks
    first (Esc cancels, nothing changes) saying when the platform would halt; confirmed, the run
    halts there: a latched alarm with time, t, cause and next step, kept after the reset."""
    d = dashboard()
    page = d.page
    posts: list[str] = []
    page.on("request", lambda r: posts.append(r.url) if r.method == "POST" else None)
    d.wait_state("idle", "done", "parked")
    _wait_frames(page)
    # A slow rise, z 65 -> 95 cm in 12 s (cond(D) grows with z), long enough for the steps below
    # on a loaded machine.
    rise = tmp_path / "slow-rise.json"
    rise.write_text(json.dumps({"name": "slow-rise", "samples": [
        {"t": t, "x": 0, "y": 0, "z": z, "alpha": 0, "beta": 0, "gamma": 0} for t, z in ((0, 65), (12, 95), (14, 95))]}))
    with page.expect_response(lambda r: r.url.endswith("/api/trajectories") and r.request.method == "POST") as up:
        page.set_input_files("[data-testid=file-input]", str(rise))
    check = up.value.json()["check"]
    assert check["ok"] is True
    page.wait_for_selector("[data-testid=safety-summary][data-ok=true]", timeout=20000)

    # A slip of the finger: 18 instead of 1.8.
    page.fill("[data-testid=gain-input]", "18")
    page.click("[data-testid=run-btn]")
    msg = page.inner_text("[data-testid=run-msg]")
    assert "18 V/cm refused" in msg and "between 0.18 and 9 V/cm" in msg, msg
    assert not any(u.endswith("/api/runs") for u in posts)
    assert httpx.get(f"{operator_console}/api/state").json()["state"] in ("idle", "done")

    page.fill("[data-testid=gain-input]", "1.8")
    page.click("[data-testid=run-btn]")
    d.wait_state("running", timeout_ms=30000)
    page.wait_for_function("window.dashboard.lastFrame.t > 0.3", timeout=10000)
    assert "slow-rise: t =" in page.inner_text("[data-testid=state-phase]")

    # A threshold below the trajectory's worst cond(D) (at t = 12 s), passed at t ≈ 11 s: asks first.
    threshold = round(next(s["cond"] for s in check["samples"] if s["t"] >= 11.0), 1)
    expected = next(s["t"] for s in check["samples"] if s["cond"] > threshold)
    page.fill("[data-testid=cond-halt-input]", str(threshold))
    page.click("[data-testid=threshold-apply]")
    body = page.wait_for_selector("[data-testid=confirm-body]", state="visible", timeout=3000).inner_text()
    m = re.search(r"halt at t ≈ ([\d.]+) s, in about ([\d.]+) s", body)
    assert m, body
    assert float(m.group(1)) == pytest.approx(expected, abs=0.02)
    _shot(page, "threshold-confirm")
    page.keyboard.press("Escape")
    page.wait_for_selector("[data-testid=confirm-dialog]", state="hidden", timeout=2000)
    assert httpx.get(f"{operator_console}/api/safety/threshold").json()["cond_halt"] == 1000
    assert httpx.get(f"{operator_console}/api/state").json()["state"] == "running"
    assert "Not applied" in page.inner_text("[data-testid=threshold-msg]")

    page.fill("[data-testid=cond-halt-input]", str(threshold))
    page.click("[data-testid=threshold-apply]")
    t_confirm = page.evaluate("window.dashboard.lastFrame.t")
    page.click("[data-testid=threshold-confirm]")
    d.wait_state("halted", timeout_ms=15000)
    state = httpx.get(f"{operator_console}/api/state").json()
    assert state["state"] == "halted" and "cond(D)" in state["halt_reason"]

    # The alarm: latched, with time, trajectory t, cause in words, the values and the next step.
    page.wait_for_selector("[data-testid=alarm-bar][data-kind=fault]", timeout=5000)
    alarm = next(a for a in page.evaluate("window.dashboard.alarms") if a["kind"] == "fault")
    # Halted where the page said (or at once, had the run already passed that point when the
    # change reached the console).
    if t_confirm < expected - 0.5:
        assert alarm["t"] == pytest.approx(expected, abs=0.15), (alarm, expected, t_confirm)
    else:
        assert expected - 0.15 <= alarm["t"] and t_confirm - 0.15 <= alarm["t"] <= t_confirm + 3.0, (alarm, expected, t_confirm)
    assert "singular pose" in alarm["cause"] and "cond(D)" in alarm["values"] and alarm["next"]
    bar = page.inner_text("[data-testid=alarm-bar-text]")
    assert re.match(r"\d\d:\d\d:\d\d · t = \d+\.\d\d s · ", bar) and "Next:" in bar, bar
    assert page.inner_text("[data-testid=state-t]") == f"t = {alarm['t']:.2f} s at the halt"
    _shot(page, "halted-alarm")

    # Reset: the platform rests where it halted, above the lowered threshold: the reset dialog
    # says so; with the threshold back at 1000 the console is idle, and the alarm stays
    # (unacknowledged) in the bar and the list.
    before = page.evaluate("window.dashboard.lastFrame")
    page.click("[data-testid=reset-btn]")
    body = page.wait_for_selector("[data-testid=confirm-body]", state="visible").inner_text()
    after = page.evaluate("window.dashboard.lastFrame")
    # Where the platform settled after the halt decides (the frame at the click): above the
    # lowered threshold the dialog warns that a reset halts again at once; below it, it must not.
    # The platform halted as cond(D) crossed the threshold, so it may still cross it back while
    # settling: the claim is checked when the frames before and after the click agree.
    above = {f["cond"] > f["cond_halt"] for f in (before, after)}
    if len(above) == 1:
        assert ("will halt again" in body) == above.pop(), (body, before["cond"], after["cond"], after["cond_halt"])
    page.keyboard.press("Escape")
    page.fill("[data-testid=cond-halt-input]", "1000")
    page.click("[data-testid=threshold-apply]")
    page.wait_for_selector("[data-testid=threshold-msg].ok")
    assert httpx.get(f"{operator_console}/api/safety/threshold").json()["cond_halt"] == 1000
    page.wait_for_function("window.dashboard.lastFrame.cond_halt === 1000", timeout=5000)
    page.click("[data-testid=reset-btn]")
    assert "will halt again" not in page.wait_for_selector("[data-testid=confirm-body]", state="visible").inner_text()
    page.click("[data-testid=reset-yes]")
    d.wait_state("idle", timeout_ms=5000)
    row = page.locator(f"[data-testid=alarm-list] tr[data-alarm='{alarm['id']}']")
    assert row.count() == 1 and row.get_attribute("data-acked") == "false"
    cells = [c.inner_text() for c in row.locator("td").all()]
    assert re.match(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d", cells[0]) and cells[1] == f"{alarm['t']:.2f}"
    assert "singular pose" in cells[2] and cells[4] == alarm["next"]
    assert page.get_attribute("[data-testid=alarm-bar]", "data-kind") == "fault", page.evaluate("window.dashboard.alarms")
    alarms = page.evaluate("window.dashboard.alarms")
    assert alarm["id"] in [a["id"] for a in alarms] and {a["kind"] for a in alarms} == {"fault"}, alarms
    hold_for(lambda: httpx.get(f"{operator_console}/api/state").json()["state"] == "idle", 1.0,
             what="idle while the alarm stands")
    # The bar acknowledges its top alarm; acknowledge until this one is (another latched alarm of
    # the same halt, if any, comes first or after it).
    acked = f"document.querySelector(\"tr[data-alarm='{alarm['id']}']\").dataset.acked === 'true'"
    for _ in range(5):
        if page.evaluate(acked) or not page.is_visible("[data-testid=alarm-bar-ack]"):
            break
        top = page.get_attribute("[data-testid=alarm-bar-ack]", "data-alarm")
        page.click("[data-testid=alarm-bar-ack]")
        # The click's outcome before the next look (on a loaded machine the bar may still show the
        # alarm just acknowledged, then hide while a second click waits for it): this alarm
        # acknowledged, or the bar on another alarm, or no bar.
        page.wait_for_function(f"top => {{ const b = document.getElementById('alarm-bar-ack'); return {acked}"
                               " || !b || b.offsetParent === null || b.dataset.alarm !== top; }",
                               arg=top, timeout=10000)
    page.wait_for_function(acked, timeout=5000)
    assert page.get_attribute("[data-testid=alarm-bar]", "data-level") == "none"
    assert row.count() == 1
    # The run's history row: the trajectory's name, and a re-run loads it back into the run strip.
    run_id = state["run_id"]
    hist = page.locator(f"[data-testid=runs-table] tr[data-run='{run_id}']")
    page.wait_for_selector(f"[data-testid=runs-table] tr[data-run='{run_id}']", timeout=10000)
    assert "slow-rise" in hist.inner_text() and "halted" in hist.inner_text()
    hist.locator("button[data-rerun]").click()
    page.wait_for_function("document.querySelector('[data-testid=run-msg]').textContent.includes('re-run')", timeout=10000)
    page.wait_for_selector("[data-testid=safety-summary][data-ok=true]", timeout=20000)
    assert page.input_value("[data-testid=gain-input]") == "1.8"
    assert page.locator("[data-testid=run-btn]").is_enabled()
    # The console's journal is listed, or its absence said plainly.
    note = page.inner_text("[data-testid=journal-note]")
    events = httpx.get(f"{operator_console}/api/events")
    if events.status_code == 404:
        assert "404" in note
    else:
        page.wait_for_function("document.querySelectorAll('[data-testid=journal] tbody tr').length > 0", timeout=10000)
    _shot(page, "alarm-list-after-reset", full_page=True)


@pytest.mark.parametrize("width,height", [(1366, 768), (1024, 768), (1920, 1080)])
def test_layout_fits_the_screen(dashboard, width, height):
    """No horizontal scroll; HALT and Run in view; at 1366x768 (and larger) four live charts too;
    the state word >= 48 px, the values >= 14 px."""
    d = dashboard(width, height)
    page = d.page
    d.wait_state("idle", "done", "parked")
    _wait_frames(page)
    _choose_preset(page, "experiment1")
    page.wait_for_selector("[data-testid=safety-summary][data-ok=true]", timeout=20000)
    page.evaluate("window.scrollTo(0, 0)")
    page.wait_for_function("window.scrollY === 0", timeout=5000)
    scroll_width = page.evaluate("document.documentElement.scrollWidth")
    print(f"{width}x{height}: scrollWidth {scroll_width}")
    assert scroll_width <= width
    _in_viewport(page, "[data-testid=halt-btn]")
    _in_viewport(page, "[data-testid=run-btn]")
    if width >= 1366:
        for chart in ("chart-xi", "chart-u", "chart-cond", "chart-err"):
            _in_viewport(page, f"[data-testid={chart}]")
    assert page.eval_on_selector("[data-testid=state-label]", "n => parseFloat(getComputedStyle(n).fontSize)") >= 48
    sizes = page.eval_on_selector_all(
        ".links td, #pose-table td, .alarm-bar-text, #safety-summary, .hint, .msg, .mode-badge",
        "ns => ns.map(n => parseFloat(getComputedStyle(n).fontSize))")
    assert min(sizes) >= 14, sizes
    assert page.inner_text("[data-testid=mode-badge]").startswith("SIMULATOR")
    assert "F9" in page.inner_text("[data-testid=halt-btn]")
    _shot(page, f"layout-{width}x{height}")


_CONTRAST = """sels => {
    const lum = (c) => { const [r, g, b] = c.match(/[\\d.]+/g).slice(0, 3).map(Number).map(v => {
        v /= 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; });
        return 0.2126 * r + 0.7152 * g + 0.0722 * b; };
    const bg = (n) => { for (; n; n = n.parentElement) { const c = getComputedStyle(n).backgroundColor;
        if (c && !/rgba\\(.*, 0\\)$/.test(c) && c !== 'transparent') return c; } return 'rgb(255, 255, 255)'; };
    return sels.flatMap(s => [...document.querySelectorAll(s)].slice(0, 3).map(n => {
        const a = lum(getComputedStyle(n).color), b = lum(bg(n));
        return [s, (Math.max(a, b) + 0.05) / (Math.min(a, b) + 0.05)]; }));
}"""


def _to_park(base: str) -> None:
    """Bring the platform to the park pose [0, 0, 65, 0, 0, 0] and leave it at rest, valves zero:
    POST /api/park where the console has it, else a run that stays at that pose."""
    pose = httpx.get(f"{base}/api/state").json()["pose"]
    if pose and abs(pose["z"] - 65) < 0.3 and abs(pose["x"]) < 0.3 and abs(pose["y"]) < 0.3:
        return
    parked = httpx.post(f"{base}/api/park", headers=_auth())
    if parked.status_code in (200, 201, 202):
        want = ("parked",)
    else:
        park = {"name": "stay-at-park", "samples": [
            {"t": 0, "x": 0, "y": 0, "z": 65, "alpha": 0, "beta": 0, "gamma": 0},
            {"t": 0.5, "x": 0, "y": 0, "z": 65, "alpha": 0, "beta": 0, "gamma": 0}]}
        traj = httpx.post(f"{base}/api/trajectories", json=park, headers=_auth()).json()["id"]
        started = httpx.post(f"{base}/api/runs", json={"trajectory_id": traj, "controller": "constant"}, headers=_auth())
        assert started.status_code == 201, started.text
        want = ("done",)
    deadline = time.monotonic() + 60
    while httpx.get(f"{base}/api/state").json()["state"] not in want:
        assert time.monotonic() < deadline, "the platform did not reach the park pose in 60 s"
        time.sleep(0.5)


def test_idle_at_park_no_amber_or_red_and_contrast(dashboard, operator_console):
    """At rest at the park pose on the realistic plant (LVDT noise): no link cell amber or red for
    several seconds; text contrast WCAG AA (4.5:1), amber and red cells included."""
    _to_park(operator_console)
    d = dashboard()
    page = d.page
    d.wait_state("idle", "done", "parked")
    _wait_frames(page, 30)
    pose = httpx.get(f"{operator_console}/api/state").json()["pose"]
    assert pose["z"] == pytest.approx(65, abs=0.5)   # at park
    for _ in range(12):
        flagged = page.eval_on_selector_all("[data-testid=links-table] td.warn, [data-testid=links-table] td.bad",
                                            "ns => ns.map(n => n.dataset.col + ':' + n.textContent)")
        assert flagged == [], flagged
        time.sleep(0.25)
    assert page.inner_text("[data-testid=links-table] tr[data-link='1'] td[data-col=length]") != "—"
    _shot(page, "idle-at-park")

    # Contrast of the text as shown, and of the amber and red cells (one of each added for the measure).
    page.evaluate("""() => { const row = document.querySelector('[data-testid=links-table] tbody tr');
        const w = document.createElement('td'); w.className = 'warn'; w.textContent = '9.50'; row.append(w);
        const b = document.createElement('td'); b.className = 'bad'; b.textContent = '10.00'; row.append(b); }""")
    ratios = page.evaluate(_CONTRAST, [".links td", ".links td.warn", ".links td.bad", ".hint", ".state-word",
                                       ".state-phase", ".alarm-bar-text", "#token-state", ".summary", "th", ".mode-badge"])
    low = [(s, round(r, 2)) for s, r in ratios if r < 4.5]
    assert not low, low


def test_safety_report_explains_itself(dashboard, tmp_path):
    """A too-fast move: every violation has its unit, an explanation readable without hover and
    a fix ("needs >= … s"); the closest-approach table names each limit with units and margins."""
    d = dashboard(1366, 900)
    page = d.page
    d.wait_state("idle", "done", "parked")
    too_fast = tmp_path / "too-fast.json"
    too_fast.write_text(json.dumps({"name": "too-fast", "samples": [
        {"t": 0, "x": 0, "y": 0, "z": 65, "alpha": 0, "beta": 0, "gamma": 0},
        {"t": 0.5, "x": 0, "y": 0, "z": 95, "alpha": 0, "beta": 0, "gamma": 0}]}))
    page.set_input_files("[data-testid=file-input]", str(too_fast))
    page.wait_for_selector("[data-testid=safety-summary][data-ok=false]", timeout=20000)
    rows = page.locator("[data-testid=violations] tbody tr[data-kind=speed]")
    assert rows.count() >= 1
    text = rows.first.inner_text()
    assert "cm/s" in text and "Fix:" in text and re.search(r"needs ≥ \d+(\.\d)? s", text), text
    closest = page.inner_text("[data-testid=closest-table]")
    for words in ("shortest link", "longest link", "push load margin", "pull load margin", "link speed", "cond(D)"):
        assert words in closest, closest
    assert "cm" in closest and "kgf" in closest and "%" in closest
    detail = page.inner_text("[data-testid=safety-detail]")
    assert "payload" in detail and "threshold 1000" in detail, detail
    page.locator("#safety-panel").scroll_into_view_if_needed()
    ARTIFACTS.mkdir(exist_ok=True)
    page.locator("#safety-panel").screenshot(path=str(ARTIFACTS / "operator-safety-report.png"))


# Timing: the second browser must show the acknowledgement within its wait.
@pytest.mark.timing
def test_an_alarm_acknowledged_in_one_browser_is_acknowledged_in_every_browser(dashboard, operator_console):
    """The server holds the alarms: a halt is one alarm on every page, acknowledged in one page it
    is acknowledged in the other, and a page opened later does not raise it again. The header
    names who is in control."""
    first, second = dashboard(), dashboard()
    for d in (first, second):
        d.page.wait_for_function("window.dashboard.frames > 3", timeout=15000)
    assert httpx.post(f"{operator_console}/api/halt").status_code == 200
    for d in (first, second):
        d.wait_state("halted", timeout_ms=5000)
        d.page.wait_for_selector("[data-testid=alarm-bar][data-kind=halt]", timeout=5000)
    ids = [next(a["id"] for a in d.page.evaluate("window.dashboard.alarms") if a["kind"] == "halt" and not a["acked"])
           for d in (first, second)]
    assert ids[0] == ids[1], ids
    alarm_id = ids[0]
    server = next(a for a in httpx.get(f"{operator_console}/api/alarms").json() if a["id"] == alarm_id)
    assert server["acknowledged_by"] is None and server["cleared"] is None
    assert "HALT" in first.page.inner_text("[data-testid=alarm-bar-text]")

    # Acknowledged in the first page (its row in the alarm list: a lost-connection alarm of a
    # loaded machine would come first in the bar): acknowledged in the second, by the token's
    # user, on the server.
    first.page.click(f"[data-testid=alarm-list] button[data-ack='{alarm_id}']")
    acked = f"document.querySelector(\"[data-testid=alarm-list] tr[data-alarm='{alarm_id}']\")?.dataset.acked === 'true'"
    unacked_halts = "window.dashboard.alarms.filter((a) => a.server && !a.acked).length"
    for d in (first, second):
        d.page.wait_for_function(acked, timeout=5000)
        d.page.wait_for_function(f"{unacked_halts} === 0", timeout=5000)
    server = next(a for a in httpx.get(f"{operator_console}/api/alarms").json() if a["id"] == alarm_id)
    assert server["acknowledged_by"] == "console"
    assert "by console" in second.page.locator(f"[data-testid=alarm-list] tr[data-alarm='{alarm_id}']").inner_text()

    # The reset: the holder named in every page's header; a page opened now raises nothing again.
    assert httpx.post(f"{operator_console}/api/halt/reset", headers=_auth()).status_code == 200
    for d in (first, second):
        d.page.wait_for_function("document.getElementById('control-holder').dataset.holder === 'console'", timeout=5000)
    assert first.page.inner_text("[data-testid=control-holder]") == "Control: you (console)"
    assert first.page.inner_text("[data-testid=token-state]") == "Single-user bench (loopback)"
    third = dashboard()
    third.page.wait_for_function("window.dashboard.frames > 3", timeout=15000)
    third.page.wait_for_function(acked, timeout=5000)
    assert third.page.evaluate(unacked_halts) == 0
    assert third.page.get_attribute("[data-testid=alarm-bar]", "data-kind") not in ("halt", "fault")
    _shot(third.page, "alarms-shared")
