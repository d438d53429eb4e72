"""Alarms held by the server, through a real console on loopback: one per cause with priority,
raised / cleared / acknowledged times and who acknowledged, shelving with a time limit, the
standing ids in every telemetry frame, everything journaled; bad ids, minutes and roles refused
without changing anything."""
from __future__ import annotations

import json
import secrets
import time

import httpx
import pytest
import websockets.sync.client as ws_client

from support.console import Console
from support.users import add_user, bearer
from support.wait import wait_until as wait_for


@pytest.fixture(scope="module")
def alarms_console(tmp_path_factory):
    base = tmp_path_factory.mktemp("alarms-console")
    data = base / "data"
    tokens = {"alice": add_user(data, "alice", "operator"), "olga": add_user(data, "olga", "observer")}
    c = Console(data, secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer"], base / "console.log")
    c.tokens = tokens
    yield c
    c.stop()


def alarms(console) -> list[dict]:
    return httpx.get(console.url + "/api/alarms").json()


def frame(console) -> dict:
    with ws_client.connect(console.ws_url, open_timeout=10) as ws:
        return json.loads(ws.recv(timeout=5))


def wait_cleared(console, alarm_id: str) -> dict:
    return wait_for(lambda: next((a for a in alarms(console) if a["id"] == alarm_id and a["cleared"]), None), 5.0,
                    f"alarm {alarm_id} cleared")


def halt_and_reset_cycle(console, c: httpx.Client) -> dict:
    """Halt (no token); the alarm the halt raised."""
    assert httpx.post(console.url + "/api/halt").status_code == 200
    console.wait_state(("halted",), 5)
    return wait_for(lambda: next((a for a in alarms(console) if a["cleared"] is None), None), 5.0, "the halt's alarm")


def test_a_halt_raises_one_alarm_shared_by_every_client(alarms_console):
    with httpx.Client(base_url=alarms_console.url, headers=bearer(alarms_console.tokens["alice"]), timeout=20) as alice:
        alarm = halt_and_reset_cycle(alarms_console, alice)
        assert alarm["priority"] == "medium" and alarm["cause"].startswith("halt:operator halt")
        assert alarm["text"].startswith("halted: operator halt") and alarm["reason"] == "operator halt (REST)"
        assert alarm["raised"] > time.time() - 30 and alarm["acknowledged_by"] is None
        assert alarm["shelved_until"] is None and alarm["kind"] == "halt"
        f = frame(alarms_console)
        assert alarm["id"] in f["alarms"] and f["alarms_rev"] > 0
        # A second halt of the same cause while it stands: the same alarm.
        assert httpx.post(alarms_console.url + "/api/halt").status_code == 200
        assert [a["id"] for a in alarms(alarms_console) if a["cleared"] is None] == [alarm["id"]]
        # Reset: cleared, but it stands until acknowledged.
        assert alice.post("/api/halt/reset").status_code == 200
        cleared = wait_for(lambda: next((a for a in alarms(alarms_console) if a["id"] == alarm["id"] and a["cleared"]), None),
                           5.0, "the cleared alarm")
        assert cleared["acknowledged_by"] is None
        assert alarm["id"] in frame(alarms_console)["alarms"]
        # Acknowledged by alice: for everyone, journaled with her name.
        r = alice.post(f"/api/alarms/{alarm['id']}/ack")
        assert r.status_code == 200 and r.json()["acknowledged_by"] == "alice" and r.json()["acknowledged"]
        assert alarm["id"] not in frame(alarms_console)["alarms"]
        again = alice.post(f"/api/alarms/{alarm['id']}/ack").json()
        assert again["acknowledged"] == r.json()["acknowledged"]
        # The same cause once cleared and acknowledged: a new alarm.
        assert httpx.post(alarms_console.url + "/api/halt").status_code == 200
        new = wait_for(lambda: next((a for a in alarms(alarms_console) if a["cleared"] is None), None), 5.0, "a new alarm")
        assert new["id"] != alarm["id"]
        assert alice.post("/api/halt/reset").status_code == 200
        wait_cleared(alarms_console, new["id"])
        assert alice.post(f"/api/alarms/{new['id']}/ack").status_code == 200
    events = wait_for(lambda: [e for e in httpx.get(alarms_console.url + "/api/events", params={"kind": "alarm"}).json()
                               if "acknowledged by alice" in e["message"]], 5.0, "the journaled acknowledgement")
    assert events[0]["data"]["user"] == "alice"


def test_shelving_hides_an_alarm_for_a_limited_time(alarms_console):
    with httpx.Client(base_url=alarms_console.url, headers=bearer(alarms_console.tokens["alice"]), timeout=20) as alice:
        alarm = halt_and_reset_cycle(alarms_console, alice)
        path = f"/api/alarms/{alarm['id']}/shelve"
        limit = httpx.get(alarms_console.url + "/api/config").json()["console"]["alarm_max_shelve_min"]
        for body, words in (({"minutes": 0}, "minutes"), ({"minutes": limit * 10}, str(int(limit))),
                            ({"minutes": "ten"}, "minutes"), ({}, "minutes"), ({"minutes": 5, "x": 1}, "x")):
            r = alice.post(path, json=body)
            assert r.status_code == 422 and words in r.text, (body, r.text)
        assert alarms(alarms_console)[0]["shelved_until"] is None
        r = alice.post(path, json={"minutes": 30})
        assert r.status_code == 200, r.text
        until = r.json()["shelved_until"]
        assert abs(until - (time.time() + 1800)) < 60 and r.json()["shelved_by"] == "alice"
        assert alarm["id"] not in frame(alarms_console)["alarms"]
        assert alice.post("/api/halt/reset").status_code == 200
        wait_cleared(alarms_console, alarm["id"])
        assert alice.post(f"/api/alarms/{alarm['id']}/ack").status_code == 200
        r = alice.post(path, json={"minutes": 5})
        assert r.status_code == 409 and "nothing to shelve" in r.json()["message"]


def test_alarm_commands_refuse_bad_ids_and_roles(alarms_console):
    assert httpx.post(alarms_console.url + "/api/halt").status_code == 200
    alarm = wait_for(lambda: next((a for a in alarms(alarms_console) if a["cleared"] is None), None), 5.0, "an alarm")
    with httpx.Client(base_url=alarms_console.url, headers=bearer(alarms_console.tokens["olga"]), timeout=20) as olga:
        r = olga.post(f"/api/alarms/{alarm['id']}/ack")
        assert r.status_code == 403 and "operator role" in r.json()["message"]
    assert httpx.post(alarms_console.url + f"/api/alarms/{alarm['id']}/ack").status_code == 401
    with httpx.Client(base_url=alarms_console.url, headers=bearer(alarms_console.tokens["alice"]), timeout=20) as alice:
        r = alice.post("/api/alarms/A999999/ack")
        assert r.status_code == 404 and "A999999" in r.json()["message"]
        r = alice.post("/api/alarms/" + "x" * 5000 + "/ack")
        assert r.status_code == 422
        assert next(a for a in alarms(alarms_console) if a["id"] == alarm["id"])["acknowledged_by"] is None
        assert alice.post("/api/halt/reset").status_code == 200
        assert alice.post(f"/api/alarms/{alarm['id']}/ack").status_code == 200
