"""The feedforward flag over HTTP (docs/API.md): on POST /api/runs (default false, the paper's law)
and on park, engage, move and stream/start (default true); shown in the run record and the
telemetry's motion status; a flag that is not a boolean is refused naming the field.

Sources: docs/SPEC.md section 21; Experiment 1 (section 11) on the ideal plant with the
unbalanced payload: max link error in the running phase <= 0.05 cm with feedforward."""
from __future__ import annotations

import pytest
from support.arming import arm
from support.runs import frames_where, unbalanced_document
from websockets.sync.client import connect


def motion_of(ws_url: str, target: dict, timeout: float = 5.0) -> dict:
    """The motion of the first telemetry frame moving to ``target``."""
    def moving_there(frame: dict) -> bool:
        motion = frame.get("motion")
        return bool(motion) and motion["kind"] == "move" and all(
            abs(motion["target"][k] - v) < 1e-6 for k, v in target.items())

    with connect(ws_url, open_timeout=5) as ws:
        return frames_where(ws, moving_there, 1, timeout, what=f"frame moving to {target}")[0]["motion"]


@pytest.mark.slow
def test_feedforward_over_http(start_console):
    console = start_console("--plant", "ideal", "--no-viewer", "--speed", "5")
    with console.client() as c:
        assert c.put("/api/payload", json=unbalanced_document()).status_code == 200
        traj_id = c.post("/api/trajectories", json={"preset": "experiment1"}).json()["id"]

        # Not a boolean: 422 naming the field, nothing recorded.
        r = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "computed_force",
                                      "feedforward": "often"})
        assert r.status_code == 422 and "feedforward" in r.text
        assert c.get("/api/runs").json() == []

        errors = {}
        for ff in (True, False):
            arm(c)
            body = {"trajectory_id": traj_id, "controller": "computed_force"}
            if ff:
                body["feedforward"] = True
            r = c.post("/api/runs", json=body)
            assert r.status_code == 201, r.text
            run = console.wait_run(r.json()["id"], ("done",), timeout=60)
            assert run["feedforward"] is ff
            errors[ff] = run["metrics"]["max_link_error_cm"]
        assert errors[True] <= 0.05
        assert errors[False] > 0.5   # the default: the paper's law, its lag τ·ṙ

        # Engage with the default (feedforward on), a move without it, park with it.
        arm(c)
        assert c.post("/api/engage").status_code == 200
        motion = motion_of(console.ws_url, {"x": 0.0, "y": 0.0, "z": 92.65})
        assert motion is not None and motion["feedforward"] is True
        console.wait_state(("holding",), timeout=30)
        arm(c)
        r = c.post("/api/move", json={"pose": {"x": 2, "y": -1, "z": 92, "alpha": 1, "beta": -2, "gamma": 2},
                                      "speed_scale": 0.5, "feedforward": False})
        assert r.status_code == 200, r.text
        motion = motion_of(console.ws_url, {"x": 2.0, "y": -1.0, "z": 92.0})
        assert motion is not None and motion["feedforward"] is False
        console.wait_state(("holding",), timeout=30)
        arm(c)
        r = c.post("/api/park", json={"feedforward": 1})
        assert r.status_code == 422 and "feedforward" in r.text
        assert c.get("/api/state").json()["state"] == "holding"
        arm(c)
        assert c.post("/api/park", json={"feedforward": True}).status_code == 200
        console.wait_state(("parked",), timeout=40)
