"""The standing alarms and the holder of control kept across a restart of the console process on
the same data directory (SIGKILL or a graceful stop): the alarm is back with its id, raised time
and still unacknowledged (or acknowledged, with by whom), the holder is back with since; the file
is mode 0600; a corrupt file is logged and ignored, the console starts anyway."""
from __future__ import annotations

import json
import os
import stat

import httpx
import pytest

from support.users import add_user, bearer, users_cli
from support.wait import wait_until

pytestmark = pytest.mark.slow   # console processes

ARGS = ("--plant", "ideal", "--no-viewer")


def kept(data) -> dict:
    return json.loads((data / "console_state.json").read_text())


def _raise_alarm_and_take_control(console, token: str, data) -> tuple[dict, dict]:
    with httpx.Client(base_url=console.url, headers=bearer(token), timeout=20.0) as c:
        assert c.post("/api/control/take").status_code == 200
        assert c.post("/api/halt").status_code == 200
        alarm = wait_until(lambda: next(iter(c.get("/api/alarms").json()), None), timeout=10, what="the halt's alarm")
        control = c.get("/api/control").json()
    wait_until(lambda: (data / "console_state.json").exists() and kept(data)["alarms"]
               and kept(data)["control"].get("holder") == "alice", timeout=10, what="the kept state written")
    return alarm, control


def _alarm(c, alarm_id: str) -> dict:
    return next(a for a in c.get("/api/alarms").json() if a["id"] == alarm_id)


@pytest.mark.parametrize("how", ["kill", "stop"])
def test_alarm_and_holder_are_back_after_a_restart(start_console, tmp_path, how):
    data = tmp_path / "data"
    token = add_user(data, "alice", "operator")
    first = start_console(*ARGS, data_dir=data)
    alarm, control = _raise_alarm_and_take_control(first, token, data)
    assert stat.S_IMODE(os.stat(data / "console_state.json").st_mode) == 0o600
    first.kill() if how == "kill" else first.stop()

    second = start_console(*ARGS, data_dir=data)
    with httpx.Client(base_url=second.url, headers=bearer(token), timeout=20.0) as c:
        back = c.get("/api/control").json()
        assert back["holder"] == "alice" and back["since"] == pytest.approx(control["since"])
        assert back["armed"] is False
        alarms = {a["id"]: a for a in c.get("/api/alarms").json()}
        assert alarm["id"] in alarms
        again = alarms[alarm["id"]]
        assert again["acknowledged"] is None and again["raised"] == pytest.approx(alarm["raised"])
        assert again["text"] == alarm["text"] and again["cause"] == alarm["cause"]
        # The new loop is not halted: the restored halt alarm is cleared, and stands until acknowledged.
        wait_until(lambda: _alarm(c, alarm["id"])["cleared"] is not None, timeout=10,
                   what="the restored halt alarm cleared")
        assert c.post(f"/api/alarms/{alarm['id']}/ack").json()["acknowledged_by"] == "alice"
        events = c.get("/api/events", params={"kind": "command", "limit": 50}).json()
        assert any(e["data"].get("control") == "restore" and e["data"].get("user") == "alice" for e in events)
        # The same cause raises a new alarm, its id after the restored one's.
        assert c.post("/api/halt").status_code == 200
        fresh = wait_until(lambda: next((a for a in c.get("/api/alarms").json() if a["id"] != alarm["id"]), None),
                           timeout=10, what="a new alarm")
        assert int(fresh["id"][1:]) > int(alarm["id"][1:])


def test_a_corrupt_kept_file_is_ignored(start_console, tmp_path):
    data = tmp_path / "data"
    data.mkdir(parents=True)
    (data / "console_state.json").write_bytes(b"{not json\xff")
    console = start_console(*ARGS, data_dir=data)
    assert httpx.get(console.url + "/api/control").json()["holder"] is None
    assert httpx.get(console.url + "/api/alarms").json() == []
    assert "kept console state" in console.log()


def test_a_restored_holder_who_was_revoked_is_not_restored(start_console, tmp_path):
    data = tmp_path / "data"
    token = add_user(data, "alice", "operator")
    first = start_console(*ARGS, data_dir=data)
    _raise_alarm_and_take_control(first, token, data)
    first.kill()
    assert users_cli(data, "revoke", "alice").returncode == 0
    second = start_console(*ARGS, data_dir=data)
    assert httpx.get(second.url + "/api/control").json()["holder"] is None
    assert len(httpx.get(second.url + "/api/alarms").json()) == 1
