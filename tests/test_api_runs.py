"""Runs through the real server: the whole path of a script, emergency halt (REST and websocket),
reset, and the token.

Sources: the console's requirements ("upload {"preset": "experiment1"} with the unbalanced payload, start a
computed-force run on --plant ideal, follow the telemetry, fetch log.csv when done, and find the
link spread below 0.01 cm; the same with the constant gain shows the coupling"; "Halt during a
run: the valve voltages in the very next logged cycle are all zero and the state is halted with
the reason; reset without token → 401"); docs/SPEC.md section 11 (Experiment 1, unbalanced payload of
150 kgf at P_1); docs/API.md (log.csv columns, halted run's last row is the halt cycle).
"""
from __future__ import annotations

import json
import time

import pytest
from support.emulators import EmulatorProcess
from support.runs import (FRAME_KEYS, U, XI, assert_halt_cycle_is_next, follow, frames_where, read_log,  # noqa: F401
                          running_frame_after, spread_cm, start_experiment1, unbalanced_document)
from websockets.sync.client import connect

LOOP_HOSTS = [pytest.param(["--loop-thread"], id="loop-thread"), pytest.param([], id="loop-process")]


@pytest.mark.slow
@pytest.mark.parametrize("loop_host", LOOP_HOSTS)
def test_whole_path_of_a_script(start_console, loop_host):
    """Experiment 1 on the ideal plant, unbalanced payload: computed-force spread < 0.01 cm;
    the constant gain shows the plant's coupling (a few mm). With the loop in the server's
    thread and in a process of its own (server/loop_host/)."""
    console = start_console("--plant", "ideal", "--no-viewer", "--speed", "5", *loop_host)
    with console.client() as c:
        assert c.put("/api/payload", json=unbalanced_document()).status_code == 200
        r = c.post("/api/trajectories", json={"preset": "experiment1"})
        assert r.status_code == 201, r.text
        traj_id, check = r.json()["id"], r.json()["check"]
        assert check["ok"] is True and check["samples"] and check["cond_max"] < check["cond_halt"]
        assert r.json()["default_tau_s"] == pytest.approx(0.1629, abs=2e-4)  # paper (49), Experiment 1
        stored = c.get(f"/api/trajectories/{traj_id}").json()
        assert stored["check"]["ok"] is True and stored["default_tau_s"] == r.json()["default_tau_s"]

        spreads, metrics = {}, {}
        for controller in ("computed_force", "constant"):
            with connect(console.ws_url, open_timeout=5) as ws:
                ws.recv(timeout=5)  # telemetry flowing before the run starts
                r = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": controller})
                assert r.status_code == 201, r.text
                run_id = r.json()["id"]
                frames = follow(ws, run_id, timeout=30)
            assert FRAME_KEYS <= set(frames[-1]) and frames[-1]["state"] == "done"
            assert frames[-1]["cond_halt"] == 1000.0  # the threshold in force (config default)
            states = [f["state"] for f in frames if f["run_id"] == run_id]
            assert {"initial_test", "homing", "running"} <= set(states)
            span = frames[-1]["_received"] - frames[0]["_received"]
            assert len(frames) / span >= 20.0  # docs/API.md: at least 20 frames per second
            run = console.wait_run(run_id, ("done",), timeout=10)
            rows = read_log(c, run_id)
            assert rows[-1]["state"] == "done"
            assert float(rows[0]["t_s"]) < 0 and any(float(r["t_s"]) == 0.0 for r in rows)
            spreads[controller] = spread_cm(rows)
            metrics[controller] = run["metrics"]
            assert run["controller"] == controller

    assert spreads["computed_force"] < 0.01
    assert spreads["constant"] > 0.05 and spreads["constant"] > 20 * spreads["computed_force"]
    assert metrics["computed_force"]["spread_max_cm"] == pytest.approx(spreads["computed_force"], abs=1e-9)
    assert metrics["computed_force"]["tau"] == pytest.approx(0.1629, abs=2e-4)  # paper, Experiment 1
    assert metrics["constant"]["gain"] == 1.8


@pytest.mark.slow
@pytest.mark.timing   # the halt's cycle is within 0.1 s of the request: a claim about wall-clock time
@pytest.mark.parametrize("loop_host", LOOP_HOSTS)
def test_rest_halt_during_a_run(start_console, loop_host):
    console = start_console("--plant", "ideal", "--no-viewer", *loop_host)
    with console.client() as c, console.client(auth=False) as anon:
        run_id = start_experiment1(c)
        console.wait_state(("running",), timeout=10)
        t_seen = running_frame_after(console.ws_url, 0.5)["t"]
        r = anon.post("/api/halt")  # no token needed
        assert r.status_code == 200 and r.json() == {"state": "halted"}
        state = c.get("/api/state").json()
        assert state["state"] == "halted" and state["halt_reason"] == "operator halt (REST)"
        run = console.wait_run(run_id, ("halted",), timeout=5)
        assert run["halt_reason"] == "operator halt (REST)"
        assert run["metrics"]["status"] == "halted"
        assert_halt_cycle_is_next(read_log(c, run_id), t_seen)

        # Still latched: a new run is refused, reset needs the token.
        traj_id = run["trajectory_id"]
        assert c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "constant"}).status_code == 409
        assert anon.post("/api/halt/reset").status_code == 401
        assert c.get("/api/state").json()["state"] == "halted"
        r = c.post("/api/halt/reset")
        assert r.status_code == 200 and r.json()["state"] == "idle" and r.json()["halt_reason"] is None, r.text
        cleared = r.json()["cycle"]
        assert isinstance(cleared, int) and cleared > 0, r.text
        assert c.get("/api/state").json()["state"] == "idle"
        assert all(f["state"] == "idle" for f in frames_after(console.ws_url, cleared, 10)), "a frame after the reset halted"

        # A reset the console answers by halting again at once (the halt threshold below the cond(D)
        # where the platform rests): the answer or the first frame after the reset's cycle names the fault.
        assert c.post("/api/halt").status_code == 200
        assert c.put("/api/safety/threshold", json={"cond_halt": 50}).status_code == 200
        r = c.post("/api/halt/reset")
        assert r.status_code == 200, r.text
        again = r.json()
        if again["state"] != "halted":
            again = frames_after(console.ws_url, again["cycle"], 1)[0]
        assert again["state"] == "halted" and again["halt_reason"].startswith("cond(D) = "), again


def frames_after(ws_url: str, cycle: int, n: int) -> list[dict]:
    """The first `n` telemetry frames of cycles after `cycle`."""
    with connect(ws_url) as ws:
        return frames_where(ws, lambda f: f["cycle"] > cycle, n, what=f"frames after cycle {cycle}")


@pytest.mark.slow
@pytest.mark.timing   # the halt's cycle is within 0.1 s of the request: a claim about wall-clock time
def test_websocket_halt_during_a_run(start_console):
    console = start_console("--plant", "ideal", "--no-viewer")
    with console.client() as c:
        run_id = start_experiment1(c, controller="constant")
        console.wait_state(("running",), timeout=10)
        running_frame_after(console.ws_url, 0.3)
        with connect(console.ws_url) as ws:
            t_seen = json.loads(ws.recv(timeout=5))["t"]
            ws.send(json.dumps({"type": "halt"}))
            deadline = time.monotonic() + 2
            while True:
                frame = json.loads(ws.recv(timeout=2))
                if frame["state"] == "halted":
                    break
                assert time.monotonic() < deadline
        assert frame["halt_reason"] == "operator halt (websocket)" and frame["u"] == [0.0] * 6
        run = console.wait_run(run_id, ("halted",), timeout=5)
        assert run["halt_reason"] == "operator halt (websocket)"
        assert_halt_cycle_is_next(read_log(c, run_id), t_seen)


@pytest.mark.slow
@pytest.mark.timing   # the halt's cycle is within 0.1 s of the request: a claim about wall-clock time
def test_hardware_path_through_the_emulator(start_console, tmp_path):
    """`serve --hardware udp://...` drives the I/O unit emulator over a real UDP socket: mode
    "hardware", a run reaches the running phase, the halt zeroes the valves in the next cycle."""
    with EmulatorProcess(tmp_path) as emulator:
        console = start_console("--hardware", emulator.url, "--no-viewer")
        with console.client() as c:
            assert c.get("/api/state").json()["mode"] == "hardware"
            assert c.get("/api/config").json()["console"] == {**c.get("/api/config").json()["console"],
                                                              "mode": "hardware", "plant": None}
            run_id = start_experiment1(c, controller="constant")
            console.wait_state(("running",), timeout=15)
            t_seen = running_frame_after(console.ws_url, 0.3)["t"]
            assert c.post("/api/halt").json() == {"state": "halted"}
            run = console.wait_run(run_id, ("halted",), timeout=5)
            assert run["halt_reason"] == "operator halt (REST)"
            assert_halt_cycle_is_next(read_log(c, run_id), t_seen)


@pytest.mark.slow
def test_during_a_run_payload_and_new_runs_are_409_and_a_new_threshold_applies_next_cycle(start_console):
    """docs/API.md: 409 while another run is active; the console: the payload is refused during a run and
    the halt threshold set at run time is used from the next cycle on (here set below the
    current cond(D): the loop halts with that reason, valves zero)."""
    console = start_console("--plant", "ideal", "--no-viewer", "--speed", "2")
    with console.client() as c:
        run_id = start_experiment1(c)
        console.wait_state(("running",), timeout=10)
        traj_id = c.get(f"/api/runs/{run_id}").json()["trajectory_id"]
        r = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "constant"})
        assert r.status_code == 409 and "running" in r.json()["detail"]
        r = c.put("/api/payload", json={"masses": []})
        assert r.status_code == 409 and "payload" in r.json()["detail"]
        assert c.get("/api/payload").json()["total_weight_kgf"] == 150.0
        with connect(console.ws_url) as ws:
            cond = json.loads(ws.recv(timeout=5))["cond"]
        assert 100.0 < cond < 1000.0
        r = c.put("/api/safety/threshold", json={"cond_halt": cond / 2})
        assert r.status_code == 409 and "force" in r.json()["detail"]  # it would halt the run: say so
        r = c.put("/api/safety/threshold", json={"cond_halt": cond / 2, "force": True})
        assert r.status_code == 200 and r.json()["cond_halt"] == cond / 2
        run = console.wait_run(run_id, ("halted",), timeout=5)
        assert "above the halt threshold" in run["halt_reason"]
        rows = read_log(c, run_id)
        assert rows[-1]["state"] == "halted" and all(float(rows[-1][k]) == 0.0 for k in U)
        assert rows[-2]["state"] == "running" and float(rows[-2]["cond"]) <= 1000.0
        assert len(c.get("/api/runs").json()) == 1
