"""The arm step on live hardware, through a real console driving the UDP I/O unit's emulator over
loopback: a motion command needs the holder's arm (409 "not armed" otherwise, nothing moves),
the arm is used by one command, given back when the command is refused, expires after
--arm-timeout, and any halt or reset drops it; only the holder may arm; the journal says who."""
from __future__ import annotations

import secrets
import time

import httpx
import pytest

from support.console import Console
from support.emulators import EmulatorProcess
from support.users import add_user, bearer

pytestmark = pytest.mark.slow   # a console and an emulator process for the module

NOT_ARMED = "not armed: arm the platform first (POST /api/control/arm)"
ARM_TIMEOUT_S = 3.0


@pytest.fixture(scope="module")
def arm_console(tmp_path_factory):
    """A console on the UDP emulator (hardware mode) with two operators, arms lasting 3 s."""
    base = tmp_path_factory.mktemp("arm-console")
    emulator = EmulatorProcess(base)
    data = base / "data"
    tokens = {name: add_user(data, name, "operator") for name in ("alice", "bob")}
    try:
        console = Console(data, secrets.token_urlsafe(24), ["--hardware", emulator.url, "--no-viewer",
                                                             "--arm-timeout", f"{ARM_TIMEOUT_S:g}"],
                          base / "console.log")
    except BaseException:
        emulator.stop()
        raise
    console.tokens = tokens
    yield console
    console.stop()
    emulator.stop()


def client(console, who: str) -> httpx.Client:
    return httpx.Client(base_url=console.url, headers=bearer(console.tokens[who]), timeout=20.0)


def control(console) -> dict:
    return httpx.get(console.url + "/api/control", timeout=10).json()


def at_rest(console) -> None:
    """alice in control, the console idle or parked, not armed."""
    with client(console, "alice") as c:
        assert c.post("/api/control/take").status_code == 200
        if c.get("/api/state").json()["state"] == "halted":
            assert c.post("/api/halt/reset").status_code == 200
    console.wait_state(("idle", "parked"), timeout=30)


def test_on_hardware_arm_is_required_and_a_motion_command_without_it_moves_nothing(arm_console):
    at_rest(arm_console)
    status = control(arm_console)
    assert status["arm_required"] is True and status["armed"] is False and status["armed_until"] is None
    assert status["arm_timeout_s"] == ARM_TIMEOUT_S
    before = httpx.get(arm_console.url + "/api/state").json()["state"]
    with client(arm_console, "alice") as c:
        for path, body in (("/api/park", None), ("/api/engage", None),
                           ("/api/stream/start", {"controller": "constant"}),
                           ("/api/runs", {"trajectory_id": "nonexistent", "controller": "constant"})):
            r = c.post(path, json=body)
            assert r.status_code == 409, (path, r.text)
            assert r.json()["detail"] == {"message": NOT_ARMED, "field": "armed", "value": False}, path
    assert httpx.get(arm_console.url + "/api/state").json()["state"] == before


def test_only_the_holder_arms_and_the_journal_names_them(arm_console):
    at_rest(arm_console)
    with client(arm_console, "bob") as c:
        r = c.post("/api/control/arm")
        assert r.status_code == 409
        assert "bob is not in control (alice is)" in r.json()["message"]
    assert control(arm_console)["armed"] is False
    with client(arm_console, "alice") as c:
        t0 = time.time()
        r = c.post("/api/control/arm")
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["armed"] is True and body["holder"] == "alice"
        assert t0 + ARM_TIMEOUT_S - 1.0 <= body["armed_until"] <= time.time() + ARM_TIMEOUT_S + 0.5
        events = c.get("/api/events", params={"kind": "command", "limit": 50}).json()
    armed = [e for e in events if e["data"].get("control") == "arm"]
    assert armed and armed[0]["data"]["user"] == "alice" and "armed by alice" in armed[0]["message"]


def test_an_arm_is_used_by_one_motion_command(arm_console):
    at_rest(arm_console)
    with client(arm_console, "alice") as c:
        assert c.post("/api/control/arm").status_code == 200
        r = c.post("/api/park")
        assert r.status_code == 200, r.text
        assert control(arm_console)["armed"] is False
        arm_console.wait_state(("parked",), timeout=60)
        r = c.post("/api/park")
        assert r.status_code == 409 and r.json()["message"] == NOT_ARMED
        events = c.get("/api/events", params={"kind": "command", "limit": 50}).json()
    assert any(e["data"].get("control") == "arm used" and e["data"].get("command") == "park" for e in events)


def test_a_refused_command_gives_the_arm_back(arm_console):
    at_rest(arm_console)
    with client(arm_console, "alice") as c:
        assert c.post("/api/control/arm").status_code == 200
        far = {"x": 0.0, "y": 0.0, "z": 500.0, "alpha": 0.0, "beta": 0.0, "gamma": 0.0}
        r = c.post("/api/move", json={"pose": far})
        assert r.status_code == 422, r.text
        assert control(arm_console)["armed"] is True
        r = c.post("/api/stream/start", json={"controller": "constant"})   # not from holding: 409
        assert r.status_code == 409 and r.json()["message"] != NOT_ARMED
        assert control(arm_console)["armed"] is True


def test_an_arm_expires(arm_console):
    at_rest(arm_console)
    with client(arm_console, "alice") as c:
        assert c.post("/api/control/arm").status_code == 200
        time.sleep(ARM_TIMEOUT_S + 0.3)
        assert control(arm_console)["armed"] is False
        r = c.post("/api/park")
        assert r.status_code == 409 and r.json()["message"] == NOT_ARMED


def test_a_halt_disarms_and_arming_while_halted_is_refused(arm_console):
    at_rest(arm_console)
    with client(arm_console, "alice") as c:
        assert c.post("/api/control/arm").status_code == 200
        assert httpx.post(arm_console.url + "/api/halt").status_code == 200   # anyone, no token
        assert control(arm_console)["armed"] is False
        r = c.post("/api/control/arm")
        assert r.status_code == 409 and "reset the halt first" in r.json()["message"]
        assert c.post("/api/halt/reset").status_code == 200
        assert c.post("/api/park").json()["message"] == NOT_ARMED
