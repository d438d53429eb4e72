"""The arm step and the hand-over in the dashboard, in Debian's Chromium (Playwright) at 1366x768,
against a real console driving the UDP I/O unit's emulator over loopback: ARM beside Run only on
live hardware, enabled for the holder, counting down while armed and back to ARM once a motion
command used it; the hand-over dialog makes another user the holder, and every page (each user's,
an observer's without a token, scrolled down or not) names the holder. On the simulator there is
no ARM button."""
from __future__ import annotations

import re

import httpx
import pytest

from support.console import Console, new_token
from support.dashboard import ARTIFACTS, Page
from support.emulators import EmulatorProcess
from support.users import add_user, bearer

pytestmark = pytest.mark.browser

VIEWPORT = {"width": 1366, "height": 768}


@pytest.fixture(scope="module")
def arm_dashboard_console(tmp_path_factory):
    """A hardware-mode console (the UDP emulator) with operators alice and bob."""
    base = tmp_path_factory.mktemp("arm-dashboard")
    emulator = EmulatorProcess(base)
    data = base / "data"
    tokens = {name: add_user(data, name, "operator") for name in ("alice", "bob")}
    try:
        console = Console(data, new_token(), ["--hardware", emulator.url, "--no-viewer"], base / "console.log")
    except BaseException:
        emulator.stop()
        raise
    console.tokens = tokens
    yield console
    console.stop()
    emulator.stop()


def _page(browser, console, who: str | None) -> Page:
    p = Page(browser, console.url, console.tokens[who] if who else None)
    p.page.set_viewport_size(VIEWPORT)
    return p


def _control(console) -> dict:
    return httpx.get(console.url + "/api/control", timeout=10).json()


def _nobody_in_control(console) -> None:
    with httpx.Client(base_url=console.url, headers=bearer(console.token), timeout=20) as c:
        assert c.post("/api/control/take", json={"force": True}).status_code == 200
        if c.get("/api/state").json()["state"] == "halted":
            assert c.post("/api/halt/reset").status_code == 200
        assert c.post("/api/control/release").status_code == 200


def _in_viewport(page, selector: str) -> None:
    box = page.locator(selector).bounding_box()
    assert box is not None, selector
    assert box["x"] >= 0 and box["y"] >= 0 and box["x"] + box["width"] <= VIEWPORT["width"] + 0.5, box
    assert box["y"] + box["height"] <= VIEWPORT["height"] + 0.5, box


def test_arm_button_on_hardware_counts_down_and_is_used_by_park(browser, arm_dashboard_console):
    console = arm_dashboard_console
    _nobody_in_control(console)
    d = _page(browser, console, "alice")
    try:
        page = d.page
        d.wait_state("idle", "done", "parked")
        arm = page.locator("[data-testid=arm-btn]")
        arm.wait_for(state="visible", timeout=10000)
        assert arm.inner_text() == "ARM" and arm.is_disabled()        # nobody in control yet
        assert "only the user in control may arm" in arm.get_attribute("title")
        page.click("[data-testid=control-btn]")                       # take
        page.wait_for_function("!document.getElementById('arm-btn').disabled", timeout=5000)
        _in_viewport(page, "[data-testid=arm-btn]")
        _in_viewport(page, "[data-testid=run-btn]")
        assert page.evaluate("document.documentElement.scrollWidth") <= VIEWPORT["width"]

        arm.click()
        page.wait_for_function("document.getElementById('arm-btn').dataset.armed === 'true'", timeout=5000)
        first = int(re.fullmatch(r"ARMED (\d+) s", arm.inner_text()).group(1))
        assert 25 <= first <= 30
        assert _control(console)["armed"] is True
        page.wait_for_function(f"/ARMED (\\d+) s/.exec(document.getElementById('arm-btn').textContent)?.[1] < {first}",
                               timeout=5000)                          # it counts down
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "control-armed-1366x768.png"))

        page.click("[data-testid=park-btn]")
        page.wait_for_function("document.getElementById('arm-btn').dataset.armed === 'false'", timeout=5000)
        assert arm.inner_text() == "ARM"
        assert _control(console)["armed"] is False
        d.wait_state("parking", "parked", timeout_ms=30000)
    finally:
        d.close()


def test_hand_over_from_the_page_and_every_page_names_the_holder(browser, arm_dashboard_console):
    console = arm_dashboard_console
    _nobody_in_control(console)
    pages = {who: _page(browser, console, who) for who in ("alice", "bob", None)}
    try:
        alice = pages["alice"].page
        for p in pages.values():
            p.page.wait_for_function("document.getElementById('control-holder').textContent === 'Control: nobody'",
                                     timeout=10000)
        alice.click("[data-testid=control-btn]")                     # take
        alice.wait_for_function("document.getElementById('control-holder').textContent === 'Control: you (alice)'",
                                timeout=5000)
        assert alice.is_visible("[data-testid=handover-btn]")
        alice.click("[data-testid=handover-btn]")
        alice.fill("[data-testid=handover-to]", "bob")
        alice.click("[data-testid=handover-ok]")
        expected = {"alice": "Control: bob", "bob": "Control: you (bob)", None: "Control: bob"}
        for who, p in pages.items():
            p.page.wait_for_function("t => document.getElementById('control-holder').textContent === t",
                                     arg=expected[who], timeout=5000)
            p.page.evaluate("window.scrollTo(0, document.body.scrollHeight)")   # the header stays in view
            _in_viewport(p.page, "[data-testid=control-holder]")
        assert _control(console)["holder"] == "bob"
        assert not alice.is_visible("[data-testid=handover-btn]")    # alice no longer holds it
        assert pages["bob"].page.is_visible("[data-testid=handover-btn]")
        assert not pages[None].page.is_visible("[data-testid=handover-btn]")   # no token

        # A refused hand-over (no such user) says why and changes nothing.
        bob = pages["bob"].page
        bob.click("[data-testid=handover-btn]")
        bob.fill("[data-testid=handover-to]", "nosuchuser")
        bob.click("[data-testid=handover-ok]")
        bob.wait_for_function("(document.getElementById('control-holder').dataset.refused || '').includes('nosuchuser')",
                              timeout=5000)
        assert _control(console)["holder"] == "bob"
    finally:
        for p in pages.values():
            p.close()


def test_no_arm_button_on_the_simulator(browser, browser_console):
    d = Page(browser, browser_console, None)
    try:
        d.page.set_viewport_size(VIEWPORT)
        d.wait_state("idle", "done", "parked")
        d.page.wait_for_function("window.dashboard && window.dashboard.frames >= 3", timeout=15000)
        assert httpx.get(browser_console + "/api/control").json()["arm_required"] is False
        assert not d.page.is_visible("[data-testid=arm-btn]")
    finally:
        d.close()
