"""Making a calibration through the real server (docs/API.md "Calibrations"): identification
from logged runs on a console whose simulated plant has hidden per-link values
(tests/support/hidden_plant.py); the requests that are refused, and that they change nothing.
The standard excitation on a hidden plant, started from the dashboard and checked against the
recovery targets over HTTP, is tests/test_browser_calibration.py."""
from __future__ import annotations

import pytest
from support.hidden_plant import hidden_config_file, wait_calibration

from control_core.config import load_config

CFG = load_config()


@pytest.mark.parametrize("body, field", [
    ({}, "exactly one"), ({"excitation": "standard", "run_ids": ["x"]}, "exactly one"),
    ({"excitation": "fast"}, "excitation"), ({"run_ids": []}, "run_ids"), ({"run_ids": "abc"}, "run_ids"),
    ({"excitation": "standard", "extra": 1}, "extra"), ({"run_ids": ["r"] * 21}, "run_ids"),
    ({"run_ids": [""]}, "run_ids"), ({"run_ids": ["x" * 201]}, "run_ids"), ({"excitation": None}, "exactly one")])
def test_bad_requests_are_refused_and_change_nothing(shared_console, body, field):
    with shared_console.client() as c:
        before = c.get("/api/calibrations").json()
        r = c.post("/api/calibrations", json=body)
        assert r.status_code == 422, r.text
        assert field in r.text
        assert c.get("/api/calibrations").json() == before
        assert c.get("/api/state").json()["state"] in ("idle", "done")


def test_unknown_or_repeated_runs_and_no_token(shared_console):
    with shared_console.client() as c:
        r = c.post("/api/calibrations", json={"run_ids": ["no-such-run"]})
        assert r.status_code == 404 and "run_ids[0]" in r.text and "no-such-run" in r.text
        r = c.post("/api/calibrations", json={"run_ids": ["a", "a"]})
        assert r.status_code == 422 and "twice" in r.text
        assert c.get("/api/calibrations/nope").status_code == 404
    with shared_console.client(auth=False) as c:
        assert c.post("/api/calibrations", json={"excitation": "standard"}).status_code == 401


def test_a_second_excitation_while_one_runs_is_409(start_console):
    console = start_console("--plant", "ideal", "--no-viewer")
    with console.client() as c:
        r = c.post("/api/calibrations", json={"excitation": "standard"})
        assert r.status_code == 202, r.text
        first = r.json()["id"]
        r = c.post("/api/calibrations", json={"excitation": "standard"})
        assert r.status_code == 409, r.text
        assert c.post("/api/halt", json={"reason": "test ends"}).status_code in (200, 202)
        record = wait_calibration(c, first, ("failed",), timeout=20)
        assert "ended halted" in record["reason"]


@pytest.mark.slow
def test_experiment_1_alone_leaves_the_pull_side_undetermined(start_console, tmp_path):
    """Experiment 1 (48) only extends the links: identified from that run alone, every c⁻ is
    marked undetermined with a wide interval and its reason, never a confident number."""
    config = hidden_config_file(tmp_path / "hidden.toml", CFG, 5)
    console = start_console("--plant", "realistic", "--config", str(config), "--no-viewer", "--speed", "4")
    with console.client() as c:
        traj = c.post("/api/trajectories", json={"preset": "experiment1"}).json()["id"]
        run = c.post("/api/runs", json={"trajectory_id": traj, "controller": "constant"}).json()["id"]
        r = c.post("/api/calibrations", json={"run_ids": [run]})
        assert r.status_code == 409 and "still" in r.text      # not while the run is active
        console.wait_run(run, ("done",), timeout=60)
        r = c.post("/api/calibrations", json={"run_ids": [run]})
        assert r.status_code == 202, r.text
        record = wait_calibration(c, r.json()["id"], ("done", "refused", "failed"), timeout=600)
        if record["status"] == "refused":
            assert "retract" in record["reason"] or "moved" in record["reason"]
            return
        assert record["status"] == "done", record
        for i, link in enumerate(record["parameters"]["links"]):
            pull = link["c_w_pull"]
            assert pull["determined"] is False and pull["ci95"][1] / pull["ci95"][0] >= 5.0, (i, pull)
        assert any("c_w_pull" in note and "retract" in note for note in record["fit"]["undetermined"])
