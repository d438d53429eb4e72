"""The dashboard with its embedded 3D view, in the browser: showing or pausing the view, what the
tab and the whole browser spend, and the HALT press to the banner reading halted.

What the machine spends is read from /proc (utime + stime of every process under this one: the
browser, its renderers, including the view's out-of-process frame, and its GPU process), since
the view's frame may render in a process of its own that the tab's DevTools metrics do not see.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _children() -> dict[int, list[int]]:
    tree: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat[stat.rindex(")") + 2:].split()[1])
        tree.setdefault(ppid, []).append(int(entry.name))
    return tree


def descendants_cpu_s(root: int | None = None, exclude: set[int] = frozenset(), name: str = "chrom") -> float:
    """CPU seconds (user + system) of the living processes under `root` (default: this one) whose
    command name starts with `name` (the browser's), those in `exclude` (and their children) left out."""
    tree = _children()
    total, todo = 0.0, list(tree.get(root or os.getpid(), []))
    while todo:
        pid = todo.pop()
        if pid in exclude:
            continue
        try:
            fields = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        rest = fields[fields.rindex(")") + 2:].split()
        if fields[fields.index("(") + 1:].startswith(name):
            total += (int(rest[11]) + int(rest[12])) * _TICK_S
        todo.extend(tree.get(pid, []))
    return total


def settle(exclude: set[int] = frozenset(), below: float = 0.6, window_s: float = 1.0, timeout_s: float = 60.0) -> float:
    """Wait until the browser's processes spent less than `below` of a core over `window_s` (a 3D
    view's frame loading its client and compiling its shaders takes several seconds of CPU on a
    software renderer: measured before it is done, that is what a figure would show). Returns
    the seconds waited; TimeoutError after `timeout_s`."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        c0 = descendants_cpu_s(exclude=exclude)
        time.sleep(window_s)
        if (descendants_cpu_s(exclude=exclude) - c0) / window_s < below:
            return time.monotonic() - t0
    raise TimeoutError(f"the browser still used more than {below:.0%} of a core after {timeout_s:g} s")


def tab_metrics(cdp) -> dict[str, float]:
    """The tab's DevTools Performance metrics (TaskDuration, ThreadTime... in s)."""
    return {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}


def measure(page, cdp, seconds: float, exclude: set[int] = frozenset()) -> dict[str, float]:
    """Over `seconds`: the tab's main-thread CPU and task time (fraction of one core / of wall
    time), the browser's processes' CPU (fraction of one core), chart redraws per second and the
    connection alarms raised."""
    m0, c0 = tab_metrics(cdp), descendants_cpu_s(exclude=exclude)
    r0, t0 = page.evaluate("window.dashboard.chartRedraws()"), time.monotonic()
    time.sleep(seconds)
    m1, c1 = tab_metrics(cdp), descendants_cpu_s(exclude=exclude)
    r1, wall = page.evaluate("window.dashboard.chartRedraws()"), time.monotonic() - t0
    return {
        "tab_cpu": (m1["ThreadTime"] - m0["ThreadTime"]) / wall,
        "tab_task": (m1["TaskDuration"] - m0["TaskDuration"]) / wall,
        "browser_cpu": (c1 - c0) / wall,
        "redraw_hz": (r1 - r0) / wall,
        "connection_alarms": connection_alarms(page),
    }


def connection_alarms(page) -> int:
    """Rows of the alarm list saying the connection to the console was lost."""
    return page.evaluate("""() => [...document.querySelectorAll('[data-testid=alarm-list] tbody tr')]
        .filter(tr => tr.textContent.includes('Connection to the console lost')).length""")


def install_press_probe(page) -> None:
    """Time HALT from the press's own event time (``event.timeStamp``: when the browser took the
    input, so a busy main thread's delay in handling it counts) to the banner reading halted."""
    page.evaluate("""() => {
        const probe = window.__pressProbe = {};
        const banner = document.getElementById('banner');
        document.getElementById('halt-btn').addEventListener('mousedown',
            (ev) => { if (probe.press === undefined) probe.press = ev.timeStamp; }, {capture: true});
        new MutationObserver(() => {
            if (banner.dataset.state === 'halted' && probe.halted === undefined) probe.halted = performance.now();
        }).observe(banner, {attributes: true, attributeFilter: ['data-state']});
    }""")


def press_halt_ms(page, timeout_ms: float = 10000) -> float:
    """Press the dashboard's HALT (a real mouse press at its centre) and return press → HALTED, ms."""
    install_press_probe(page)
    box = page.locator("[data-testid=halt-btn]").bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    # Polled on a timer, not on animation frames: the probe must not wait for the page's next paint.
    page.wait_for_function("window.__pressProbe.halted !== undefined", timeout=timeout_ms, polling=50)
    probe = page.evaluate("window.__pressProbe")
    return probe["halted"] - probe["press"]


def frame_rate(page, seconds: float = 3.0) -> float:
    """The page's animation frames per second (requestAnimationFrame callbacks) over `seconds`."""
    return page.evaluate("""s => new Promise(done => {
        let n = 0; const t0 = performance.now();
        const tick = () => { n++; if (performance.now() - t0 < s * 1000) requestAnimationFrame(tick);
                             else done(n / ((performance.now() - t0) / 1000)); };
        requestAnimationFrame(tick);
    })""", seconds)


def show_view(page, shown: bool = True, timeout_ms: float = 60000) -> None:
    """Show (or pause) the embedded 3D view with its toggle; when shown, wait for its frame."""
    box = page.locator("[data-testid=viewer-box]")
    box.scroll_into_view_if_needed()
    if (box.get_attribute("data-shown") == "true") != shown:
        page.click("[data-testid=viewer-toggle]")
    page.wait_for_function("want => document.getElementById('viewer-box').dataset.shown === String(want)",
                           arg=shown, timeout=timeout_ms)
    if shown:
        page.wait_for_selector("[data-testid=viewer-iframe]", timeout=timeout_ms)
