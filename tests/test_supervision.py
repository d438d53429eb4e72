"""Supervision of the control loop process, through a real `stewart-console serve`.

A loop process killed mid-run (SIGKILL) is a halt with its reason: within a second the run reads
halted with "control loop process died (exit -9)", the telemetry shows halted with the valves at
zero, no endpoint answers 500 (those that need the loop answer 503 naming the reason), and
POST /api/halt/reset starts a new loop process with the same payload and thresholds, on which a
new run completes. (The stalled loop, SIGSTOP, is in tests/test_halt_path.py.)
"""
from __future__ import annotations

import csv
import io
import math
import os
import signal
import time

import pytest
from support.runs import frames_where, loop_pid
from websockets.sync.client import connect

from control_core.config import load_config
from control_core.model.kinematics import Geometry
from control_core.model.statics import unbalanced_payload

DIED = "control loop process died (exit -9)"
U = [f"u{i}_V" for i in range(1, 7)]   # log.csv: the valve voltage after saturation


def slow_trajectory(duration_s: float, name: str) -> dict:
    """z oscillating between 76 and 84 cm with a 10 s period."""
    samples = [{"t": round(k * 0.1, 6), "x": 0.0, "y": 0.0,
                "z": 80.0 - 4.0 * math.cos(2 * math.pi * k * 0.1 / 10.0), "alpha": 0.0, "beta": 0.0, "gamma": 0.0}
               for k in range(int(duration_s * 10) + 1)]
    return {"name": name, "samples": samples}


def get_paths(client, ids: dict[str, str]) -> list[str]:
    """Every GET path of the API (from its OpenAPI document), path parameters filled in."""
    paths = []
    for path, ops in client.get("/openapi.json").json()["paths"].items():
        if "get" in ops:
            for name in ("traj_id", "run_id", "exp_id", "name"):
                path = path.replace("{" + name + "}", ids.get(name, "none"))
            paths.append(path)
    return paths


@pytest.mark.slow
def test_loop_process_killed_mid_run(start_console):
    console = start_console("--plant", "ideal", "--no-viewer", "--speed", "4")
    payload = unbalanced_payload(Geometry.from_config(load_config())).to_document()
    with console.client() as c, connect(console.ws_url) as ws:
        assert c.put("/api/payload", json=payload).status_code == 200
        assert c.put("/api/safety/threshold", json={"cond_halt": 950.0}).status_code == 200
        traj = c.post("/api/trajectories", json=slow_trajectory(60.0, "long")).json()
        short = c.post("/api/trajectories", json=slow_trajectory(2.0, "short")).json()
        r = c.post("/api/runs", json={"trajectory_id": traj["id"], "controller": "computed_force"})
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
        console.wait_state(("running",), timeout=30)
        frames_where(ws, lambda f: f["state"] == "running" and any(u != 0.0 for u in f["u"]), timeout=5)[0]

        pid = loop_pid(console)
        os.kill(pid, signal.SIGKILL)
        t_kill = time.monotonic()
        run = console.wait_run(run_id, ("halted",), timeout=5)
        assert time.monotonic() - t_kill <= 1.0, f"run read halted {time.monotonic() - t_kill:.2f} s after the kill"
        assert run["halt_reason"] == DIED and run["ended"] is not None, run
        state = c.get("/api/state").json()
        assert state["state"] == "halted" and state["halt_reason"] == DIED, state
        frame = frames_where(ws, lambda f: f["state"] == "halted", timeout=2)[0]
        assert frame["u"] == [0.0] * 6 and frame["k"] == [0.0] * 6, frame

        # The log ends with the halt row, valves zero, after the run's running rows.
        rows = list(csv.DictReader(io.StringIO(c.get(f"/api/runs/{run_id}/log.csv").text)))
        assert rows[-1]["state"] == "halted" and all(float(rows[-1][k]) == 0.0 for k in U), rows[-1]
        assert rows[-2]["state"] == "running"

        # No 500 anywhere: every GET answers; what needs the loop answers 503 with the reason.
        for path in get_paths(c, {"traj_id": traj["id"], "run_id": run_id}):
            r = c.get(path)
            assert r.status_code < 500, (path, r.status_code, r.text)
        assert c.get("/api/safety/threshold").json()["cond_halt"] == 950.0
        assert c.get("/api/timing").status_code == 200
        for path, body in (("/api/payload", payload), ("/api/safety/threshold", {"cond_halt": 900.0})):
            r = c.put(path, json=body)
            assert r.status_code == 503 and DIED in r.json()["detail"], (path, r.text)
        r = c.post("/api/runs", json={"trajectory_id": short["id"], "controller": "computed_force"})
        assert r.status_code == 409 and DIED in r.json()["detail"], r.text
        assert c.post("/api/safety/check", json={"trajectory": {"preset": "experiment1"}}).status_code == 200
        assert c.post("/api/halt").json() == {"state": "halted"}

        # Reset: a new loop process, same payload and thresholds, and the console works again.
        r = c.post("/api/halt/reset")
        # A new process counts its cycles afresh: no cycle a frame could be compared with.
        assert r.status_code == 200 and r.json() == {"state": "idle", "halt_reason": None, "cycle": None}, r.text
        assert loop_pid(console) != pid
        assert c.get("/api/safety/threshold").json()["cond_halt"] == 950.0
        assert c.get("/api/payload").json()["masses"] == payload["masses"]
        frames_where(ws, lambda f: f["state"] == "idle", timeout=5)[0]
        new_run = c.post("/api/runs", json={"trajectory_id": short["id"], "controller": "computed_force"})
        assert new_run.status_code == 201, new_run.text
        done = console.wait_run(new_run.json()["id"], ("done", "halted"), timeout=60)
        assert done["status"] == "done", done
        assert c.get(f"/api/runs/{run_id}").json()["status"] == "halted"  # the killed run stays halted
