"""The calibration routes on a real console process over HTTP on 127.0.0.1: import a document,
list, read, activate, deactivate; what a run records; hostile inputs (bad ids, bad documents
with the field named, activation during a run); `serve --calibration FILE` and a restart.

Sources: docs/API.md "Calibrations" (the contract); docs/SPEC.md section 12b (the link model a
document describes); the console's rule that every bad input is refused with what and where,
and changes nothing.
"""
from __future__ import annotations

import copy
import json
import os
import subprocess
import sys

import pytest

from control_core.config import load_config
from support.hidden_plant import true_document

CFG = load_config(None)
ARGS = ("--plant", "ideal", "--no-viewer", "--speed", "5")


def _doc(seed: int = 1, doc_id: str | None = None) -> dict:
    return true_document(CFG, seed, doc_id)


@pytest.fixture(scope="module")
def console(shared_console):
    return shared_console


def test_import_read_activate_deactivate_and_the_run_records_it(start_console):
    con = start_console(*ARGS)
    doc = _doc(1, "cal-one")
    with con.client() as c:
        assert c.get("/api/config").json()["calibration"] is None
        assert c.get("/api/calibrations").json() == []
        r = c.post("/api/calibrations/import", json=doc)
        assert r.status_code == 201, r.text
        rec = r.json()
        assert rec["id"] == "cal-one" and rec["status"] == "done" and rec["active"] is False
        links = rec["parameters"]["links"]
        assert len(links) == 6
        assert links[2]["c_w_pull"]["value"] == pytest.approx(doc["parameters"]["links"][2]["c_w_pull"]["value"])
        assert c.get("/api/calibrations/cal-one").json()["parameters"] == rec["parameters"]
        assert c.get("/api/calibrations/cal-one/document").json() == doc
        assert [x["id"] for x in c.get("/api/calibrations").json()] == ["cal-one"]
        # the same document again: accepted, nothing doubled
        assert c.post("/api/calibrations/import", json=doc).status_code == 201
        assert len(c.get("/api/calibrations").json()) == 1

        r = c.post("/api/calibrations/cal-one/activate")
        assert r.status_code == 200, r.text
        assert r.json()["active"] is True
        assert c.get("/api/config").json()["calibration"] == "cal-one"
        assert c.get("/api/calibrations/active").json() == {"calibration": "cal-one"}

        traj_id = c.post("/api/trajectories", json={"preset": "experiment1"}).json()["id"]
        run_id = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "computed_force"}).json()["id"]
        run = con.wait_run(run_id, ("done", "halted"), timeout=60)
        assert run["status"] == "done", run
        assert run["calibration_id"] == "cal-one"
        # τ of (49) with the calibrated values: larger than the nominal one (slower valves, friction)
        assert run["tau"] > 0

        assert c.delete("/api/calibrations/active").json() == {"calibration": None}
        assert c.get("/api/config").json()["calibration"] is None
        assert c.get("/api/calibrations/cal-one").json()["active"] is False
        run_id = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "constant"}).json()["id"]
        assert con.wait_run(run_id, ("done", "halted"), timeout=60)["calibration_id"] is None


# "%C3%94%F3%AB%B9%BB": a schemathesis find, an id no HTTP header can carry (it answered 500).
@pytest.mark.parametrize("bad_id", ["nope", "..%2F..%2Fetc", "a" * 81, "-x", "%C3%94%F3%AB%B9%BBf%F1%A0%85%80"])
def test_an_unknown_or_malformed_id_is_404_everywhere(console, bad_id):
    with console.client() as c:
        for method, path in (("GET", f"/api/calibrations/{bad_id}"), ("GET", f"/api/calibrations/{bad_id}/document"),
                             ("POST", f"/api/calibrations/{bad_id}/activate")):
            r = c.request(method, path)
            assert r.status_code == 404, (method, path, r.text)
        assert c.get("/api/config").json()["calibration"] is None


def _bad(mutate) -> dict:
    doc = copy.deepcopy(_doc(2, "cal-bad"))
    mutate(doc)
    return doc


BAD_DOCUMENTS = [
    (lambda d: d.update(format="stewart-calibration/0"), "format"),
    (lambda d: d.update(id="no spaces"), "id"),
    (lambda d: d["parameters"].pop("p_s_kgf_cm2"), "parameters.p_s_kgf_cm2"),
    (lambda d: d["parameters"]["links"].pop(), "parameters.links"),
    (lambda d: d["parameters"]["links"][3]["c_w_pull"].update(value="fast"), "parameters.links[3].c_w_pull.value"),
    (lambda d: d["parameters"]["links"][1]["deadband_v"].update(ci95=[0.3]), "parameters.links[1].deadband_v.ci95"),
    (lambda d: d["parameters"]["links"][0]["coulomb_friction_kgf"].update(ci95=[30.0, 10.0]),
     "parameters.links[0].coulomb_friction_kgf.ci95"),
    (lambda d: d["parameters"]["links"][4].update(stiction=1.0), "parameters.links[4]"),
    (lambda d: d["parameters"]["valve_lag_s"].update(determined="yes"), "parameters.valve_lag_s.determined"),
    (lambda d: d["parameters"]["links"][2]["c_w_push"].update(value=-3.0, ci95=[-3.0, -3.0]), "parameters"),
]


@pytest.mark.parametrize("mutate,field", BAD_DOCUMENTS)
def test_a_bad_document_is_refused_with_its_field_and_nothing_is_stored(console, mutate, field):
    with console.client() as c:
        before = c.get("/api/calibrations").json()
        r = c.post("/api/calibrations/import", json=_bad(mutate))
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["errors"][0]["field"] == field, body
        assert field in body["errors"][0]["message"]
        assert c.get("/api/calibrations").json() == before


def test_a_physically_impossible_document_names_the_link_and_value(console):
    doc = _bad(lambda d: d["parameters"]["links"][2]["c_w_push"].update(value=-3.0, ci95=[-3.0, -3.0]))
    with console.client() as c:
        r = c.post("/api/calibrations/import", json=doc)
    assert r.status_code == 422
    text = json.dumps(r.json())
    assert "c_w_push" in text and "link 3" in text and "-3" in text


def test_non_json_and_non_finite_documents_are_refused(console):
    doc = json.dumps(_doc(3, "cal-nan")).replace('"p_s_kgf_cm2": {"value": ', '"p_s_kgf_cm2": {"value": NaN, "x": ')
    with console.client() as c:
        for body in (doc, "{", "[]", '"text"'):
            r = c.post("/api/calibrations/import", content=body, headers={"Content-Type": "application/json"})
            assert r.status_code == 422, (body[:40], r.text)
        assert all(x["id"] != "cal-nan" for x in c.get("/api/calibrations").json())


def test_another_document_under_a_stored_id_is_409(console):
    with console.client() as c:
        assert c.post("/api/calibrations/import", json=_doc(4, "cal-same")).status_code == 201
        r = c.post("/api/calibrations/import", json=_doc(5, "cal-same"))
        assert r.status_code == 409, r.text
        assert c.get("/api/calibrations/cal-same/document").json() == _doc(4, "cal-same")


def test_activation_during_a_run_is_409_and_changes_nothing(start_console):
    con = start_console("--plant", "ideal", "--no-viewer")
    with con.client() as c:
        assert c.post("/api/calibrations/import", json=_doc(6, "cal-run")).status_code == 201
        traj_id = c.post("/api/trajectories", json={"preset": "experiment1"}).json()["id"]
        run_id = c.post("/api/runs", json={"trajectory_id": traj_id, "controller": "constant"}).json()["id"]
        con.wait_state(("initial_test", "homing", "running"), timeout=10)
        r = c.post("/api/calibrations/cal-run/activate")
        assert r.status_code == 409, r.text
        assert "running" in r.text or "homing" in r.text or "initial_test" in r.text
        assert c.delete("/api/calibrations/active").status_code == 409
        assert c.get("/api/config").json()["calibration"] is None
        c.post("/api/halt", json={"reason": "test over"})
        assert con.wait_run(run_id, ("halted", "done"), timeout=20)["calibration_id"] is None


def test_serve_calibration_file_puts_it_in_force_and_a_restart_keeps_it(start_console, tmp_path):
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(_doc(7, "cal-file")))
    data = tmp_path / "data-file"
    first = start_console(*ARGS, "--calibration", str(path), data_dir=data)
    with first.client() as c:
        assert c.get("/api/config").json()["calibration"] == "cal-file"
        assert c.get("/api/calibrations/cal-file").json()["active"] is True
    first.stop()
    second = start_console(*ARGS, data_dir=data)
    with second.client() as c:
        assert c.get("/api/config").json()["calibration"] == "cal-file"
        assert c.delete("/api/calibrations/active").status_code == 200
    second.stop()
    third = start_console(*ARGS, data_dir=data)
    with third.client() as c:
        assert c.get("/api/config").json()["calibration"] is None


def _slow_document(doc_id: str) -> dict:
    """A platform whose valves give 15 % of Table 1's (and 40 kgf friction): too slow for
    Experiment 1 on the bare platform (its heave uses 62 % of the valves' speed at 30 %, 124 % at
    15 %; tests/test_calibrated_control.py checks the scaling)."""
    from control_core.calibration.document import CalibrationDocument
    from control_core.model.link_model import LinkModel
    act = CFG.actuator
    slow = LinkModel.from_values(act, {"c_w_push": 0.15 * act.c_w, "c_w_pull": 0.15 * act.c_w,
                                       "coulomb_friction_kgf": 40.0, "p_s_kgf_cm2": 10.5})
    return CalibrationDocument.from_model(doc_id, slow, meta={"created": "2026-01-02T00:00:00Z"}).to_json()


def test_the_checks_of_runs_and_uploads_use_the_calibration_in_force(start_console):
    con = start_console(*ARGS)
    with con.client() as c:
        traj = c.post("/api/trajectories", json={"preset": "experiment1"}).json()
        assert traj["check"]["ok"] is True
        nominal_tau = traj["default_tau_s"]
        assert c.post("/api/calibrations/import", json=_slow_document("cal-slow")).status_code == 201
        assert c.post("/api/calibrations/cal-slow/activate").status_code == 200
        r = c.post("/api/runs", json={"trajectory_id": traj["id"], "controller": "computed_force"})
        assert r.status_code == 422, r.text
        kinds = {v["kind"] for v in r.json()["detail"]["violations"]}
        assert kinds == {"speed"}
        again = c.post("/api/trajectories", json={"preset": "experiment1"}).json()
        assert again["check"]["ok"] is False
        assert again["default_tau_s"] > nominal_tau          # slower valves: a larger τ of (49)
        assert c.delete("/api/calibrations/active").status_code == 200
        r = c.post("/api/runs", json={"trajectory_id": traj["id"], "controller": "constant"})
        assert r.status_code == 201, r.text


@pytest.mark.parametrize("args,needle", [
    (("--calibration", "{bad}"), "parameters: missing"),
    (("--calibration", "{missing}"), "not found"),
    (("--plant", "calibrated"), "--calibration FILE"),
])
def test_serve_refuses_a_bad_calibration_before_it_starts(tmp_path, args, needle):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "stewart-calibration/1", "id": "x"}))
    args = [a.format(bad=bad, missing=tmp_path / "none.json") for a in args]
    proc = subprocess.run([sys.executable, "-m", "server.cli", "serve", "--port", "0", "--no-viewer", "--plant", "ideal",
                           "--data", str(tmp_path / "data"), *args], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "STEWART_TOKEN": "t" * 24})
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert needle in proc.stderr and "Traceback" not in proc.stderr
