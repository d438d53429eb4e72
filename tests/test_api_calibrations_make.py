"""Making a calibration through the real server (docs/API.md "Calibrations"): POST
/api/calibrations with the standard excitation on a console whose simulated plant has hidden
per-link values (tests/support/hidden_plant.py), followed to done, and the values it finds
against the hidden ones (the recovery targets); identification from logged runs; the requests
that are refused, and that they change nothing."""
from __future__ import annotations

import time

import pytest
from support.hidden_plant import hidden_config_file, recovery

from control_core.calibration.document import FORMAT, CalibrationDocument

from control_core.config import load_config

CFG = load_config()


def wait_calibration(c, cal_id: str, statuses: tuple[str, ...], timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        r = c.get(f"/api/calibrations/{cal_id}")
        assert r.status_code == 200, r.text
        record = r.json()
        if not seen or seen[-1] != record["status"]:
            seen.append(record["status"])
        if record["status"] in statuses:
            record["_seen"] = seen
            return record
        time.sleep(0.5)
    raise AssertionError(f"calibration {cal_id} still {seen[-1]} after {timeout} s (seen {seen})")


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
@pytest.mark.timeout(600)
@pytest.mark.parametrize("seed", [3])
def test_standard_excitation_on_a_hidden_plant_recovers_its_values(start_console, tmp_path, seed):
    """The console's own excitation and identification on the realistic plant with hidden values
    and the orientation from the gyros: c⁺, c⁻ and p_s within ±5 %, F_c within ±20 % or 3 kgf, d
    within ±20 % or 0.05 V, u0 within 0.03 V, each determined (the recovery targets); every link's
    validation fit >= 85 %; the excitation never halts."""
    config = hidden_config_file(tmp_path / "hidden.toml", CFG, seed)
    console = start_console("--plant", "realistic", "--config", str(config), "--no-viewer", "--speed", "4")
    with console.client() as c:
        r = c.post("/api/calibrations", json={"excitation": "standard"})
        assert r.status_code == 202, r.text
        record = wait_calibration(c, r.json()["id"], ("done", "refused", "failed"), timeout=900)
        assert record["status"] == "done", record.get("reason")
        assert record["_seen"][0] == "exciting" and "identifying" in record["_seen"]
        run = c.get(f"/api/runs/{record['run_ids'][0]}").json()
        assert run["status"] == "done"
        params = record["parameters"]
        doc = CalibrationDocument.from_json({"format": FORMAT, "id": record["id"], "parameters": params}, CFG.actuator)
        for name, got in recovery(doc, CFG, seed).items():
            assert got["determined"] and got["ratio"] <= 1.0, (name, got, record["fit"]["undetermined"])
        assert min(record["fit"]["fit_pct"]) >= 85.0, record["fit"]
        assert len(record["series"]["measured"]) == len(record["series"]["t"]) > 100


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
