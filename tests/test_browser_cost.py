"""What the dashboard's tab costs: Debian's Chromium (Playwright) on a real `stewart-console serve`
(ideal plant, no 3D view) at 1366x768, measured through the DevTools protocol
(`Performance.getMetrics`) over 10 s idle and 10 s while a pose stream is followed at 60 Hz.

Figures per second of wall time: ``TaskDuration`` (the main thread's tasks, wall time: on a loaded
machine it includes the time the tab waited for a core), ``ThreadTime`` (the main thread's CPU
time), the charts' redraws (the page draws them at a fixed rate) and the longest task seen. They are
printed (the README's figures come from here) and held to generous bounds: on a shared machine the
figures vary with what else runs; the bounds catch a page that keeps a core busy again.
"""
from __future__ import annotations

import statistics
import threading
import time

import httpx
import pytest

from support.console import serve
from support.dashboard import TOKEN, Page, auth, sine_stream
from support.modes import ensure_holding
from support.wait import wait_until

pytestmark = [pytest.mark.browser, pytest.mark.timing]


MEASURE_S = 10.0
#: Main-thread CPU, fraction of one core (targets: idle 0.15, streaming 0.30; generous here).
IDLE_CPU_BOUND = 0.30
STREAM_CPU_BOUND = 0.45
#: Main-thread task time, fraction of wall time: below this the tab is not saturated.
TASK_BOUND = 0.90
#: Chart redraws per second, at least: the charts move (the page draws them at a fixed 10 Hz; on a
#: loaded machine the tab waits for a core and draws fewer).
MIN_REDRAW_HZ = 1.0
#: A redraw of every chart on screen takes at most this long, ms (median): smooth frames.
DRAW_MS_BOUND = 50.0

_LONG_TASKS = """() => {
    window.__longTasks = [];
    new PerformanceObserver((list) => {
        for (const e of list.getEntries()) window.__longTasks.push(e.duration);
    }).observe({entryTypes: ['longtask']});
}"""


class _Client:
    def __init__(self, base: str):
        self.base = base

    def wait_state(self, states: tuple[str, ...], timeout: float) -> dict:
        return wait_until(lambda: (s := httpx.get(f"{self.base}/api/state").json())["state"] in states and s,
                          timeout=timeout, what=f"the console in {states}")


@pytest.fixture(scope="module")
def cost_console(tmp_path_factory):
    with serve(tmp_path_factory.mktemp("cost-console"), "ideal", TOKEN, viewer=False) as (base, proc):
        yield base


def _metrics(cdp) -> dict[str, float]:
    return {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}


def _measure(page, cdp, what: str) -> dict[str, float]:
    page.evaluate("window.__longTasks = []")
    m0, r0, t0 = _metrics(cdp), page.evaluate("window.dashboard.chartRedraws()"), time.monotonic()
    time.sleep(MEASURE_S)
    m1, r1, wall = _metrics(cdp), page.evaluate("window.dashboard.chartRedraws()"), time.monotonic() - t0
    long_tasks = page.evaluate("window.__longTasks")
    draw_ms = page.evaluate("window.dashboard.chartDrawMs()")
    shown = page.evaluate("window.dashboard.chartsShown()")
    figures = {
        "task": (m1["TaskDuration"] - m0["TaskDuration"]) / wall,
        "cpu": (m1["ThreadTime"] - m0["ThreadTime"]) / wall,
        "script": (m1["ScriptDuration"] - m0["ScriptDuration"]) / wall,
        "layout": (m1["LayoutDuration"] - m0["LayoutDuration"]) / wall,
        "redraw_hz": (r1 - r0) / wall,
        "long_tasks": len(long_tasks),
        "longest_ms": max(long_tasks, default=0.0),
        "draw_ms": statistics.median(draw_ms) if draw_ms else float("nan"),
        "shown": shown,
    }
    print(f"{what}: main-thread tasks {figures['task']:.1%} of wall time, CPU {figures['cpu']:.1%} of a core "
          f"(script {figures['script']:.1%}, layout {figures['layout']:.1%}), charts {figures['redraw_hz']:.1f} Hz "
          f"({shown} on screen, a redraw {figures['draw_ms']:.1f} ms, median), "
          f"{figures['long_tasks']} tasks over 50 ms (longest {figures['longest_ms']:.0f} ms)")
    return figures


def test_the_tab_is_light_idle_and_streaming(browser, cost_console):
    base = cost_console
    d = Page(browser, base, TOKEN)
    page = d.page
    stop = threading.Event()
    sender, errors = None, []
    try:
        page.set_viewport_size({"width": 1366, "height": 768})
        d.wait_state("idle", "done", "parked", timeout_ms=30000)
        page.wait_for_function("window.dashboard.frames > 30", timeout=15000)
        page.evaluate(_LONG_TASKS)
        cdp = page.context.new_cdp_session(page)
        cdp.send("Performance.enable", {"timeDomain": "threadTicks"})
        idle = _measure(page, cdp, "idle")

        with httpx.Client(base_url=base, headers=auth(), timeout=10) as c:
            ensure_holding(_Client(base), c)
            assert c.post("/api/stream/start", json={"controller": "computed_force"}).status_code == 200
            pose = c.get("/api/state").json()["pose"]
        sender = threading.Thread(target=sine_stream, args=(base.replace("http", "ws") + "/ws/stream", pose, stop, errors), daemon=True)
        sender.start()
        page.wait_for_function("+document.getElementById('stream-received').textContent >= 60", timeout=15000)
        streaming = _measure(page, cdp, "streaming")
    finally:
        stop.set()
        if sender is not None:
            sender.join(timeout=5)
        d.close()
    assert errors == [], errors
    assert idle["cpu"] <= IDLE_CPU_BOUND, idle
    assert streaming["cpu"] <= STREAM_CPU_BOUND, streaming
    assert idle["task"] <= TASK_BOUND and streaming["task"] <= TASK_BOUND, (idle, streaming)
    assert idle["shown"] == 6 and streaming["shown"] == 6, "the six live charts are on screen at 1366x768"
    assert idle["redraw_hz"] >= MIN_REDRAW_HZ and streaming["redraw_hz"] >= MIN_REDRAW_HZ, (idle, streaming)
    assert idle["draw_ms"] <= DRAW_MS_BOUND and streaming["draw_ms"] <= DRAW_MS_BOUND, (idle, streaming)
