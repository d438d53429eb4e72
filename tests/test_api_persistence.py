"""Persistence across restarts of the server process, with the same --data directory.

Source: the console's requirements ("trajectories, runs, their reports and logs survive a restart of the server
(embedded SQLite ..., --data DIR); a run in progress when the process dies is marked as
interrupted on the next start, its log kept up to the last flushed cycle").
"""
from __future__ import annotations

import csv
import io
import json
import re
import time

import pytest
from support import REPO
from support.arming import arm
from support.emulators import EmulatorProcess
from support.runs import running_frame_after
from support.wait import wait_until
from websockets.sync.client import connect

from control_core.runtime.loop import LOG_COLUMNS

STATE = LOG_COLUMNS.index("state")
from server.persistence import Store

PAYLOAD = {"masses": [{"weight_kgf": 150.0, "position_cm": [56.0 * 0.9396926207859084, 56.0 * 0.3420201433256687, 0.0]}]}


def log_rows(client, run_id: str) -> list[list[str]]:
    r = client.get(f"/api/runs/{run_id}/log.csv")
    assert r.status_code == 200
    assert r.text.endswith("\n")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert tuple(rows[0]) == LOG_COLUMNS
    assert all(len(row) == len(LOG_COLUMNS) for row in rows[1:])  # no half-written row
    return rows


@pytest.mark.slow
def test_everything_survives_a_restart_and_a_killed_run_is_interrupted(start_console, tmp_path):
    data = tmp_path / "data"
    args = ("--plant", "ideal", "--no-viewer", "--speed", "5")
    first = start_console(*args, data_dir=data)
    with first.client() as c:
        traj_id = c.post("/api/trajectories", json={"preset": "experiment1"}).json()["id"]
        done_id = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "constant"}).json()["id"]
        done_run = first.wait_run(done_id, ("done",), timeout=20)
        done_log = c.get(f"/api/runs/{done_id}/log.csv").text
        killed_id = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "computed_force"}).json()["id"]
        first.wait_state(("running",), timeout=10)
        running_frame_after(first.ws_url, 0.3)
        rows_before_kill = wait_until(lambda: len(log_rows(c, killed_id)), timeout=10,
                                      what="rows in the log of the run to be killed")
    first.kill()  # SIGKILL mid-run: no shutdown code runs

    second = start_console(*args, data_dir=data)
    with second.client() as c:
        assert [t["id"] for t in c.get("/api/trajectories").json()] == [traj_id]
        stored = c.get(f"/api/trajectories/{traj_id}").json()
        assert stored["check"]["ok"] is True and len(stored["document"]["samples"]) >= 2
        runs = {r["id"]: r for r in c.get("/api/runs").json()}
        assert list(runs) == [killed_id, done_id]  # newest first
        assert runs[done_id]["status"] == "done" and runs[done_id]["metrics"] == done_run["metrics"]
        assert c.get(f"/api/runs/{done_id}/log.csv").text == done_log
        killed = runs[killed_id]
        assert killed["status"] == "interrupted" and killed["halt_reason"] and killed["ended"] is not None
        rows = log_rows(c, killed_id)
        assert len(rows) >= rows_before_kill  # everything flushed before the kill is kept
        assert rows[-1][STATE] == "running"
        assert f"its log ends at t = {float(rows[-1][0]):.2f} s" in killed["halt_reason"]
        # The console starts idle and can run again.
        assert c.get("/api/state").json()["state"] == "idle"
        r = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "constant"})
        assert r.status_code == 201


@pytest.mark.slow
def test_a_graceful_stop_halts_the_active_run(start_console, tmp_path):
    """Ctrl-C (SIGINT) during a run: the loop is halted, the halt cycle logged, the run halted."""
    data = tmp_path / "data"
    args = ("--plant", "ideal", "--no-viewer")
    first = start_console(*args, data_dir=data)
    with first.client() as c:
        traj_id = c.post("/api/trajectories", json={"preset": "experiment1"}).json()["id"]
        run_id = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "constant"}).json()["id"]
        first.wait_state(("homing", "running"), timeout=10)
    assert first.stop() == 0
    second = start_console(*args, data_dir=data)
    with second.client() as c:
        run = c.get(f"/api/runs/{run_id}").json()
        assert run["status"] == "halted" and run["halt_reason"] == "console shutdown"
        rows = log_rows(c, run_id)
        assert rows[-1][STATE] == "halted"
        assert all(float(v) == 0.0 for v in rows[-1][LOG_COLUMNS.index("u1_V"):LOG_COLUMNS.index("u6_V") + 1])


def _latest_frame(ws_url: str, seconds: float = 0.3) -> tuple[float, float]:
    """(trajectory time t of the newest telemetry frame, monotonic time it was received)."""
    with connect(ws_url) as ws:
        end = time.monotonic() + seconds
        t, got = None, None
        while time.monotonic() < end:
            frame = json.loads(ws.recv(timeout=5))
            t, got = frame["t"], time.monotonic()
    return t, got


@pytest.mark.slow
def test_killed_mid_run_on_hardware_it_restarts_halted_and_the_log_ends_within_0_1_s(start_console, tmp_path):
    """SIGKILL of the console during a run on the I/O unit (the emulator over UDP): on restart the
    run is interrupted, its log readable and ending at most 0.1 s before the kill, its stored
    trajectory, payload and thresholds intact; the console is latched halted ("previous run
    interrupted") until an operator resets it."""
    emulator = EmulatorProcess(tmp_path, realtime=True)
    try:
        data = tmp_path / "data"
        # A heavily loaded test machine delays even a real-time loop by more than the default
        # stall limit now and then; stall detection is tested in test_stall.py.
        config = tmp_path / "platform.toml"
        text = (REPO / "config" / "platform.toml").read_text()
        config.write_text(re.sub(r"(?m)^stall_s = [0-9.]+", "stall_s = 0.1", text))
        args = ("--hardware", emulator.url, "--no-viewer", "--config", str(config))
        first = start_console(*args, data_dir=data)
        with first.client() as c:
            traj_id = c.post("/api/trajectories", json={"preset": "experiment1"}).json()["id"]
            trajectory = c.get(f"/api/trajectories/{traj_id}").json()
            assert c.put("/api/payload", json=PAYLOAD).status_code == 200
            assert c.put("/api/safety/threshold", json={"cond_halt": 900.0, "cond_rate_warn": 400.0}).status_code == 200
            arm(c)   # live hardware: the arm step first
            r = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "computed_force"})
            assert r.status_code == 201, r.text
            run_id = r.json()["id"]
            first.wait_state(("running",), timeout=20)
            running_frame_after(first.ws_url, 1.0)
        t_seen, seen_at = _latest_frame(first.ws_url)
        killed_at = time.monotonic()
        first.kill()
        # The running phase advances in real time: t at the kill is at least this.
        t_kill = t_seen + (killed_at - seen_at)

        second = start_console(*args, data_dir=data)
        with second.client() as c:
            state = c.get("/api/state").json()
            if state["state"] != "halted":
                state = second.wait_state(("halted",), timeout=5)
            assert state["halt_reason"].startswith("previous run interrupted"), state
            assert run_id in state["halt_reason"]
            r = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "constant"})
            assert r.status_code == 409 and "previous run interrupted" in r.text
            run = c.get(f"/api/runs/{run_id}").json()
            assert run["status"] == "interrupted" and run["ended"] is not None
            assert run["halt_reason"].startswith("console process ended during the run")
            stored = Store(data)
            try:
                spec = stored.get_run(run_id)["spec"]   # the payload and thresholds the run ran with
            finally:
                stored.close()
            assert spec["payload"] == PAYLOAD and spec["thresholds"] == {"cond_halt": 900.0, "cond_rate_warn": 400.0}
            assert c.get(f"/api/trajectories/{traj_id}").json()["document"] == trajectory["document"]
            rows = log_rows(c, run_id)
            assert rows[-1][STATE] == "running"
            t_last = float(rows[-1][0])
            print(f"\nlog ends {1e3 * (t_kill - t_last):.0f} ms before the kill (at most; t_kill {t_kill:.3f} s)")
            assert t_last >= t_kill - 0.1, (t_last, t_kill)
            # An operator reset clears the latch; the console works again.
            assert c.post("/api/halt/reset").status_code == 200
            assert c.get("/api/state").json()["state"] == "idle"
    finally:
        emulator.stop()
