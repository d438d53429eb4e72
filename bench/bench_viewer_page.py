"""The dashboard with the 3D view shown, in Debian's Chromium at 1366x768 (software WebGL, as on
a machine without a GPU): what the tab and the browser spend, the charts' rate and HALT.

    python bench/bench_viewer_page.py [--seconds 10] [--halts 5] [--stream-halts 3]

Starts a console with its 3D view on loopback (the tests' launcher) and, with the view paused
then shown in the page (scrolled into sight: the charts are then out of sight and not drawn), then in
a tab of its own beside the page (the page scrolled to its charts): 1. over `seconds` idle and `seconds` while a 60 Hz pose
stream is followed: the tab's main-thread CPU (DevTools ``ThreadTime``, fraction of one core),
the browser's processes' CPU (/proc: every renderer, the view's frame and the GPU process), the
charts' redraws per second and the connection alarms raised; 2. HALT press → banner HALTED
(the press's event time to the banner's change, ms) over `halts` presses at rest and
`stream-halts` presses while a stream moves the platform (the 3D view then draws continuously),
median and max. Each phase starts once the browser has settled (a view's frame takes seconds of
CPU to load its client and compile its shaders: measured before, that is what a figure shows)."""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import httpx  # noqa: E402

from support.browser import WEBGL_ARGS, chromium  # noqa: E402
from support.console import serve  # noqa: E402
from support.dashboard import TOKEN, Page, auth, sine_stream  # noqa: E402
from support.viewer_page import measure, press_halt_ms, settle, show_view  # noqa: E402
from support.wait import wait_until  # noqa: E402



def _state(base: str) -> str:
    return httpx.get(f"{base}/api/state").json()["state"]


#: After a reset, the next press at rest waits this long (s): the scene's change at the reset has
#: the view drawing for a quarter of a second, and an operator at rest does not press HALT then.
REST_S = 1.0


def _reset(d: Page, base: str) -> None:
    """The halt reset, and the page showing the console at rest again."""
    assert httpx.post(f"{base}/api/halt/reset", headers=auth()).status_code == 200
    d.wait_state("idle", "done", "parked", timeout_ms=60000)


def _halts(d: Page, base: str, n: int) -> list[float]:
    out = []
    for _ in range(n):
        time.sleep(REST_S)
        out.append(press_halt_ms(d.page))
        _reset(d, base)
    return out


def _start_stream(base: str):
    """Engaged (from wherever the console is) and a 60 Hz pose stream followed: (stop, sender, errors)."""
    with httpx.Client(base_url=base, headers=auth(), timeout=10) as c:
        if _state(base) != "holding":
            assert c.post("/api/engage").status_code == 200
        wait_until(lambda: _state(base) == "holding", timeout=60, what="holding")
        assert c.post("/api/stream/start", json={"controller": "computed_force"}).status_code == 200
        pose = c.get("/api/state").json()["pose"]
    stop, errors = threading.Event(), []
    sender = threading.Thread(target=sine_stream, args=(base.replace("http", "ws") + "/ws/stream", pose, stop, errors),
                              daemon=True)
    sender.start()
    return stop, sender, errors


def _stream_halts(d: Page, base: str, n: int) -> list[float]:
    """HALT pressed while a stream moves the platform (the 3D view then draws continuously)."""
    out = []
    for _ in range(n):
        stop, sender, _errors = _start_stream(base)
        try:
            time.sleep(1.5)
            out.append(press_halt_ms(d.page))
        finally:
            stop.set()
            sender.join(timeout=5)
        _reset(d, base)
    return out


def _phase(d: Page, cdp, base: str, seconds: float, exclude: set[int], what: str) -> None:
    idle = measure(d.page, cdp, seconds, exclude)
    stop, sender, errors = _start_stream(base)
    try:
        time.sleep(1.0)
        streaming = measure(d.page, cdp, seconds, exclude)
    finally:
        stop.set()
        sender.join(timeout=5)
    ended = _state(base)
    assert httpx.post(f"{base}/api/halt", headers=auth()).status_code == 200
    _reset(d, base)
    if errors or ended != "streaming":
        print(f"{what}: the stream ended early (state {ended}; {errors[:1]}): its figures are partly idle")
    for name, f in (("idle", idle), ("streaming", streaming)):
        print(f"{what}, {name}: tab CPU {f['tab_cpu']:.1%} of a core (tasks {f['tab_task']:.1%} of wall time), "
              f"browser processes {f['browser_cpu']:.1%} of a core, charts {f['redraw_hz']:.1f} Hz, "
              f"connection alarms {f['connection_alarms']}; load average {os.getloadavg()[0]:.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--halts", type=int, default=5, help="HALT presses at rest (default 5)")
    ap.add_argument("--stream-halts", type=int, default=3, help="HALT presses while streaming (default 3)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-viewer-page-") as tmp, \
            serve(Path(tmp), "ideal", TOKEN) as (base, proc), chromium(WEBGL_ARGS) as browser:
        d = Page(browser, base, TOKEN)
        try:
            d.page.set_viewport_size({"width": 1366, "height": 768})
            d.wait_state("idle", "done", "parked", timeout_ms=30000)
            d.page.wait_for_function("window.dashboard.frames > 30", timeout=15000)
            cdp = d.page.context.new_cdp_session(d.page)
            cdp.send("Performance.enable", {"timeDomain": "threadTicks"})
            exclude = {proc.pid}
            beside = None
            for what in ("3D view paused", "3D view shown in the page", "3D view in a tab beside the page"):
                if what == "3D view in a tab beside the page":
                    d.page.evaluate("window.scrollTo(0, 0)")       # the charts in sight, the frame dropped
                    d.page.wait_for_selector("[data-testid=viewer-iframe]", state="detached", timeout=15000)
                    beside = d.context.new_page()
                    beside.set_viewport_size({"width": 1366, "height": 768})
                    beside.goto(httpx.get(f"{base}/api/viewer").json()["url"].replace("127.0.0.1", "localhost"))
                    beside.get_by_role("button", name="HALT").wait_for(state="visible", timeout=90000)
                elif what == "3D view paused":
                    show_view(d.page, False)
                    d.page.evaluate("window.scrollTo(0, 0)")       # the charts in sight
                else:
                    show_view(d.page, True)
                time.sleep(3.0)
                waited = settle(exclude)   # the view's client loaded and its shaders compiled
                print(f"{what}: the browser settled {3.0 + waited:.1f} s after the change")
                _phase(d, cdp, base, args.seconds, exclude, what)
                for when, halts in (("at rest", _halts(d, base, args.halts)),
                                    ("while streaming", _stream_halts(d, base, args.stream_halts))):
                    print(f"{what}: HALT press -> HALTED {when}, over {len(halts)} presses: median "
                          f"{statistics.median(halts):.0f} ms, max {max(halts):.0f} ms; load average {os.getloadavg()[0]:.2f}")
        finally:
            d.context.close()
    print(f"load average {os.getloadavg()[0]:.2f} (1 min), {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
