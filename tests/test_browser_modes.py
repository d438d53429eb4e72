"""The dashboard's operating modes in Debian's Chromium, driven by Playwright, against a real
`stewart-console serve --plant ideal` on loopback.

What is shown here: Engage brings the platform to holding at the neutral pose and the banner says
so; a target entered in the move panel is reached (the link lengths of GET /api/state's pose within
0.1 cm of the target's) and held; the page's inverse kinematics (the envelope beside the fields)
agrees with the core's; a target past the stroke shows the console's 422 with every violation
and its unit, and nothing moves; Park ends parked; while a test streams poses over WS /ws/stream
at 60 Hz the stream status shows the source, the rate and the counts, and "held" once the
targets stop; Park, Engage and Move are disabled with their reason in words where the state or
a missing token does not allow them; at 1366x768 the page does not scroll sideways with the new
panel. Screenshots go to test-artifacts/ for review.
"""
from __future__ import annotations

import json
import math
import threading
import time

import httpx
import numpy as np
import pytest

from control_core.config import load_config
from control_core.model.kinematics import Geometry, inverse_kinematics

from support.dashboard import ARTIFACTS, TOKEN, Page, auth as _auth  # noqa: F401
from support.wait import hold_for, wait_until

pytestmark = pytest.mark.browser

ws_client = pytest.importorskip("websockets.sync.client")

POSE_KEYS = ("x", "y", "z", "alpha", "beta", "gamma")
LENGTH_TOL = 0.1          # cm: the target reached, in link length
STREAM_HZ = 60.0
STREAM_S = 3.0
MOTION_TIMEOUT_MS = 60000  # a move of ~30 cm at the velocity limits takes a few seconds; margin for load


def _state(base: str) -> dict:
    return httpx.get(f"{base}/api/state", timeout=5).json()


def _motion(base: str, timeout: float = 5.0) -> dict | None:
    """The motion status of the first telemetry frame that has one (None within ``timeout`` s)."""
    with ws_client.connect(base.replace("http", "ws") + "/ws/telemetry", open_timeout=5) as ws:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            frame = json.loads(ws.recv(timeout=5))
            if frame.get("motion"):
                return frame["motion"]
    return None


def _ready(base: str) -> str:
    """Leave the console in a state where the mode commands are allowed (idle, done, parked,
    holding), whatever an earlier test left."""
    s = _state(base)["state"]
    if s == "streaming":
        httpx.post(f"{base}/api/stream/stop", headers=_auth())
    elif s in ("initial_test", "homing", "running"):
        httpx.post(f"{base}/api/halt")
    s = _state(base)["state"]
    if s == "halted":
        assert httpx.post(f"{base}/api/halt/reset", headers=_auth()).status_code == 200
    deadline = time.monotonic() + 60
    while _state(base)["state"] in ("parking", "moving") and time.monotonic() < deadline:
        time.sleep(0.2)
    s = _state(base)["state"]
    assert s in ("idle", "done", "parked", "holding"), s
    return s


@pytest.fixture
def modes(browser, browser_console):
    _ready(browser_console)
    pages: list[Page] = []

    def open_page(token: str | None = TOKEN) -> Page:
        p = Page(browser, browser_console, token)
        p.page.set_viewport_size({"width": 1366, "height": 768})
        pages.append(p)
        return p

    yield open_page
    for p in pages:
        p.close()


def _shot(page, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(ARTIFACTS / f"modes-{name}.png"))


def _no_side_scroll(page) -> None:
    assert page.evaluate("document.documentElement.scrollWidth") <= 1366


def _wait_frames(page, n: int = 5) -> None:
    page.wait_for_function("n => window.dashboard.frames >= n", arg=n, timeout=15000)


GEOM = Geometry.from_config(load_config())


def _lengths(pose: dict) -> np.ndarray:
    q = [pose[k] if k in ("x", "y", "z") else math.radians(pose[k]) for k in POSE_KEYS]
    return inverse_kinematics(GEOM, np.array(q))


def _length_error(pose: dict, target: dict) -> float:
    """The largest difference of the six link lengths, cm."""
    return float(np.max(np.abs(_lengths(pose) - _lengths(target))))


def _wait_pose(base: str, target: dict, state: str, timeout_s: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout_s
    s = _state(base)
    while time.monotonic() < deadline:
        s = _state(base)
        if s["state"] == state and s["pose"] and _length_error(s["pose"], target) <= LENGTH_TOL:
            return s
        time.sleep(0.2)
    pytest.fail(f"not {state} within {LENGTH_TOL} cm in link length of {target} in {timeout_s} s: {s}")


def _enter_target(page, target: dict, speed: float) -> None:
    for k in POSE_KEYS:
        page.fill(f"[data-testid=move-{k}]", str(target[k]))
    page.fill("[data-testid=move-speed]", str(speed))


def _engage(d: Page, base: str) -> None:
    page = d.page
    page.wait_for_function("!document.getElementById('engage-btn').disabled", timeout=15000)
    page.click("[data-testid=engage-btn]")
    d.wait_state("holding", timeout_ms=MOTION_TIMEOUT_MS)
    page.wait_for_function("document.getElementById('state-phase').textContent.includes('at the neutral pose')",
                           timeout=10000)
    neutral = httpx.get(f"{base}/api/config").json()["motion"]["neutral_pose"]
    _wait_pose(base, dict(zip(POSE_KEYS, neutral)), "holding", timeout_s=30)


def test_engage_move_refused_move_and_park(modes, browser_console):
    d = modes()
    page = d.page
    _wait_frames(page)
    _no_side_scroll(page)

    # Engage: moving to the neutral pose, then holding there.
    _engage(d, browser_console)
    _no_side_scroll(page)
    _shot(page, "holding-neutral")
    assert page.locator("[data-testid=stream-start-btn]").is_enabled()

    # A move to a pose entered in the panel: reached within 0.1 cm / 0.1 deg and held.
    target = {"x": 2.0, "y": -1.5, "z": 90.0, "alpha": 1.0, "beta": -2.0, "gamma": 3.0}
    _enter_target(page, target, 1.0)
    page.wait_for_function("document.getElementById('move-verdict').dataset.level === 'ok'", timeout=5000)
    assert "inside" in page.inner_text("[data-testid=move-verdict]")
    with page.expect_response(lambda r: r.url.endswith("/api/move")) as answer:
        page.click("[data-testid=move-btn]")
    assert answer.value.status == 200, answer.value.text()
    reached = _wait_pose(browser_console, target, "holding")
    assert _length_error(reached["pose"], target) <= LENGTH_TOL
    # The page's inverse kinematics (its envelope verdict) is the core's.
    cfg = httpx.get(f"{browser_console}/api/config").json()
    page_lengths = page.evaluate("async ([t, g]) => (await import('/static/js/modes.js')).linkLengths(t, g)",
                                 [target, cfg["geometry"]])
    np.testing.assert_allclose(page_lengths, _lengths(target), atol=1e-9)
    d.wait_state("holding", timeout_ms=10000)
    # The banner names the held pose in numbers (not the neutral one).
    page.wait_for_function("document.getElementById('state-phase').textContent.includes('z 90.0 cm')", timeout=10000)

    # A target past the stroke: the page flags it, the console's 422 is shown with every
    # violation and its unit, and nothing moves.
    far = {**target, "z": 128.0}
    _enter_target(page, far, 1.0)
    page.wait_for_function("document.getElementById('move-verdict').dataset.level === 'bad'", timeout=5000)
    assert "outside" in page.inner_text("[data-testid=move-verdict]")
    with page.expect_response(lambda r: r.url.endswith("/api/move")) as answer:
        page.click("[data-testid=move-btn]")
    assert answer.value.status == 422
    violations = answer.value.json()["detail"]["violations"]
    assert violations
    box = page.locator("[data-testid=move-error]")
    box.wait_for(state="visible", timeout=5000)
    lines = box.locator(".violation").all_inner_texts()
    assert len(lines) == len(violations)
    for line, v in zip(lines, violations):
        assert f"link {v['link']} length" in line and " cm" in line and "limit" in line, line
        assert f"{v['value']:.2f} cm" in line and f"{v['limit']:.2f} cm" in line, line
    msg = page.inner_text("[data-testid=modes-msg]")
    assert "422" in msg and "Nothing moved" in msg
    hold_for(lambda: _state(browser_console)["state"] == "holding", 1.0, what="holding after the refused move")
    # Still holding the accepted target (it may still be settling onto it), nowhere near z = 128.
    after = wait_until(lambda: (s := _state(browser_console))["state"] == "holding"
                       and _length_error(s["pose"], target) <= 0.02 and s, timeout=10,
                       what="holding the accepted target within 0.02 cm", detail=lambda: _state(browser_console))
    assert after["state"] == "holding"
    _no_side_scroll(page)
    _shot(page, "move-refused")

    # A clumsy entry: an empty field is refused in the page, nothing sent.
    page.fill("[data-testid=move-z]", "")
    sent = []
    page.on("request", lambda r: sent.append(r.url) if r.url.endswith("/api/move") else None)
    page.click("[data-testid=move-btn]")
    assert "field z is empty" in page.inner_text("[data-testid=modes-msg]")
    assert sent == []

    # Park: parking with the seconds left, then parked.
    page.click("[data-testid=park-btn]")
    d.wait_state("parking", "parked", timeout_ms=10000)
    d.wait_state("parked", timeout_ms=MOTION_TIMEOUT_MS)
    park = httpx.get(f"{browser_console}/api/config").json()["motion"]["park_pose"]
    _wait_pose(browser_console, dict(zip(POSE_KEYS, park)), "parked", timeout_s=10)
    assert "at the park pose" in page.inner_text("[data-testid=state-phase]")
    # Streaming only from holding: Start stream disabled with the reason in words.
    assert not page.locator("[data-testid=stream-start-btn]").is_enabled()
    assert "starts from holding" in page.inner_text("[data-testid=stream-why]")
    _no_side_scroll(page)
    _shot(page, "parked")


def test_modes_read_only_without_token(modes):
    d = modes(token=None)
    page = d.page
    _wait_frames(page)
    for tid in ("park-btn", "engage-btn", "move-btn", "stream-start-btn", "stream-stop-btn"):
        assert not page.locator(f"[data-testid={tid}]").is_enabled(), tid
    assert "Read-only" in page.inner_text("[data-testid=modes-why]")


def _stream(ws_url: str, base_pose: dict, stop: threading.Event, sent: list) -> None:
    """Poses around base_pose over WS /ws/stream at STREAM_HZ for STREAM_S (a small sine in
    every DOF); the token first."""
    with ws_client.connect(ws_url, open_timeout=10) as ws:
        ws.send(json.dumps({"token": TOKEN}))
        t0 = time.monotonic()
        n = 0
        while not stop.is_set():
            t = n / STREAM_HZ
            if t > STREAM_S:
                break
            wait = t0 + t - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            s = math.sin(2 * math.pi * 0.5 * t)
            pose = {k: base_pose[k] + (0.5 * s if k in ("x", "y", "z") else 0.3 * s) for k in POSE_KEYS}
            ws.send(json.dumps({"pose": pose}))
            n += 1
        sent.append(n)


def test_stream_status_while_streaming(modes, browser_console):
    d = modes()
    page = d.page
    _wait_frames(page)
    if _state(browser_console)["state"] != "holding":
        _engage(d, browser_console)
    page.check("[data-testid=ctl-computed]")
    page.wait_for_function("!document.getElementById('stream-start-btn').disabled", timeout=10000)
    assert page.inner_text("[data-testid=stream-ctl]") == "computed force τ"
    assert page.is_checked("[data-testid=modes-ff]")         # feedforward on by default
    page.uncheck("[data-testid=modes-ff]")                   # this stream with the paper's law
    page.click("[data-testid=stream-start-btn]")
    d.wait_state("streaming", timeout_ms=10000)
    motion = _motion(browser_console, timeout=20.0)
    # The stream's motion status (or, on a host slow enough that no target came within
    # stream_park_s, the park after it, which keeps the stream's feedforward).
    assert motion is not None and motion["kind"] in ("stream", "park") and motion["feedforward"] is False, motion
    page.check("[data-testid=modes-ff]")
    assert page.locator("[data-testid=stream-stop-btn]").is_enabled()
    assert page.locator("[data-testid=park-btn]").is_disabled()
    assert "the console is streaming" in page.inner_text("[data-testid=modes-why]")

    base_pose = _state(browser_console)["pose"]
    stop, sent = threading.Event(), []
    sender = threading.Thread(target=_stream, args=(browser_console.replace("http", "ws") + "/ws/stream", base_pose, stop, sent),
                              daemon=True)
    sender.start()
    try:
        page.wait_for_function("+document.getElementById('stream-received').textContent >= 60", timeout=15000)
        page.wait_for_function("document.getElementById('stream-source').textContent.startsWith('ws:127.0.0.1:')",
                               timeout=5000)
        page.wait_for_function("document.getElementById('stream-held').textContent === 'following'", timeout=5000)
        rate = page.inner_text("[data-testid=stream-rate]")
        assert rate.endswith(" Hz") and float(rate.split()[0]) > 20, rate
        assert page.inner_text("[data-testid=stream-limited]") == "0"
        assert page.inner_text("[data-testid=stream-dropped]") == "0"
        page.wait_for_function("document.getElementById('stream-latency').textContent.endsWith(' ms')", timeout=5000)
        phase = page.inner_text("[data-testid=state-phase]")
        assert "ws:127.0.0.1:" in phase and " Hz" in phase, phase
        _no_side_scroll(page)
        _shot(page, "streaming")
    finally:
        sender.join(timeout=STREAM_S + 10)   # the stream runs its ~3 s unless it is stuck
        stop.set()
        sender.join(timeout=5)
    assert sent and sent[0] >= STREAM_HZ * STREAM_S * 0.9, sent
    # The targets stopped: held after stream_timeout_ms (and parked after stream_park_s: stop first).
    page.wait_for_function("document.getElementById('stream-held').textContent.startsWith('HELD')", timeout=4000)
    assert page.get_attribute("[data-testid=stream-status]", "data-held") == "true"
    received = int(page.inner_text("[data-testid=stream-received]"))
    assert received >= 60
    _shot(page, "stream-held")
    page.click("[data-testid=stream-stop-btn]")
    d.wait_state("holding", timeout_ms=10000)
    page.wait_for_function("document.getElementById('stream-source').textContent === 'not streaming'", timeout=5000)


def test_phase_words_envelope_and_violations_in_the_page(modes, browser_console):
    """The pure parts of the panel, in the page's own modules: the banner's words for the new
    states, the envelope verdict (hostile entries included) and a violation with its units."""
    d = modes()
    cfg = httpx.get(f"{browser_console}/api/config").json()
    got = d.page.evaluate("""async (cfg) => {
        const s = await import('/static/js/states.js');
        const m = await import('/static/js/modes.js');
        const mc = cfg.motion;
        const neutral = {x: 0, y: 0, z: mc.neutral_pose[2], alpha: 0, beta: 0, gamma: 0};
        const base = {x: 0, y: 0, z: 90, alpha: 0, beta: 0, gamma: 0};
        const stream = {source: 'udp:127.0.0.1:5000', received: 10, limited: 1, dropped: 0, rate_hz: 59.84, held: false};
        return {
          parking: s.phaseWords('parking', {motion: {label: 'to the park pose', seconds_left: 2.3, target: null}}),
          moving: s.phaseWords('moving', {motion: {label: 'to the neutral pose', seconds_left: 0.2}}),
          holdNeutral: s.phaseWords('holding', {motion: {target: neutral}, motionCfg: mc}),
          holdOther: s.phaseWords('holding', {motion: {target: {...base, x: 1.25}}, motionCfg: mc}),
          streaming: s.phaseWords('streaming', {motion: {stream}, motionCfg: mc}),
          held: s.phaseWords('streaming', {motion: {stream: {...stream, held: true}}, motionCfg: mc}),
          waiting: s.phaseWords('streaming', {motion: {stream: {...stream, source: null}}, motionCfg: mc}),
          parked: s.phaseWords('parked', {}),
          starts: ['idle', 'done', 'parked', 'holding', 'running', 'halted', 'streaming', 'moving'].filter((x) => s.MOTION_START_STATES.has(x)),
          inside: m.targetEnvelope(base, cfg).inside,
          tooHigh: m.targetEnvelope({...base, z: 140}, cfg).outside.map((o) => [o.link, o.side]),
          tooLow: m.targetEnvelope({...base, z: 60}, cfg).outside.length,
          nan: m.targetEnvelope({...base, beta: NaN}, cfg),
          noCfg: m.targetEnvelope(base, null),
          range: m.envelopeRange(cfg),
          violation: m.violationText({t: 1.234, kind: 'speed', link: 4, value: 12.345, limit: 10.2, detail: 'too fast'}),
          cond: m.violationText({t: 2, kind: 'cond', link: null, value: 1234.56, limit: 1000}),
        };
    }""", cfg)
    assert got["parking"] == "to the park pose, 3 s left"
    assert got["moving"] == "to the neutral pose, 1 s left"
    assert got["holdNeutral"] == "at the neutral pose, closed loop"
    assert got["holdOther"] == "at x 1.3, y 0.0, z 90.0 cm; α 0.0°, β 0.0°, γ 0.0°"
    assert got["streaming"] == "udp:127.0.0.1:5000, 59.8 Hz"
    assert got["held"] == f"udp:127.0.0.1:5000, 59.8 Hz, HELD: no target for {cfg['motion']['stream_timeout_ms']:g} ms"
    assert got["waiting"] == "waiting for the first target"
    assert got["parked"] == "at the park pose, valves closed"
    assert got["starts"] == ["idle", "done", "parked", "holding"]
    assert got["inside"] is True
    assert got["tooHigh"] == [[i, "long"] for i in range(1, 7)]
    assert got["tooLow"] == 6
    assert got["nan"] is None and got["noCfg"] is None
    m = cfg["motion"]["envelope_length_margin_cm"]
    assert got["range"]["min"] == pytest.approx(cfg["links"]["min_length_cm"] + m)
    assert got["range"]["max"] == pytest.approx(cfg["links"]["max_length_cm"] - m)
    assert got["violation"] == "link 4 speed 12.35 cm/s, limit 10.20 cm/s, at t = 1.23 s of the move (too fast)"
    assert got["cond"] == "cond(D) 1234.6, limit 1000, at t = 2.00 s of the move"


def test_halt_while_holding_is_an_alarm_naming_the_mode(modes, browser_console):
    """HALT in a mode outside a run: the latched alarm says which mode, t does not apply."""
    d = modes()
    page = d.page
    _wait_frames(page)
    if _state(browser_console)["state"] != "holding":
        _engage(d, browser_console)
    page.click("[data-testid=halt-btn]")
    d.wait_state("halted", timeout_ms=5000)
    page.wait_for_selector("[data-testid=alarm-bar][data-kind=halt]", timeout=5000)
    alarm = next(a for a in page.evaluate("window.dashboard.alarms") if a["kind"] == "halt")
    assert "while holding" in alarm["values"] and alarm["t"] is None, alarm
    # Park, Engage and Move say why they are refused while halted.
    assert page.locator("[data-testid=park-btn]").is_disabled()
    assert "the console is halted" in page.inner_text("[data-testid=modes-why]")
    assert httpx.post(f"{browser_console}/api/halt/reset", headers=_auth()).status_code == 200
    d.wait_state("idle", "done", timeout_ms=10000)
    page.wait_for_function("!document.getElementById('park-btn').disabled", timeout=5000)


def test_the_sessions_are_listed_next_to_the_run_history_with_their_log(modes, browser_console):
    d = modes()
    page = d.page
    _wait_frames(page)
    _engage(d, browser_console)
    sid = httpx.get(f"{browser_console}/api/sessions", timeout=5).json()[0]["id"]
    assert sid.startswith(("engage-", "move-")), sid
    page.click("#sessions-refresh")
    row = page.locator(f"[data-testid=sessions-table] tr[data-session='{sid}']")
    row.wait_for(timeout=10000)
    assert row.get_attribute("data-kind") in ("engage", "move")
    link = row.locator("a")
    assert link.get_attribute("href") == f"/api/sessions/{sid}/log.csv"
    log = httpx.get(f"{browser_console}{link.get_attribute('href')}", timeout=10)
    assert log.status_code == 200 and log.text.startswith("t_s,cycle,state,")
    assert page.locator("a[href='#sessions']").count() == 1
    _no_side_scroll(page)
