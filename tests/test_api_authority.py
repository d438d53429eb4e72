"""Named operators, roles and control authority through a real console on loopback.

Per-person tokens issued and revoked by `stewart-console users` (stored hashed, file 0600), a
role per command (403 naming the role), one user in control (409 naming the holder), the halt
open to anyone and reset by the holder or an engineer, the journal naming who did what; and the
hostile or clumsy cases: unknown role, duplicate, empty, enormous or reserved names, a user
revoked mid-session, take while held, release by a non-holder, force by a non-engineer."""
from __future__ import annotations

import json
import os
import secrets
import stat
import subprocess
import sys
import time

import httpx
import pytest
import websockets.sync.client as ws_client

from support import REPO
from support.console import Console
from support.users import add_user, bearer, users_cli
from support.wait import wait_until as wait_for

pytestmark = pytest.mark.slow   # a process of the console script per test

SETTLED = ("idle", "done", "parked", "holding", "halted", "streaming")
NEUTRAL = {"x": 0.0, "y": 0.0, "z": 95.0, "alpha": 0.0, "beta": 0.0, "gamma": 0.0}




@pytest.fixture(scope="module")
def team(tmp_path_factory):
    """A console whose data directory has four named users before it starts."""
    base = tmp_path_factory.mktemp("authority-console")
    data = base / "data"
    tokens = {name: add_user(data, name, role) for name, role in
              (("alice", "operator"), ("bob", "operator"), ("olga", "observer"), ("eve", "engineer"))}
    console = Console(data, secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer"], base / "console.log")
    console.tokens = tokens
    yield console
    console.stop()


def client(console, who: str | None) -> httpx.Client:
    if who is None:
        return httpx.Client(base_url=console.url, timeout=20.0)
    token = console.token if who == "console" else console.tokens[who]
    return httpx.Client(base_url=console.url, headers=bearer(token), timeout=20.0)


def holder(console) -> str | None:
    return httpx.get(console.url + "/api/control").json()["holder"]



def release_all(console) -> None:
    """Nobody in control and the console at rest or holding (the state other tests start from)."""
    if holder(console) is not None:
        with client(console, "console") as c:
            assert c.post("/api/control/take", json={"force": True}).status_code == 200
            if c.get("/api/state").json()["state"] == "streaming":
                assert c.post("/api/stream/stop").status_code == 200
            if c.get("/api/state").json()["state"] == "halted":
                assert c.post("/api/halt/reset").status_code == 200
            assert c.post("/api/control/release").status_code == 200
    assert holder(console) is None


def events(console, **params) -> list[dict]:
    return httpx.get(console.url + "/api/events", params={"limit": 200, **params}).json()


# --- the users command --------------------------------------------------------------------------

def test_users_add_list_revoke_store_only_hashes(tmp_path):
    data = tmp_path / "data"
    token = add_user(data, "alice", "operator")
    assert len(token) >= 40  # 32 random bytes, URL-safe
    path = data / "users.json"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    text = path.read_text()
    assert token not in text
    import hashlib
    assert hashlib.sha256(token.encode()).hexdigest() in text
    listed = users_cli(data, "list")
    assert listed.returncode == 0 and "alice\toperator" in listed.stdout and "active" in listed.stdout
    assert token not in listed.stdout
    out = users_cli(data, "revoke", "alice")
    assert out.returncode == 0 and "revoked" in out.stdout
    assert "revoked" in users_cli(data, "list").stdout
    # The name may be issued again after revocation; the old token stays dead.
    token2 = add_user(data, "alice", "engineer")
    assert token2 != token
    assert not any(f.name.endswith(".tmp") for f in data.iterdir())


@pytest.mark.parametrize("args, words", [
    (("add", "mallory", "--role", "admin"), ("role", "'admin'", "observer, operator, engineer")),
    (("add", "", "--role", "operator"), ("name", "non-empty")),
    (("add", "x" * 10_000, "--role", "operator"), ("10000 characters", "limit of 64")),
    (("add", "bad name;rm", "--role", "operator"), ("letters, digits",)),
    (("add", "-rf", "--role", "operator"), ()),
    (("add", "console", "--role", "engineer"), ("reserved",)),
    (("revoke", "nobody"), ("no such user",)),
])
def test_users_refuses_bad_names_and_roles_and_changes_nothing(tmp_path, args, words):
    data = tmp_path / "data"
    add_user(data, "alice", "operator")
    before = (data / "users.json").read_bytes()
    out = users_cli(data, *args)
    assert out.returncode == 2, (out.stdout, out.stderr)
    for w in words:
        assert w in out.stderr, out.stderr
    assert len(out.stderr) < 1000  # an enormous name is not echoed in full
    assert (data / "users.json").read_bytes() == before


def test_users_added_at_once_by_several_processes_are_all_kept(tmp_path):
    data = tmp_path / "data"
    procs = [subprocess.Popen([sys.executable, "-m", "server.cli", "users", "add", f"op{i}", "--role", "operator",
                               "--data", str(data)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(6)]
    tokens = []
    for p in procs:
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        tokens.append(out.split()[-1])
    from server.persistence.users import UserStore
    store = UserStore(data)
    assert sorted(u["name"] for u in store.list()) == [f"op{i}" for i in range(6)]
    assert [store.authenticate(t).name for t in tokens] == [f"op{i}" for i in range(6)]
    assert store.authenticate(tokens[0] + "x") is None and store.authenticate("") is None


def test_users_refuses_a_duplicate_name(tmp_path):
    data = tmp_path / "data"
    token = add_user(data, "alice", "operator")
    before = (data / "users.json").read_bytes()
    for name in ("alice", "ALICE"):
        out = users_cli(data, "add", name, "--role", "engineer")
        assert out.returncode == 2 and "exists" in out.stderr, out.stderr
    assert (data / "users.json").read_bytes() == before
    assert token not in before.decode()


# --- roles over HTTP ----------------------------------------------------------------------------

def test_each_token_names_its_user_and_role(team):
    for who, role in (("alice", "operator"), ("olga", "observer"), ("eve", "engineer"), ("console", "engineer")):
        with client(team, who) as c:
            s = c.get("/api/session").json()
            assert (s["user"], s["role"]) == (who, role)
            assert s["named_users"] == 4 and not s["single_user"] and s["loopback_only"]
    with client(team, None) as c:
        assert c.get("/api/session").json()["user"] is None
        assert c.get("/api/session", headers=bearer("not-a-token")).json()["user"] is None


def test_an_observer_reads_but_may_not_move_nor_configure(team):
    release_all(team)
    with client(team, "olga") as c:
        assert c.get("/api/state").status_code == 200
        for method, path, body in (("POST", "/api/park", None), ("POST", "/api/engage", None),
                                   ("POST", "/api/control/take", {}), ("POST", "/api/halt/reset", None)):
            r = c.request(method, path, json=body)
            assert r.status_code == 403, (path, r.text)
            detail = r.json()["detail"]
            assert "needs the operator role" in detail["message"] and "olga is an observer" in detail["message"]
            assert detail["field"] == "role" and detail["value"] == "observer" and detail["limit"] == "operator"
    assert holder(team) is None


def test_an_operator_may_not_configure(team):
    release_all(team)
    before = httpx.get(team.url + "/api/safety/threshold").json()
    with client(team, "alice") as c:
        r = c.put("/api/safety/threshold", json={"cond_halt": 700.0})
        assert r.status_code == 403 and "needs the engineer role" in r.json()["message"], r.text
        r = c.put("/api/payload", json={"masses": []})
        assert r.status_code == 403 and "engineer" in r.json()["message"]
    assert httpx.get(team.url + "/api/safety/threshold").json() == before
    assert holder(team) is None


def test_the_journal_names_who_did_each_thing(team):
    release_all(team)
    with client(team, "eve") as c:
        cond = httpx.get(team.url + "/api/safety/threshold").json()["cond_halt"]
        assert c.put("/api/safety/threshold", json={"cond_halt": cond}).status_code == 200
        assert c.post("/api/control/release").status_code == 200
    with client(team, "olga") as c:
        assert c.post("/api/park").status_code == 403

    def found():
        evs = events(team)
        put = [e for e in evs if e["kind"] == "command" and e["data"].get("endpoint") == "put_threshold"]
        refused = [e for e in evs if e["kind"] == "refused" and e["data"].get("user") == "olga"]
        taken = [e for e in evs if "control taken by eve with their first command" in e["message"]]
        return put and refused and taken and (put, refused)
    put, refused = wait_for(found, 5.0, "the journal's events naming eve and olga")
    assert put[0]["data"]["user"] == "eve" and put[0]["data"]["role"] == "engineer" and "by eve" in put[0]["message"]
    assert "by olga" in refused[0]["message"] and refused[0]["data"]["status"] == 403


def test_a_user_revoked_mid_session_is_refused_at_once(team):
    token = add_user(team.data_dir, "carol", "operator")
    with httpx.Client(base_url=team.url, headers=bearer(token), timeout=20.0) as c:
        assert c.get("/api/session").json()["user"] == "carol"
        assert c.post("/api/control/take").status_code == 200
        assert holder(team) == "carol"
        assert users_cli(team.data_dir, "revoke", "carol").returncode == 0
        r = c.post("/api/control/release")
        assert r.status_code == 401, r.text
        assert c.post("/api/park").status_code == 401
        assert c.get("/api/session").json()["user"] is None
        with ws_client.connect(team.url.replace("http", "ws") + "/ws/stream", open_timeout=10) as ws:
            ws.send(json.dumps({"token": token}))
            with pytest.raises(Exception):
                ws.recv(timeout=5)
    # Still in control on paper: an engineer takes it over.
    with client(team, "eve") as c:
        assert c.post("/api/control/take", json={"force": True}).json()["holder"] == "eve"
        assert c.post("/api/control/release").status_code == 200


def test_the_console_token_stays_an_engineers(team):
    release_all(team)
    with client(team, "console") as c:
        r = c.post("/api/control/take")
        assert r.status_code == 200 and r.json()["holder"] == "console"
        assert c.post("/api/control/release").json()["holder"] is None


# --- control authority --------------------------------------------------------------------------

def test_first_motion_command_takes_control_and_others_are_refused(team):
    release_all(team)
    with client(team, "alice") as alice, client(team, "bob") as bob:
        state = team.wait_state(SETTLED, 40)["state"]
        if state != "holding":
            r = alice.post("/api/engage")
            assert r.status_code == 200, r.text
        else:
            assert alice.post("/api/control/take").status_code == 200
        assert holder(team) == "alice"
        control = alice.get("/api/control").json()
        assert control["since"] is not None and control["idle_release_s"] > 0
        team.wait_state(("holding",), 40)
        for method, path, body in (("POST", "/api/move", {"pose": NEUTRAL}), ("POST", "/api/park", None),
                                   ("POST", "/api/stream/start", {}), ("POST", "/api/engage", None)):
            r = bob.request(method, path, json=body)
            assert r.status_code == 409, (path, r.text)
            assert "alice is in control" in r.json()["message"] and r.json()["detail"]["value"] == "alice"
        assert team.wait_state(("holding",), 1)["state"] == "holding"
        # Take while held; release by a non-holder; force by an operator.
        r = bob.post("/api/control/take")
        assert r.status_code == 409 and "alice is in control" in r.json()["message"]
        r = bob.post("/api/control/take", json={"force": True})
        assert r.status_code == 409 and "engineer role" in r.json()["message"]
        r = bob.post("/api/control/release")
        assert r.status_code == 409 and "bob is not in control" in r.json()["message"]
        r = bob.post("/api/control/take", json={"force": "yes"})
        assert r.status_code == 422 and "force" in r.text
        assert holder(team) == "alice"
        # The holder's own command is accepted.
        assert alice.post("/api/move", json={"pose": NEUTRAL, "speed_scale": 0.5}).status_code == 200
    taken = [e for e in events(team) if "control taken by alice" in e["message"]]
    assert taken


def test_a_second_operator_cannot_stop_anothers_stream_nor_steer_it(team):
    release_all(team)
    with client(team, "alice") as alice, client(team, "bob") as bob:
        if team.wait_state(SETTLED, 40)["state"] != "holding":
            assert alice.post("/api/engage").status_code == 200
        team.wait_state(("holding",), 40)
        r = alice.post("/api/stream/start", json={})
        assert r.status_code == 200, r.text
        assert holder(team) == "alice"
        r = bob.post("/api/stream/stop")
        assert r.status_code == 409 and "alice is in control" in r.json()["message"]
        with ws_client.connect(team.url.replace("http", "ws") + "/ws/stream", open_timeout=10) as ws:
            ws.send(json.dumps({"token": team.tokens["bob"]}))
            ws.send(json.dumps({"pose": NEUTRAL}))
            reply = json.loads(ws.recv(timeout=5))
            assert reply["followed"] is False and "bob is not in control" in reply["reason"]
        with ws_client.connect(team.url.replace("http", "ws") + "/ws/stream", open_timeout=10) as ws:
            ws.send(json.dumps({"token": team.tokens["olga"]}))
            with pytest.raises(Exception):
                ws.recv(timeout=5)
        assert alice.get("/api/state").json()["state"] == "streaming"
        assert alice.post("/api/stream/stop").status_code == 200


def test_anyone_halts_only_the_holder_or_an_engineer_resets(team):
    release_all(team)
    with client(team, "alice") as alice, client(team, "bob") as bob, client(team, "eve") as eve:
        assert alice.post("/api/control/take").status_code == 200
        assert httpx.post(team.url + "/api/halt").status_code == 200  # no token
        team.wait_state(("halted",), 5)
        r = bob.post("/api/halt/reset")
        assert r.status_code == 409 and "alice is in control" in r.json()["message"], r.text
        assert team.wait_state(("halted",), 1)["state"] == "halted"
        assert alice.post("/api/halt/reset").status_code == 200
        assert bob.post("/api/halt").status_code == 200
        team.wait_state(("halted",), 5)
        r = eve.post("/api/halt/reset")  # an engineer may, without taking control
        assert r.status_code == 200, r.text
        assert holder(team) == "alice"


def test_an_engineer_takes_control_by_force_journaled(team):
    release_all(team)
    with client(team, "alice") as alice, client(team, "eve") as eve:
        assert alice.post("/api/control/take").status_code == 200
        r = eve.post("/api/control/take")
        assert r.status_code == 409 and "alice" in r.json()["message"]
        r = eve.post("/api/control/take", json={"force": True})
        assert r.status_code == 200 and r.json()["holder"] == "eve"
        r = alice.post("/api/park")
        assert r.status_code == 409 and "eve is in control" in r.json()["message"]
        assert eve.post("/api/control/release").status_code == 200
    forced = wait_for(lambda: [e for e in events(team) if "from alice by force" in e["message"]], 5.0,
                      "the journaled forced take")
    assert forced[0]["data"]["previous"] == "alice" and forced[0]["data"]["user"] == "eve"


def test_a_refused_command_takes_no_control(team):
    release_all(team)
    with client(team, "alice") as alice:
        r = alice.post("/api/move", json={"pose": {"x": 0}})
        assert r.status_code == 422
        r = alice.post("/api/runs", json={"trajectory_id": "none", "gain": 1e9})
        assert r.status_code == 422
    assert holder(team) is None


def test_control_is_released_after_the_idle_time_at_rest(start_console):
    console = start_console("--plant", "ideal", "--no-viewer", "--control-idle", "1")
    with console.client() as c:
        assert c.post("/api/control/take").json()["holder"] == "console"
        wait_for(lambda: holder(console) is None, 10.0, "the idle release")
        released = wait_for(lambda: [e for e in events(console) if "sent no command for 1 s" in e["message"]], 5.0,
                            "the journaled idle release")
        assert released[0]["data"]["user"] == "console"
        # A single user carries on as before: the next command takes control again.
        assert c.post("/api/park").status_code == 200
        assert holder(console) == "console"


def test_a_single_user_console_says_so(start_console):
    console = start_console("--plant", "ideal", "--no-viewer")
    s = httpx.get(console.url + "/api/session", headers=console.headers).json()
    assert s == {"user": "console", "role": "engineer", "named_users": 0, "loopback_only": True, "single_user": True}
    assert not (console.data_dir / "users.json").exists()
    assert os.path.isdir(console.data_dir)
