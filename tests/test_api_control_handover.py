"""Explicit hand-over of control through a real console on the simulator: the holder or an
engineer makes a named operator or engineer the holder (journaled with both names); an unknown,
revoked or observer user is refused (404 / 422, nothing changed), as is a caller who neither holds
control nor is an engineer (409). On the simulator no arm is needed."""
from __future__ import annotations

import secrets

import httpx
import pytest

from support.console import Console
from support.users import add_user, bearer, users_cli

pytestmark = pytest.mark.slow   # a console process for the module


@pytest.fixture(scope="module")
def handover_console(tmp_path_factory):
    base = tmp_path_factory.mktemp("handover-console")
    data = base / "data"
    tokens = {name: add_user(data, name, role) for name, role in
              (("alice", "operator"), ("bob", "operator"), ("olga", "observer"), ("eve", "engineer"),
               ("rick", "operator"))}
    assert users_cli(data, "revoke", "rick").returncode == 0
    console = Console(data, secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer"], base / "console.log")
    console.tokens = tokens
    yield console
    console.stop()


def client(console, who: str) -> httpx.Client:
    token = console.token if who == "console" else console.tokens[who]
    return httpx.Client(base_url=console.url, headers=bearer(token), timeout=20.0)


def control(console) -> dict:
    return httpx.get(console.url + "/api/control", timeout=10).json()


def held_by(console, name: str) -> None:
    with client(console, "console") as c:
        assert c.post("/api/control/take", json={"force": True}).status_code == 200
        if name != "console":
            assert c.post("/api/control/hand_over", json={"to": name}).status_code == 200
    assert control(console)["holder"] == name


def test_the_holder_hands_over_and_the_journal_names_both(handover_console):
    held_by(handover_console, "alice")
    with client(handover_console, "alice") as c:
        r = c.post("/api/control/hand_over", json={"to": "bob"})
        assert r.status_code == 200, r.text
        assert r.json()["holder"] == "bob" and r.json()["armed"] is False
        events = c.get("/api/events", params={"kind": "command", "limit": 50}).json()
    assert control(handover_console)["holder"] == "bob"
    e = next(e for e in events if e["data"].get("control") == "hand over")
    assert e["data"]["from"] == "alice" and e["data"]["to"] == "bob" and e["data"]["user"] == "alice"
    assert "from alice to bob" in e["message"]
    with client(handover_console, "alice") as c:   # alice no longer holds it: her park is refused
        r = c.post("/api/park")
        assert r.status_code == 409 and r.json()["detail"]["value"] == "bob"


def test_an_engineer_hands_over_whoever_holds_control(handover_console):
    held_by(handover_console, "alice")
    with client(handover_console, "eve") as c:
        r = c.post("/api/control/hand_over", json={"to": "bob"})
        assert r.status_code == 200, r.text
    assert control(handover_console)["holder"] == "bob"


def test_neither_holder_nor_engineer_is_refused(handover_console):
    held_by(handover_console, "alice")
    with client(handover_console, "bob") as c:
        r = c.post("/api/control/hand_over", json={"to": "bob"})
        assert r.status_code == 409
        assert "bob is not in control (alice is)" in r.json()["message"]
    with client(handover_console, "olga") as c:   # an observer may not even ask
        assert c.post("/api/control/hand_over", json={"to": "bob"}).status_code == 403
    assert control(handover_console)["holder"] == "alice"


@pytest.mark.parametrize("to, status, says", [
    ("nosuchuser", 404, "no active user 'nosuchuser'"),
    ("rick", 404, "no active user 'rick'"),
    ("olga", 422, "olga has the observer role"),
])
def test_hand_over_to_someone_who_may_not_hold_control_changes_nothing(handover_console, to, status, says):
    held_by(handover_console, "alice")
    with client(handover_console, "alice") as c:
        r = c.post("/api/control/hand_over", json={"to": to})
    assert r.status_code == status, r.text
    assert says in r.json()["message"]
    assert r.json()["detail"]["field"] == "to" and r.json()["detail"]["value"] == to
    assert control(handover_console)["holder"] == "alice"


@pytest.mark.parametrize("body", [{}, {"to": ""}, {"to": 3}, {"to": "x" * 65}, {"to": "bob", "force": True}])
def test_a_malformed_hand_over_is_422_and_changes_nothing(handover_console, body):
    held_by(handover_console, "alice")
    with client(handover_console, "alice") as c:
        r = c.post("/api/control/hand_over", json=body)
    assert r.status_code == 422, r.text
    assert control(handover_console)["holder"] == "alice"


def test_on_the_simulator_no_arm_is_needed(handover_console):
    held_by(handover_console, "alice")
    status = control(handover_console)
    assert status["arm_required"] is False and status["armed"] is False
    with client(handover_console, "alice") as c:
        state = c.get("/api/state").json()["state"]
        if state == "halted":
            assert c.post("/api/halt/reset").status_code == 200
        r = c.post("/api/park")
        assert r.status_code == 200, r.text
