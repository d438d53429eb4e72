"""The dashboard in the browser: a page on a console's dashboard (recording every request and
aborting any beyond 127.0.0.1), the browser tests' token, and the console's state between tests."""
from __future__ import annotations

import json
import math
import time
from urllib.parse import urlsplit

import httpx
from websockets.sync.client import connect

from support import REPO
from support.browser import LOOPBACK_HOSTS, LoopbackContext

ARTIFACTS = REPO / "test-artifacts"
TOKEN = "browser-test-token-5f1e2d3c4b5a6978"


def auth() -> dict:
    return {"Authorization": f"Bearer {TOKEN}"}


def ensure_idle(base: str) -> None:
    """Leave the console idle or done with the configured thresholds, whatever an earlier test
    left (halted → reset)."""
    state = httpx.get(f"{base}/api/state").json()["state"]
    if state in ("initial_test", "homing", "running", "parking", "moving", "holding", "streaming"):
        httpx.post(f"{base}/api/halt")
        state = "halted"
    # The thresholds first: a platform resting above a lowered threshold would halt again at once.
    safety = httpx.get(f"{base}/api/config").json()["safety"]
    defaults = {"cond_halt": safety["cond_halt"], "cond_rate_warn": safety["cond_rate_warn"]}
    assert httpx.put(f"{base}/api/safety/threshold", json=defaults, headers=auth()).json() == defaults
    if state == "halted":
        assert httpx.post(f"{base}/api/halt/reset", headers=auth()).status_code == 200
    assert httpx.get(f"{base}/api/state").json()["state"] in ("idle", "done", "parked")
    acknowledge_alarms(base)


def acknowledge_alarms(base: str) -> None:
    """Acknowledge every alarm an earlier test left standing (the server holds them for every
    page): until two reads a moment apart find none unacknowledged, within a deadline."""
    deadline = time.monotonic() + 3.0
    quiet = 0
    while quiet < 2 and time.monotonic() < deadline:
        open_ = [a for a in httpx.get(f"{base}/api/alarms").json() if a["acknowledged_by"] is None]
        for alarm in open_:
            assert httpx.post(f"{base}/api/alarms/{alarm['id']}/ack", headers=auth()).status_code == 200
        quiet = 0 if open_ else quiet + 1
        time.sleep(0.1)


class Page(LoopbackContext):
    """A fresh browser context on the dashboard that records every request it attempts and
    aborts any that would leave 127.0.0.1."""

    def __init__(self, browser, base: str, token: str | None):
        super().__init__(browser, {"width": 1680, "height": 1250})
        self.websockets: list[str] = []
        if token is not None:
            # The dashboard's own frame only (not the 3D view's frame, another site without it).
            self.context.add_init_script(
                f"if (window === window.top) localStorage.setItem('stewart-console.token', {json.dumps(token)})")
        self.page = self.open_page()
        self.page.on("websocket", lambda ws: self.websockets.append(ws.url))
        self.page.goto(base + "/")

    def banner_state(self) -> str:
        return self.page.get_attribute("[data-testid=banner]", "data-state")

    def wait_state(self, *states: str, timeout_ms: float = 15000) -> str:
        self.page.wait_for_function(
            "states => states.includes(document.getElementById('banner').dataset.state)",
            arg=list(states), timeout=timeout_ms)
        return self.banner_state()

    def screenshot(self, name: str, full_page: bool = True) -> None:
        ARTIFACTS.mkdir(exist_ok=True)
        self.page.evaluate("window.scrollTo(0, 0)")   # the sticky banner at the top of the picture
        self.page.screenshot(path=str(ARTIFACTS / f"dashboard-{name}.png"), full_page=full_page)

    def close(self) -> None:
        """Asserts what every test needs: no script error, nothing beyond loopback attempted."""
        try:
            assert self.errors == [], f"script errors in the page: {self.errors}"
            assert self.blocked == [], f"requests beyond loopback were attempted: {self.blocked}"
            for url in self.requested + self.websockets:
                assert urlsplit(url).hostname in LOOPBACK_HOSTS, url
        finally:
            super().close()


def choose_preset(page, preset: str) -> dict:
    """Choose a preset in the run strip; its safety report (the page uploads the preset the first
    time, and re-checks the stored copy after that)."""
    def is_check(r):
        return r.request.method == "POST" and (r.url.endswith("/api/trajectories") or r.url.endswith("/api/safety/check"))
    with page.expect_response(is_check, timeout=30000) as answer:
        page.select_option("[data-testid=preset-select]", preset)
    body = answer.value.json()
    assert answer.value.status in (200, 201), body
    return body["check"] if "check" in body else body


def install_halt_probe(page) -> None:
    """Time the press (the pointer's, or a click with none) and the banner's change to halted in
    the page (performance.now(), ms)."""
    page.evaluate("""() => {
        const probe = window.__haltProbe = {};
        const banner = document.getElementById('banner');
        const btn = document.getElementById('halt-btn');
        for (const kind of ['pointerdown', 'click']) btn.addEventListener(
            kind, () => { if (probe.click === undefined) probe.click = performance.now(); }, {capture: true});
        window.addEventListener('keydown', (ev) => {
            if (ev.key === 'F9' && probe.click === undefined) probe.click = performance.now();
        }, {capture: true});
        new MutationObserver(() => {
            if (banner.dataset.state === 'halted' && probe.banner === undefined) probe.banner = performance.now();
        }).observe(banner, {attributes: true, attributeFilter: ['data-state']});
    }""")


def halt_latency_ms(page) -> float:
    page.wait_for_function("window.__haltProbe.banner !== undefined", timeout=5000)
    probe = page.evaluate("window.__haltProbe")
    return probe["banner"] - probe["click"]


def sine_stream(ws_url: str, pose: dict, stop, errors: list, rate_hz: float = 60.0) -> None:
    """Stream small sines (0.5 cm, 0.3°, 0.3 Hz) about ``pose`` to ``/ws/stream`` at ``rate_hz``
    until ``stop`` is set; an exception is appended to ``errors`` (run it in a thread)."""
    try:
        with connect(ws_url, open_timeout=10) as ws:
            ws.send(json.dumps({"token": TOKEN}))
            t0, n = time.monotonic(), 0
            while not stop.is_set():
                wait = t0 + n / rate_hz - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                s = math.sin(2 * math.pi * 0.3 * n / rate_hz)
                ws.send(json.dumps({"pose": {k: v + (0.5 if k in ("x", "y", "z") else 0.3) * s
                                             for k, v in pose.items()}}))
                n += 1
    except Exception as exc:  # noqa: BLE001 - reported by the caller
        errors.append(repr(exc))
