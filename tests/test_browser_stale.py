"""A frozen console is never shown as live: the dashboard in Debian's Chromium (Playwright)
against a real `stewart-console serve` on loopback whose server process is stopped (SIGSTOP)
while the websocket stays open, so no frame arrives and nothing closes.

What is shown here, at 1366x768 and at 1024x768: within STALE_LIMIT_S of the freeze the banner is
greyed (``data-stale=true``) and says for how long no data came ("no data for 1.2 s — last known:
…"), the live values are greyed, Park, Engage, Move, Run and Start stream are disabled and say
why, and HALT stays enabled; the age keeps counting; once the server runs again (SIGCONT) the
banner and the buttons are live again. Screenshots go to test-artifacts/.
"""
from __future__ import annotations

import os
import re
import signal
import time

import httpx
import pytest

from support.console import serve
from support.dashboard import ARTIFACTS, TOKEN, Page, auth, choose_preset
from support.modes import ensure_holding
from support.timing import within
from support.wait import wait_until

pytestmark = pytest.mark.browser

#: The banner greyed and the motion commands disabled within this long of the last frame.
STALE_LIMIT_S = 1.5
#: Back to live within this long of the server running again (a generous bound).
LIVE_AGAIN_S = 10.0
MOTION_BUTTONS = ("park-btn", "engage-btn", "move-btn", "run-btn", "stream-start-btn")
VIEWPORTS = ((1366, 768), (1024, 768))

_ALL_DISABLED = """ids => ids.every((id) => document.getElementById(id).disabled)
    && document.getElementById('banner').dataset.stale === 'true'"""
_ALL_ENABLED = """ids => ids.every((id) => !document.getElementById(id).disabled)
    && document.getElementById('banner').dataset.stale === 'false'"""


class _Client:
    """What ensure_holding needs of a console: its base URL and a way to wait for a state."""

    def __init__(self, base: str):
        self.base = base

    def wait_state(self, states: tuple[str, ...], timeout: float) -> dict:
        return wait_until(lambda: (s := httpx.get(f"{self.base}/api/state").json())["state"] in states and s,
                          timeout=timeout, what=f"the console in {states}")


@pytest.fixture(scope="module")
def stale_console(tmp_path_factory):
    """An ideal-plant console without the 3D view: (base URL, its server process)."""
    with serve(tmp_path_factory.mktemp("stale-console"), "ideal", TOKEN, viewer=False) as (base, proc):
        yield base, proc


def _holding(base: str) -> None:
    with httpx.Client(base_url=base, headers=auth(), timeout=10) as c:
        ensure_holding(_Client(base), c)


@pytest.mark.parametrize("width,height", VIEWPORTS)
def test_a_frozen_server_greys_the_banner_and_disables_motion(browser, stale_console, host_noise, width, height):
    base, proc = stale_console
    _holding(base)
    d = Page(browser, base, TOKEN)
    page = d.page
    try:
        page.set_viewport_size({"width": width, "height": height})
        d.wait_state("holding")
        choose_preset(page, "experiment1")   # Run is enabled with a checked trajectory
        page.wait_for_function(_ALL_ENABLED, arg=list(MOTION_BUTTONS), timeout=20000)

        os.kill(proc.pid, signal.SIGSTOP)
        try:
            frozen_at = time.monotonic()
            page.wait_for_function(_ALL_DISABLED, arg=list(MOTION_BUTTONS), timeout=10000, polling=20)
            elapsed = time.monotonic() - frozen_at
            print(f"{width}x{height}: server stopped -> banner stale and motion disabled in {elapsed * 1e3:.0f} ms; "
                  f"{host_noise.summary()}")
            assert within(elapsed, STALE_LIMIT_S, host_noise), elapsed
            assert page.locator("[data-testid=halt-btn]").is_enabled()
            assert d.banner_state() == "holding"   # the last known state, greyed, not "live"
            phase = page.inner_text("[data-testid=state-phase]")
            assert re.search(r"no data for \d\.\d s — last known: ", phase), phase
            assert "Not live" in page.inner_text("[data-testid=modes-why]")
            assert "not live" in page.get_attribute("[data-testid=run-btn]", "title")
            grey = page.eval_on_selector("[data-testid=links-table] td[data-col=length]", "n => getComputedStyle(n).color")
            assert grey == "rgb(107, 114, 128)", grey
            banner_bg = page.eval_on_selector("[data-testid=banner]", "n => getComputedStyle(n).backgroundImage")
            assert "repeating-linear-gradient" in banner_bg, banner_bg
            # The age keeps counting while nothing comes.
            wait_until(lambda: re.search(r"no data for [2-9]\.\d s", page.inner_text("[data-testid=state-phase]")),
                       timeout=5, what="the banner's age past 2 s",
                       detail=lambda: page.inner_text("[data-testid=state-phase]"))
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / f"stale-{width}x{height}.png"))
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        page.wait_for_function(_ALL_ENABLED, arg=list(MOTION_BUTTONS), timeout=LIVE_AGAIN_S * 1000)
        assert "no data" not in page.inner_text("[data-testid=state-phase]")
        assert not page.evaluate("window.dashboard.stale")
    finally:
        d.close()
