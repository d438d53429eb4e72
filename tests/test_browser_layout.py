"""The dashboard's text and layout in Debian's Chromium (Playwright) on a real `stewart-console
serve` (ideal plant, no 3D view), at 1366x768 and 1024x768, as an operator sees it:

- no labelled element's text is cut: for every visible element holding text (and every text
  field), ``scrollWidth <= clientWidth``, and none reaches outside an ancestor that hides its
  overflow (the banner, the alarm bar) — checked halted with an alarm standing and streaming with
  a held stream, a refused sender and their alarms;
- the links and pose tables are on screen without scrolling;
- a halt that comes back is listed at its own time (the first one said beside it);
- a Reset the console answers by halting again says so at the Reset button, with why;
- the stream panel says the targets are absolute poses with their units and the neutral pose;
  a restarted sender's dropped targets are said there and in the alarm bar, and "Accept new
  source" makes the stream follow it.
Screenshots go to test-artifacts/.
"""
from __future__ import annotations

import json
import re
import threading

import httpx
import pytest
import websockets.sync.client as ws_client

from support.console import Console, lenient_stall_config
from support.dashboard import ARTIFACTS, TOKEN, Page, acknowledge_alarms, auth, ensure_idle
from support.modes import ensure_holding
from support.wait import wait_until

pytestmark = pytest.mark.browser

VIEWPORTS = ((1366, 768), (1024, 768))

#: Every visible element with text of its own (or a text field) whose text is cut: wider than its
#: box, or reaching outside the nearest ancestor that hides its overflow. The charts' canvases and
#: uPlot's own legend are pictures, not labels.
_CLIPPED = """() => {
  const out = [];
  const name = (e) => e.id || e.dataset.testid || `${e.tagName.toLowerCase()}.${e.className}`;
  for (const e of document.querySelectorAll("body *")) {
    if (e.closest(".uplot, dialog:not([open]), [hidden]")) continue;
    if (e.tagName === "INPUT" && !["text", "number", "password"].includes(e.type)) continue;
    if (["SCRIPT", "STYLE", "SELECT", "OPTION", "OPTGROUP", "BR", "CANVAS"].includes(e.tagName)) continue;
    const text = e.tagName === "INPUT" ? (e.value || e.placeholder || "")
      : [...e.childNodes].filter((n) => n.nodeType === 3).map((n) => n.textContent).join("").trim();
    if (!text) continue;
    const cs = getComputedStyle(e);
    if (cs.display === "inline" || cs.visibility === "hidden" || e.getClientRects().length === 0) continue;
    if (e.scrollWidth > e.clientWidth + 1) {
      out.push(`${name(e)} "${text.slice(0, 60)}": scrollWidth ${e.scrollWidth} > clientWidth ${e.clientWidth}`);
      continue;
    }
    const r = e.getBoundingClientRect();
    for (let a = e.parentElement; a && a !== document.body; a = a.parentElement) {
      const as = getComputedStyle(a);
      if (![as.overflowX, as.overflowY].some((o) => o === "hidden" || o === "clip")) continue;
      const q = a.getBoundingClientRect();
      if (r.left < q.left - 1 || r.right > q.right + 1 || r.top < q.top - 1 || r.bottom > q.bottom + 1) {
        out.push(`${name(e)} "${text.slice(0, 60)}" reaches outside ${name(a)}`);
      }
      break;
    }
  }
  return out;
}"""


class _Client:
    def __init__(self, base: str):
        self.base = base

    def wait_state(self, states: tuple[str, ...], timeout: float) -> dict:
        return wait_until(lambda: (s := httpx.get(f"{self.base}/api/state").json())["state"] in states and s,
                          timeout=timeout, what=f"the console in {states}")


#: The park after a lost stream, s: longer than the configured 5 s, so that a loaded machine's
#: slow browser and senders do not lose the stream before the test looks at it.
STREAM_PARK_S = 30.0


@pytest.fixture(scope="module")
def layout_console(tmp_path_factory):
    data = tmp_path_factory.mktemp("layout-console")
    toml = lenient_stall_config(data).read_text()   # as every test console, with this park time
    park = re.compile(r"^stream_park_s = 5\.0 ", re.M)
    assert park.search(toml), "config/platform.toml's motion.stream_park_s"
    config = data / "platform.toml"
    config.write_text(park.sub(f"stream_park_s = {STREAM_PARK_S} ", toml))
    console = Console(data / "data", TOKEN, ["--plant", "ideal", "--no-viewer", "--config", str(config)],
                      data / "server.log")
    try:
        yield console.url
    finally:
        console.stop(timeout=15)


@pytest.fixture
def dashboard(browser, layout_console):
    ensure_idle(layout_console)
    pages = []

    def open_page(width: int, height: int) -> Page:
        d = Page(browser, layout_console, TOKEN)
        d.page.set_viewport_size({"width": width, "height": height})
        d.wait_state("idle", "done", "parked", "holding", "streaming", "halted", timeout_ms=30000)
        d.page.wait_for_function("window.dashboard.frames > 5", timeout=15000)
        pages.append(d)
        return d

    yield open_page
    for d in pages:
        d.close()
    with httpx.Client(base_url=layout_console, headers=auth(), timeout=10) as c:
        if c.get("/api/state").json()["state"] == "streaming":
            c.post("/api/stream/stop")
    ensure_idle(layout_console)


class _Sender:
    """A websocket sender of one pose at 20 Hz in a thread until stopped; ``name`` is the stream
    source it is to the console (``ws:HOST:PORT``), ``errors`` what went wrong, with the console's
    last answers (only a target not followed is answered)."""

    def __init__(self, url: str, pose: dict):
        self.url, self.pose = url, pose
        self.name: str | None = None
        self.errors: list[str] = []
        self.replies: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            with ws_client.connect(self.url, open_timeout=10, close_timeout=0.5) as ws:
                self.name = "ws:%s:%d" % ws.socket.getsockname()[:2]
                ws.send(json.dumps({"token": TOKEN}))
                while not self._stop.wait(0.05):
                    ws.send(json.dumps({"pose": self.pose}))
                    try:
                        self.replies.append(ws.recv(timeout=0))
                    except TimeoutError:
                        pass
        except Exception as exc:  # noqa: BLE001 - reported by the test
            self.errors.append(f"{exc!r}; the console's last answers: {self.replies[-3:]}")

    def stop(self) -> None:
        """No target after this returns (the connection closes in the background)."""
        self._stop.set()

    def join(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def _no_clipping(page, what: str) -> None:
    clipped = page.evaluate(_CLIPPED)
    assert clipped == [], f"{what}: text cut at {page.viewport_size}:\n" + "\n".join(clipped)


def _on_screen(page, selector: str) -> None:
    page.evaluate("window.scrollTo(0, 0)")
    box = page.locator(selector).bounding_box()
    size = page.viewport_size
    assert box is not None and box["y"] >= 0 and box["y"] + box["height"] <= size["height"] + 0.5, (selector, box, size)
    assert box["x"] >= 0 and box["x"] + box["width"] <= size["width"] + 0.5, (selector, box, size)


def _shot(page, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.evaluate("window.scrollTo(0, 0)")
    w, h = page.viewport_size["width"], page.viewport_size["height"]
    page.screenshot(path=str(ARTIFACTS / f"layout-{name}-{w}x{h}.png"))


@pytest.mark.parametrize("width,height", VIEWPORTS)
def test_no_text_is_cut_halted_with_an_alarm(dashboard, layout_console, width, height):
    d = dashboard(width, height)
    page = d.page
    _no_clipping(page, "idle")
    assert httpx.post(layout_console + "/api/halt").status_code == 200
    d.wait_state("halted")
    page.wait_for_function("document.getElementById('alarm-bar').dataset.level === 'alarm'", timeout=10000)
    bar = page.inner_text("[data-testid=alarm-bar-text]")
    assert "Next: Find out why HALT was pressed" in bar, bar
    # The words of an operator's HALT: who pressed it, once (no "(an operator HALT)").
    phase = page.inner_text("[data-testid=state-phase]")
    assert "Emergency HALT pressed (a HALT request over HTTP)" in phase and "an operator HALT" not in phase, phase
    _no_clipping(page, "halted, the halt's alarm standing")
    _on_screen(page, "[data-testid=links-table]")
    _on_screen(page, "[data-testid=pose-table]")
    _on_screen(page, "[data-testid=alarm-bar-ack]")
    _shot(page, "halted")


@pytest.mark.parametrize("width,height", VIEWPORTS)
def test_no_text_is_cut_streaming_held_with_a_refused_sender(dashboard, layout_console, width, height):
    """Streaming, the first websocket sender followed, a restarted one refused (its targets
    dropped, said in the stream panel and as an alarm); then "Accept new source" follows it."""
    base = layout_console
    d = dashboard(width, height)
    page = d.page
    # The stream parks after motion.stream_park_s without a target: started once the page is up.
    with httpx.Client(base_url=base, headers=auth(), timeout=10) as c:
        ensure_holding(_Client(base), c)
        assert c.post("/api/stream/start", json={"controller": "computed_force"}).status_code == 200
        pose = c.get("/api/state").json()["pose"]
    fmt = page.inner_text("[data-testid=stream-format]")
    assert "absolute poses, not offsets from neutral" in fmt and "x, y, z in cm, α, β, γ in degrees" in fmt, fmt
    assert "z 92.65 cm" in fmt and "x,y,z,alpha,beta,gamma" in fmt, fmt
    url = base.replace("http", "ws") + "/ws/stream"
    first = _Sender(url, pose)
    restarted = None
    try:
        wait_until(lambda: first.errors or (httpx.get(base + "/api/state").json()["stream"] or {}).get("received", 0) >= 5,
                   timeout=30, what="the first sender followed", interval=0.2,
                   detail=lambda: httpx.get(base + "/api/state").json())
        assert first.errors == [], first.errors
        restarted = _Sender(url, pose)   # the sender restarted: another port, refused
        page.wait_for_function("!document.getElementById('stream-refused').hidden", timeout=20000)
        refused = page.inner_text("[data-testid=stream-refused]")
        assert re.search(r"\d+ targets? dropped: the stream follows ws:127\.0\.0\.1:\d+", refused), refused
        assert first.name in refused and "Accept new source" in refused, refused
        # The server's alarm, in the alarm list (the bar shows the most severe: on a loaded machine
        # that may be this page's own lost connection).
        wait_until(lambda: "Pose stream targets dropped" in page.inner_text("[data-testid=alarm-list]"), timeout=20,
                   what="the dropped targets' alarm in the alarm list",
                   detail=lambda: (page.inner_text("[data-testid=alarm-bar-text]"), httpx.get(base + "/api/alarms").json()))
        _no_clipping(page, "streaming, a sender refused, its alarm")
        # The first sender gone (the restarted one keeps the stream fed): Accept new source binds
        # the next sender, the restarted one.
        first.stop()
        page.wait_for_timeout(300)
        page.evaluate("document.getElementById('stream-accept-btn').scrollIntoView({block: 'center'})")
        wait_until(lambda: page.is_enabled("[data-testid=stream-accept-btn]"), timeout=10, what="Accept new source enabled",
                   detail=lambda: (httpx.get(base + "/api/state").json()["state"], d.banner_state(),
                                   page.inner_text("[data-testid=stream-why]"), page.inner_text("[data-testid=modes-msg]")))
        page.click("[data-testid=stream-accept-btn]", timeout=10000, no_wait_after=True)
        wait_until(lambda: "the next sender is followed" in page.inner_text("[data-testid=modes-msg]"), timeout=20,
                   what="Accept new source answered", detail=lambda: page.inner_text("[data-testid=modes-msg]"))
        wait_until(lambda: page.inner_text("[data-testid=stream-source]") == restarted.name, timeout=20,
                   what="the restarted sender followed",
                   detail=lambda: (restarted.name, page.inner_text("[data-testid=stream-source]")))
        page.wait_for_function("document.getElementById('stream-refused').hidden", timeout=20000)
        _on_screen(page, "[data-testid=links-table]")
        _on_screen(page, "[data-testid=pose-table]")
        _shot(page, "streaming")
        # No sender now: held, then lost (the park on its own), each an alarm in the bar.
        restarted.stop()
        page.wait_for_function("document.getElementById('alarm-list').textContent.includes('Pose stream lost: the platform parks')",
                               timeout=(STREAM_PARK_S + 30) * 1000)
        row = page.locator("#alarm-list tr[data-kind=stream]", has_text="Pose stream lost").first
        assert "Check the sender" in row.inner_text() and "udp" not in row.inner_text(), row.inner_text()
        _no_clipping(page, "the stream lost, parking")
    finally:
        first.join()
        if restarted is not None:
            restarted.join()
    assert first.errors == [] and (restarted is None or restarted.errors == []), (first.errors, restarted.errors)
    causes = {a["cause"] for a in httpx.get(base + "/api/alarms").json()}
    assert {"stream:held", "stream:dropped", "stream:lost"} <= causes, causes


def test_a_repeated_halt_is_listed_at_its_own_time(dashboard, layout_console):
    base = layout_console
    d = dashboard(1366, 768)
    page = d.page
    with httpx.Client(base_url=base, headers=auth(), timeout=10) as c:
        assert c.post("/api/halt").status_code == 200
        d.wait_state("halted")
        assert c.post("/api/halt/reset").status_code == 200
        d.wait_state("idle", "done", "parked")
        page.wait_for_timeout(1200)
        assert c.post("/api/halt").status_code == 200
    alarm = wait_until(lambda: next((a for a in httpx.get(base + "/api/alarms").json()
                                     if a["count"] == 2 and a["acknowledged"] is None), None),
                       timeout=5, what="the halt's alarm raised again")
    assert alarm["last_raised"] - alarm["raised"] >= 1.0, alarm
    row = page.locator(f"#alarm-list tr[data-alarm={alarm['id']}]")
    page.wait_for_function("id => document.querySelector(`#alarm-list tr[data-alarm=${id}]`)?.textContent.includes('2 times')",
                           arg=alarm["id"], timeout=10000)
    assert float(row.get_attribute("data-time")) == pytest.approx(alarm["last_raised"], abs=1e-3)
    first = page.evaluate("t => new Date(t * 1000).toTimeString().slice(0, 8)", alarm["raised"])
    assert f"2 times, first at {first}" in row.inner_text(), row.inner_text()
    bar = page.inner_text("[data-testid=alarm-bar-text]")
    last = page.evaluate("t => new Date(t * 1000).toTimeString().slice(0, 8)", alarm["last_raised"])
    assert bar.startswith(last) and "(2 times)" in bar, (bar, last)
    acknowledge_alarms(base)


@pytest.mark.parametrize("width,height", VIEWPORTS)
def test_a_reset_that_halts_again_says_why(dashboard, layout_console, width, height):
    """The halt threshold set below the cond(D) where the platform rests: Reset clears the halt,
    the console halts again at once, and the page says so where Reset was pressed, with why."""
    base = layout_console
    d = dashboard(width, height)
    page = d.page
    with httpx.Client(base_url=base, headers=auth(), timeout=10) as c:
        assert c.post("/api/halt").status_code == 200
        d.wait_state("halted")
        assert c.put("/api/safety/threshold", json={"cond_halt": 50}).status_code == 200
    page.click("[data-testid=reset-btn]")
    page.click("[data-testid=reset-yes]")
    page.wait_for_function("document.getElementById('reset-msg').textContent.startsWith('Halted again')", timeout=10000)
    msg = page.locator("[data-testid=reset-msg]")
    assert re.fullmatch(r"Halted again \d+\.\d s after the reset: the fault is still there\.", msg.inner_text()), msg.inner_text()
    assert "cond(D)" in msg.get_attribute("title") and "threshold" in msg.get_attribute("title")
    assert msg.get_attribute("data-reason").startswith("cond(D) = ")
    assert msg.is_visible()
    _no_clipping(page, "halted again after a reset")
    _shot(page, "reset-halted-again")
