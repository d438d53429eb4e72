"""Runs through a real console: Experiment 1 with the unbalanced payload, its log.csv, the link
spread, the telemetry of a run, and the halt cycle's shape in the log."""
from __future__ import annotations

import csv
import io
import json
import math
import re
import time

import pytest

from control_core.config import load_config
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import LOG_COLUMNS
from control_core.model.statics import unbalanced_payload
from support.arming import arm

FRAME_KEYS = {"t", "state", "xi", "r", "u", "k", "f", "pose", "cond", "warnings", "loop"}
U = [f"u{i}_V" for i in range(1, 7)]
XI = [f"xi{i}_cm" for i in range(1, 7)]


def unbalanced_document() -> dict:
    """docs/SPEC.md section 11: 150 kgf point mass at P_1."""
    return unbalanced_payload(Geometry.from_config(load_config())).to_document()


def read_log(client, run_id: str) -> list[dict]:
    r = client.get(f"/api/runs/{run_id}/log.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    reader = csv.DictReader(io.StringIO(r.text))
    assert tuple(reader.fieldnames) == LOG_COLUMNS
    return list(reader)


def spread_cm(rows: list[dict]) -> float:
    """Largest (longest − shortest ξ_i) over the running phase, cm (report.json's spread_max_cm)."""
    return max(max(float(r[k]) for k in XI) - min(float(r[k]) for k in XI)
               for r in rows if r["state"] == "running")


def follow(ws, run_id: str, timeout: float) -> list[dict]:
    """Telemetry frames from an open websocket until the run is done or halted (the socket is
    opened before the run is started, so no frame of the run can be missed)."""
    frames = []
    seen = False
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        frame = json.loads(ws.recv(timeout=5))
        frames.append({**frame, "_received": time.monotonic()})
        seen = seen or frame["run_id"] == run_id
        if seen and frame["state"] in ("done", "halted"):
            return frames
    raise AssertionError(f"run {run_id} did not end within {timeout} s")


def start_experiment1(c, controller: str = "computed_force") -> str:
    assert c.put("/api/payload", json=unbalanced_document()).status_code == 200
    traj_id = c.post("/api/trajectories", json={"preset": "experiment1"}).json()["id"]
    arm(c)   # on live hardware
    r = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": controller})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def assert_halt_cycle_is_next(rows: list[dict], t_seen: float) -> dict:
    """The row after the last running row is the halt cycle, valves zero, and it is the last row."""
    last = rows[-1]
    assert last["state"] == "halted"
    assert all(float(last[k]) == 0.0 for k in U)
    before = rows[-2]
    assert before["state"] == "running" and any(float(before[k]) != 0.0 for k in U)
    assert float(last["t_s"]) - float(before["t_s"]) == pytest.approx(0.01, abs=1e-6)  # the very next cycle
    assert 0.0 <= float(last["t_s"]) - t_seen < 0.1  # within a few cycles of the request
    return last


def frames_where(ws, pred, n: int = 1, timeout: float = 10.0, what: str = "telemetry frames") -> list[dict]:
    """The first `n` telemetry frames on the open websocket `ws` for which ``pred(frame)`` holds
    (the others skipped: frames still on their way from before a command show the state before it);
    AssertionError, naming `what`, when they have not come within `timeout` s."""
    deadline = time.monotonic() + timeout
    out: list[dict] = []
    while len(out) < n:
        assert time.monotonic() < deadline, f"no {n} {what} within {timeout} s"
        frame = json.loads(ws.recv(timeout=min(5.0, max(0.01, deadline - time.monotonic()))))
        if pred(frame):
            out.append(frame)
    return out


def running_frame_after(ws_url: str, seconds: float, timeout: float = 20.0) -> dict:
    """The first telemetry frame at least `seconds` of run time after the first frame of the
    running phase (a run well under way, awaited on its own clock instead of a fixed sleep)."""
    from websockets.sync.client import connect

    deadline = time.monotonic() + timeout
    t_first = None
    last = None
    with connect(ws_url) as ws:
        while time.monotonic() < deadline:
            last = json.loads(ws.recv(timeout=5))
            if last["state"] != "running":
                continue
            if t_first is None:
                t_first = last["t"]
            if last["t"] >= t_first + seconds:
                return last
    raise AssertionError(f"no running frame {seconds:g} s into the run within {timeout:g} s; last frame: "
                         f"{None if last is None else {k: last[k] for k in ('t', 'state')}}")


def loop_pid(console) -> int:
    """The pid of the console's current control loop process (from its log)."""
    pids = re.findall(r"control loop process (\d+) started", console.log())
    assert pids, "the console did not log its loop process"
    return int(pids[-1])


def csv_trajectory(samples: int) -> str:
    """`samples` CSV samples 10 ms apart: a slow heave around z = 80 cm with a little roll."""
    lines = ["t,x,y,z,alpha,beta,gamma"]
    for k in range(samples):
        t = k * 0.01
        lines.append(f"{t:.2f},0,0,{80 + 4 * math.sin(2 * math.pi * t / 20):.4f},0,0,"
                     f"{1.5 * math.sin(2 * math.pi * t / 30):.4f}")
    return "\n".join(lines) + "\n"
