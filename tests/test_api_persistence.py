"""Persistence across restarts of the server process, with the same --data directory.

Source: issue 4 ("trajectories, runs, their reports and logs survive a restart of the server
(embedded SQLite ..., --data DIR); a run in progress when the process dies is marked as
interrupted on the next start, its log kept up to the last flushed cycle").
"""
from __future__ import annotations

import csv
import io
import time

import pytest

from control_core.loop import LOG_COLUMNS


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
        time.sleep(0.3)
        rows_before_kill = len(log_rows(c, killed_id))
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
        assert rows[-1][1] == "running"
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
        assert rows[-1][1] == "halted"
        assert all(float(v) == 0.0 for v in rows[-1][LOG_COLUMNS.index("u1"):LOG_COLUMNS.index("u6") + 1])
