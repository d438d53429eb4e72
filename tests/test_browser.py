"""The browser dashboard in Debian's Chromium, driven by Playwright, against a real
`stewart-console serve --plant ideal` on loopback.

What is shown here: the page loads; the paper's unbalanced payload is one click away; preset
Experiment 1 gets its safety report at once; a run starts and the charts move; HALT turns the
banner to halted at once (measured in the page: within HALT_BANNER_LIMIT_MS, a generous bound, plus
the worst host lateness a reference timer probe saw meanwhile; the 200 ms figure is measured by
bench/bench_banner.py) and the server is halted with
the valves at zero; a malformed upload names its line/sample and field and stores nothing; the
page is read-only without the token and HALT (button and its key, F9) still works; nothing is
fetched from beyond 127.0.0.1. Screenshots of the dashboard idle, running and halted are saved to
test-artifacts/ for review.
"""
from __future__ import annotations

import csv
import io
import json
import time
from urllib.parse import urlsplit

import httpx
import pytest

from support.dashboard import ARTIFACTS, TOKEN, Page, auth as _auth, choose_preset as _choose_preset  # noqa: F401
from support.dashboard import ensure_idle as _ensure_idle
from support.dashboard import halt_latency_ms as _halt_latency_ms, install_halt_probe as _install_halt_probe
from support.timing import NoiseProbe, within
from support.viewer_page import show_view
from support.wait import hold_for, wait_until

pytestmark = pytest.mark.browser

sync_api = pytest.importorskip("playwright.sync_api")

#: The banner says halted within this long of the click in a test: the functional claim on a
#: shared machine (five times the product's 200 ms), plus the worst host lateness seen. The
#: 200 ms figure is bench/bench_banner.py's to measure and print.
HALT_BANNER_LIMIT_MS = 1000.0
UNBALANCED_P1_CM = [52.623, 19.153, 0.0]   # paper: 150 kgf at P_1 = R_P [cos 20°, sin 20°, 0]


@pytest.fixture
def dashboard(browser, browser_console):
    _ensure_idle(browser_console)
    pages: list[Page] = []

    def open_page(token: str | None = TOKEN) -> Page:
        p = Page(browser, browser_console, token)
        pages.append(p)
        return p

    yield open_page
    for p in pages:
        p.close()


def test_experiment1_run_then_halt(dashboard, browser_console, host_noise):
    """Load, unbalanced payload, preset Experiment 1 with its safety report, a run whose
    charts move, HALT at once (the banner) with the server halted and the valves zero, then reset."""
    d = dashboard()
    page = d.page
    d.wait_state("idle", "done", "parked")
    page.wait_for_selector("[data-testid=token-state].rw")

    # The 3D view: drawn once scrolled into sight, from the view's URL under the loopback host's
    # other name (another site: a renderer process of its own); the console's viser page; paused
    # again for the rest.
    viewer_url = urlsplit(httpx.get(f"{browser_console}/api/viewer").json()["url"])
    page.locator("[data-testid=viewer-toggle]").wait_for(state="visible")
    assert page.locator("[data-testid=viewer-iframe]").count() == 0
    show_view(page)
    iframe = page.wait_for_selector("[data-testid=viewer-iframe]")
    src = urlsplit(iframe.get_attribute("src"))
    assert src.hostname == "localhost" and src.port == viewer_url.port
    viser = iframe.content_frame()
    viser.wait_for_load_state("load")
    assert viser.title() == "Viser"
    show_view(page, shown=False)
    page.wait_for_selector("[data-testid=viewer-iframe]", state="detached")
    d.screenshot("idle")

    # The paper's unbalanced payload, one click away.
    page.click("[data-testid=payload-unbalanced]")
    page.wait_for_selector("[data-testid=payload-msg].ok")
    masses = httpx.get(f"{browser_console}/api/payload").json()["masses"]
    assert len(masses) == 1 and masses[0]["weight_kgf"] == 150
    assert masses[0]["position_cm"] == pytest.approx(UNBALANCED_P1_CM, abs=1e-3)

    # Preset Experiment 1: uploaded on choosing it (or its stored copy re-checked), its safety
    # report shown at once.
    check = _choose_preset(page, "experiment1")
    assert check["ok"] is True
    page.wait_for_selector("[data-testid=safety-summary][data-ok=true]", timeout=20000)
    assert page.inner_text("[data-testid=safety-summary]").startswith("PASS")
    # The default τ of (49) for this trajectory and the paper's unbalanced payload: 0.1628 s.
    assert "0.1628 s" in page.inner_text("[data-testid=tau-default]")
    assert page.evaluate("window.dashboard.safetyChartPoints()") == len(check["samples"])
    assert page.locator("[data-testid=violations] tbody tr").count() == 0

    # Computed-force controller with the default τ of (49); Run is enabled only now.
    page.check("[data-testid=ctl-computed]")
    run_btn = page.locator("[data-testid=run-btn]")
    assert run_btn.is_enabled()
    with page.expect_response(lambda r: r.url.endswith("/api/runs") and r.request.method == "POST") as started:
        run_btn.click()
    assert started.value.status == 201
    run_id = started.value.json()["id"]
    page.wait_for_selector("[data-testid=run-msg].ok")
    d.wait_state("running", timeout_ms=20000)
    assert not run_btn.is_enabled()

    # The charts move: frames arrive at >= 20 Hz and the charts redraw with more points: 18
    # frames within 1 s (20 Hz less the sampling slack) plus the time the host took away.
    frames0 = page.evaluate("window.dashboard.frames")
    points0 = page.evaluate("window.dashboard.chartPoints()")
    redraws0 = page.evaluate("window.dashboard.chartRedraws()")
    with NoiseProbe() as probe:
        t0 = time.monotonic()
        wait_until(lambda: page.evaluate("window.dashboard.frames") - frames0 >= 18, timeout=10,
                   what="18 telemetry frames in the page", detail=lambda: page.evaluate("window.dashboard.frames"))
        elapsed = time.monotonic() - t0
    assert elapsed <= 1.0 + probe.stolen, f"18 frames took {elapsed:.2f} s; {probe.summary()}"
    wait_until(lambda: page.evaluate("window.dashboard.chartPoints()") > points0
               and page.evaluate("window.dashboard.chartRedraws()") > redraws0, timeout=5,
               what="the charts redrawn with more points")
    frame = page.evaluate("window.dashboard.lastFrame")
    assert frame["state"] == "running" and any(abs(u) > 0 for u in frame["u"])
    assert page.inner_text("[data-testid=links-table] tbody tr[data-link='6'] td[data-col=length]") != "—"
    d.screenshot("running", full_page=False)   # the live panels; quick, while the run lasts

    # HALT on the press, the button still held down: the banner at once, measured in the page.
    _install_halt_probe(page)
    halts0 = page.evaluate("window.stewartHalt.timings.length")
    page.hover("[data-testid=halt-btn]")
    page.mouse.down()
    latency = _halt_latency_ms(page)
    print(f"halt press -> banner halted: {latency:.1f} ms (in the page); {host_noise.summary()}")
    assert within(latency / 1e3, HALT_BANNER_LIMIT_MS / 1e3, host_noise), latency
    state = httpx.get(f"{browser_console}/api/state").json()
    assert state["state"] == "halted" and state["halt_reason"]
    page.mouse.up()   # the click that ends the press is the same halt, not sent again
    assert page.evaluate("window.stewartHalt.timings.length") == halts0 + 1
    page.wait_for_function("""() => { const f = window.dashboard.lastFrame;
        return f && f.state === 'halted' && f.u.every(v => v === 0); }""", timeout=3000)
    assert page.inner_text("[data-testid=state-reason]").strip("— ") == state["halt_reason"]
    page.wait_for_selector(f"[data-testid=runs-table] tr[data-run='{run_id}']", timeout=10000)
    d.screenshot("halted")

    # The run's log ends with the halt cycle, valves zero.
    rows = list(csv.DictReader(io.StringIO(httpx.get(f"{browser_console}/api/runs/{run_id}/log.csv").text)))
    assert rows and rows[-1]["state"] == "halted"
    assert all(float(rows[-1][f"u{i}_V"]) == 0.0 for i in range(1, 7))

    # Reset asks for confirmation, then the console is idle again.
    page.click("[data-testid=reset-btn]")
    page.wait_for_selector("[data-testid=reset-yes]", state="visible")
    assert httpx.get(f"{browser_console}/api/state").json()["state"] == "halted"
    page.click("[data-testid=reset-yes]")
    d.wait_state("idle", timeout_ms=5000)
    assert httpx.get(f"{browser_console}/api/state").json()["state"] == "idle"

    # The keyboard's Enter on the focused button (a click with no pointer press) halts too.
    page.focus("[data-testid=halt-btn]")
    page.keyboard.press("Enter")
    d.wait_state("halted", timeout_ms=5000)
    assert page.evaluate("window.stewartHalt.timings.length") == halts0 + 2
    assert httpx.post(f"{browser_console}/api/halt/reset", headers=_auth()).status_code == 200


def test_failing_check_lists_violations_and_blocks_run(dashboard, browser_console, tmp_path):
    """A trajectory faster than the valves (z 65 → 95 cm in 0.5 s: ~56 cm/s per link,
    the valves deliver ~37 at ±10 V) gets a FAIL report listing every violation the server
    sent, and Run stays disabled; a passing one (preset Experiment 1) enables it. The threshold
    editor sets what the loop uses."""
    d = dashboard()
    page = d.page
    d.wait_state("idle", "done", "parked")

    page.fill("[data-testid=cond-halt-input]", "1500")
    page.fill("[data-testid=cond-rate-input]", "400")
    page.click("[data-testid=threshold-apply]")
    page.wait_for_selector("[data-testid=threshold-msg].ok")
    assert httpx.get(f"{browser_console}/api/safety/threshold").json() == {"cond_halt": 1500, "cond_rate_warn": 400}

    too_fast = tmp_path / "too-fast.json"
    too_fast.write_text(json.dumps({"name": "too-fast", "samples": [
        {"t": 0, "x": 0, "y": 0, "z": 65, "alpha": 0, "beta": 0, "gamma": 0},
        {"t": 0.5, "x": 0, "y": 0, "z": 95, "alpha": 0, "beta": 0, "gamma": 0}]}))
    with page.expect_response(lambda r: r.url.endswith("/api/trajectories") and r.request.method == "POST") as up:
        page.set_input_files("[data-testid=file-input]", str(too_fast))
    assert up.value.status == 201
    check = up.value.json()["check"]
    assert check["ok"] is False
    kinds = {v["kind"] for v in check["violations"]}
    assert "speed" in kinds
    page.wait_for_selector("[data-testid=safety-summary][data-ok=false]")
    assert page.inner_text("[data-testid=safety-summary]").startswith("FAIL")
    rows = page.locator("[data-testid=violations] tbody tr")
    assert rows.count() == len(check["violations"])
    assert {rows.nth(n).get_attribute("data-kind") for n in range(rows.count())} == kinds
    assert page.locator("[data-testid=run-btn]").is_disabled()
    assert "failed its safety check" in page.get_attribute("[data-testid=run-btn]", "title")
    d.screenshot("check-failed")

    _choose_preset(page, "experiment1")
    page.wait_for_selector("[data-testid=safety-summary][data-ok=true]", timeout=20000)
    assert page.locator("[data-testid=violations] tbody tr").count() == 0
    assert page.locator("[data-testid=run-btn]").is_enabled()


def _stored_ids(base: str) -> set[str]:
    return {t["id"] for t in httpx.get(f"{base}/api/trajectories").json()}


def test_malformed_uploads_name_where_and_store_nothing(dashboard, browser_console, tmp_path):
    """A malformed file's error names the line (CSV) or sample (JSON) and the field, as
    the server's message, and nothing is stored."""
    d = dashboard()
    page = d.page
    d.wait_state("idle", "done", "parked")
    before = _stored_ids(browser_console)

    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("t,x,y,z,alpha,beta,gamma\n0,0,0,65,0,0,0\n0.5,0,abc,65,0,0,0\n1.0,0,0,66,0,0,0\n")
    page.set_input_files("[data-testid=file-input]", str(bad_csv))
    error = page.wait_for_selector("[data-testid=traj-error]:visible")
    text = error.inner_text()
    assert "line 3" in text and "y" in text, text
    assert page.locator("[data-testid=run-btn]").is_disabled()

    samples = [{"t": t, "x": 0, "y": 0, "z": 65 + t, "alpha": 0, "beta": 0, "gamma": 0} for t in (0, 1, 2)]
    samples[2]["z"] = "high"
    bad_json = tmp_path / "bad.json"
    bad_json.write_text(json.dumps({"name": "bad", "samples": samples}))
    page.set_input_files("[data-testid=file-input]", str(bad_json))
    page.wait_for_function("document.getElementById('traj-error').innerText.includes('sample 2')", timeout=5000)
    text = page.inner_text("[data-testid=traj-error]")
    assert "sample 2" in text and "z" in text, text

    assert _stored_ids(browser_console) == before
    assert page.locator("[data-testid=run-btn]").is_disabled()


def test_read_only_without_token_and_key_halts(dashboard, browser_console, tmp_path, host_noise):
    """Without the token the page is read-only (controls disabled, saying why) and HALT
    still works, here by its keyboard shortcut (F9; Esc only closes dialogs and does not halt)."""
    d = dashboard(token=None)
    page = d.page
    d.wait_state("idle", "done", "parked")
    assert "Read-only" in page.inner_text("[data-testid=token-state]")
    for testid in ("preset-submit", "payload-apply", "threshold-apply", "run-btn"):
        button = page.locator(f"[data-testid={testid}]")
        assert button.is_disabled(), testid
        assert "token" in (button.get_attribute("title") or ""), testid
    assert page.locator("[data-testid=file-input]").is_disabled()

    page.keyboard.press("Escape")
    hold_for(lambda: httpx.get(f"{browser_console}/api/state").json()["state"] in ("idle", "done"), 0.5,
             what="Escape halts nothing")

    _install_halt_probe(page)
    page.keyboard.press("F9")
    latency = _halt_latency_ms(page)
    print(f"F9 -> banner halted: {latency:.1f} ms (in the page); {host_noise.summary()}")
    assert within(latency / 1e3, HALT_BANNER_LIMIT_MS / 1e3, host_noise), latency
    assert httpx.get(f"{browser_console}/api/state").json()["state"] == "halted"
    assert page.locator("[data-testid=reset-btn]").is_disabled()
    assert httpx.post(f"{browser_console}/api/halt/reset").status_code == 401

    # A wrong token is refused by the server (401) and the page says so; nothing is stored.
    before = _stored_ids(browser_console)
    page.fill("[data-testid=token-input]", "not-the-token-0000000000")
    page.click("[data-testid=token-save]")
    small = tmp_path / "small.json"
    small.write_text(json.dumps({"name": "small", "samples": [
        {"t": 0, "x": 0, "y": 0, "z": 65, "alpha": 0, "beta": 0, "gamma": 0},
        {"t": 2, "x": 0, "y": 0, "z": 66, "alpha": 0, "beta": 0, "gamma": 0}]}))
    page.set_input_files("[data-testid=file-input]", str(small))
    page.wait_for_selector("[data-testid=token-state].bad")
    assert "401" in page.inner_text("[data-testid=traj-msg]")
    assert _stored_ids(browser_console) == before

    # Entering the token once enables control, kept in the browser.
    page.fill("[data-testid=token-input]", TOKEN)
    page.click("[data-testid=token-save]")
    page.wait_for_selector("[data-testid=token-state].rw")
    assert page.evaluate("localStorage.getItem('stewart-console.token')") == TOKEN
    assert page.locator("[data-testid=reset-btn]").is_enabled()


def test_experiment_from_the_page_shows_its_report_and_figures(dashboard, browser_console):
    """The dashboard ("the figures of an experiment report where one exists"): Experiment 1 on the ideal
    plant started from the run history computes (buttons disabled meanwhile) and its row shows the
    key figures, report.json and the logs, and the figures as thumbnails that load and open full
    size. Without the token the experiment buttons are disabled, saying why."""
    ro = dashboard(token=None).page
    ro.wait_for_selector("[data-testid=token-state].ro")
    for testid in ("exp-run-1-ideal", "exp-run-2-realistic"):
        button = ro.locator(f"[data-testid={testid}]")
        assert button.is_disabled() and "token" in (button.get_attribute("title") or ""), testid

    d = dashboard()
    page = d.page
    page.wait_for_selector("[data-testid=token-state].rw")
    button = page.locator("[data-testid=exp-run-1-ideal]")
    assert button.is_enabled()
    with page.expect_response(lambda r: r.url.endswith("/api/experiments") and r.request.method == "POST") as started:
        button.click()
    assert started.value.status == 202
    exp_id = started.value.json()["id"]
    row = f"[data-testid=experiments-table] tr[data-experiment='{exp_id}']"
    page.wait_for_selector(f"{row}[data-status=computing]", timeout=5000)
    assert button.is_disabled() and "computing" in (button.get_attribute("title") or "")

    page.wait_for_selector(f"{row}[data-status=done]", timeout=60000)
    page.wait_for_function("document.querySelector('[data-testid=exp-msg]').textContent.includes('done')",
                           timeout=5000)
    assert button.is_enabled()
    text = page.inner_text(row)
    assert "Experiment 1, ideal plant" in text and "spread max" in text and "ratio computed/constant" in text
    exp = httpx.get(f"{browser_console}/api/experiments/{exp_id}").json()
    assert f"{exp['report']['tau_s']:.4f}" in text
    links = {a.get_attribute("data-file"): a.get_attribute("href") for a in page.locator(f"{row} a[data-file]").all()}
    assert set(links) == {"report.json", "log_constant.csv", "log_computed_force.csv"}
    assert all(httpx.get(browser_console + href).status_code == 200 for href in links.values())

    thumbs = page.locator(f"{row} td.figures img")
    assert thumbs.count() == 3
    page.wait_for_function("""sel => [...document.querySelectorAll(sel)]
        .every(img => img.complete && img.naturalWidth > 0)""", arg=f"{row} td.figures img", timeout=10000)
    widths = page.eval_on_selector_all(f"{row} td.figures img", "imgs => imgs.map(i => i.naturalWidth)")
    assert all(w > 300 for w in widths), widths   # the full figures (~800-1100 px wide), shown small
    shown = page.eval_on_selector_all(f"{row} td.figures img", "imgs => imgs.map(i => i.getBoundingClientRect().width)")
    assert all(w >= 280 for w in shown), shown    # at a readable size, each with its caption
    captions = page.eval_on_selector_all(f"{row} td.figures figcaption", "cs => cs.map(c => c.textContent)")
    assert len(captions) == 3 and all(len(c) > 30 for c in captions), captions
    d.screenshot("experiment")

    src = thumbs.first.get_attribute("src")
    with page.context.expect_page() as popup:
        thumbs.first.click()
    full = popup.value
    full.wait_for_load_state()
    assert full.url == browser_console + src
    full.close()
