"""A run's complete record, its log.csv with units and metadata, the MCAP export, the re-check with
the payload it ran with, and the comparison of runs, through a real console.

Sources: docs/API.md ("Run records, export and comparison"; `GET /api/runs/{id}`, log.csv,
log.json, export, recheck, compare): each run stores the payload, thresholds, controller and its
parameter, feedforward, calibration, the trajectory's and configuration's hashes and the software
version; an exported MCAP file read with the `mcap` library has every channel with the run's sample
count; a bad format is 422 naming the allowed values."""
from __future__ import annotations

import csv
import hashlib
import io
import json
import re
import secrets

import pytest
from mcap.reader import make_reader

from control_core.config import load_config
from control_core.runtime.records import LOG_COLUMNS, LOG_UNITS
from support.runs import unbalanced_document

CFG = load_config()
#: A short move around z = 80 cm (1.5 s of running phase).
DOC = {"name": "records-nod", "samples": [
    {"t": 0.0, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0},
    {"t": 0.75, "x": 1.0, "y": 0, "z": 82, "alpha": 0, "beta": 1.0, "gamma": 0},
    {"t": 1.5, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0}]}
CHANNELS = ("/links/length", "/links/reference", "/valves", "/gains", "/forces", "/pose", "/cond", "/state")


@pytest.fixture(scope="module")
def records_console(tmp_path_factory):
    """One ideal-plant console with two finished runs of DOC: a computed-force run with the
    unbalanced payload, then (payload removed) a constant-gain run."""
    from support.console import Console
    base = tmp_path_factory.mktemp("records-console")
    console = Console(base / "data", secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer", "--speed", "4"],
                      base / "console.log")
    with console.client() as c:
        assert c.put("/api/payload", json=unbalanced_document()).status_code == 200
        traj = c.post("/api/trajectories", json=DOC)
        assert traj.status_code == 201, traj.text
        runs = []
        for controller, payload in (("computed_force", None), ("constant", {"masses": []})):
            if payload is not None:
                assert c.put("/api/payload", json=payload).status_code == 200
            r = c.post("/api/runs", json={"trajectory_id": traj.json()["id"], "controller": controller})
            assert r.status_code == 201, r.text
            console.wait_run(r.json()["id"], ("done",), timeout=60)
            runs.append(r.json()["id"])
    console.runs, console.trajectory_id = runs, traj.json()["id"]
    yield console
    console.stop()


def test_a_run_records_what_it_ran_with(records_console):
    c = records_console.client()
    first, second = (c.get(f"/api/runs/{i}").json() for i in records_console.runs)
    stored = c.get(f"/api/trajectories/{records_console.trajectory_id}").json()["document"]
    canonical = json.dumps(stored, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    assert first["payload"] == unbalanced_document() and first["payload_kgf"] == pytest.approx(150.0)
    assert second["payload"] == {"masses": []} and second["payload_kgf"] == 0.0
    for run in (first, second):
        assert run["trajectory_sha256"] == hashlib.sha256(canonical).hexdigest()
        assert run["trajectory_name"] == "records-nod"
        assert run["thresholds"] == {"cond_halt": CFG.safety.cond_halt, "cond_rate_warn": CFG.safety.cond_rate_warn}
        assert re.fullmatch(r"[0-9a-f]{64}", run["config_sha256"]) and run["software_version"]
        assert run["calibration_id"] is None and run["feedforward"] is False
    assert first["config_sha256"] == second["config_sha256"]
    assert first["controller"] == "computed_force" and first["tau"] > 0 and first["tau_source"] == "default"
    assert second["controller"] == "constant" and second["gain"] == 1.8 and second["tau_source"] is None
    listed = {r["id"]: r for r in c.get("/api/runs").json()}
    assert listed[first["id"]]["payload_kgf"] == pytest.approx(150.0) and listed[second["id"]]["payload"] == {"masses": []}


def _rows(c, run_id: str) -> list[dict]:
    r = c.get(f"/api/runs/{run_id}/log.csv")
    assert r.status_code == 200
    reader = csv.DictReader(io.StringIO(r.text))
    assert tuple(reader.fieldnames) == LOG_COLUMNS
    return list(reader)


def test_log_csv_names_its_units_and_carries_what_a_fit_needs(records_console):
    c = records_console.client()
    rows = _rows(c, records_console.runs[0])
    assert {"t_s", "cycle", "xi1_cm", "u_cmd1_V", "u1_V", "k1_V_per_cm", "f1_kgf", "push_margin1_kgf",
            "pull_margin6_kgf", "x_cm", "alpha_deg", "cond", "calibration"} <= set(LOG_COLUMNS)
    cycles = [int(r["cycle"]) for r in rows]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))      # every cycle, numbered
    act = CFG.actuator
    running = [r for r in rows if r["state"] == "running"]
    assert running and all(r["calibration"] == "" for r in rows)
    for r in running:
        for i in range(1, 7):
            f = float(r[f"f{i}_kgf"])
            assert float(r[f"push_margin{i}_kgf"]) == pytest.approx(act.push_capacity + f, abs=1e-6)
            assert float(r[f"pull_margin{i}_kgf"]) == pytest.approx(act.pull_capacity - f, abs=1e-6)
            u, u_cmd = float(r[f"u{i}_V"]), float(r[f"u_cmd{i}_V"])
            assert abs(u) <= act.u_max_v + 1e-9
            assert u == pytest.approx(max(-act.u_max_v, min(act.u_max_v, u_cmd)), abs=1e-12)
    meta = c.get(f"/api/runs/{records_console.runs[0]}/log.json").json()
    assert [col["name"] for col in meta["columns"]] == list(LOG_COLUMNS)
    units = {col["name"]: col["unit"] for col in meta["columns"]}
    assert units == LOG_UNITS and units["k3_V_per_cm"] == "V/cm" and units["alpha_deg"] == "deg"
    assert all(col["description"] for col in meta["columns"])
    assert meta["run"]["payload_kgf"] == pytest.approx(150.0) and meta["control_rate_hz"] == CFG.control.rate_hz
    assert c.get("/api/runs/nope/log.json").status_code == 404


def test_the_mcap_export_has_every_channel_with_the_run_s_sample_count(records_console):
    c = records_console.client()
    run_id = records_console.runs[0]
    rows = _rows(c, run_id)
    r = c.get(f"/api/runs/{run_id}/export", params={"format": "mcap"})
    assert r.status_code == 200 and r.headers["content-type"] == "application/x-mcap"
    assert int(r.headers["content-length"]) == len(r.content)
    reader = make_reader(io.BytesIO(r.content))
    summary = reader.get_summary()
    topics = {ch.id: ch.topic for ch in summary.channels.values()}
    counts = {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}
    assert set(topics.values()) == set(CHANNELS) | {"/events"}
    assert all(counts[t] == len(rows) for t in CHANNELS), counts
    for ch in summary.channels.values():
        assert ch.message_encoding == "json" and summary.schemas[ch.schema_id].encoding == "jsonschema"
    states = [json.loads(m.data)["state"] for _, ch, m in reader.iter_messages(topics=["/state"])]
    assert states == [row["state"] for row in rows]
    changes = sum(1 for a, b in zip([None] + states, states) if a != b)
    events = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/events"])]
    assert sum(1 for e in events if e["kind"] == "state" and e["source"] == "log") == changes
    pose = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/pose"])]
    assert pose[-1]["z_cm"] == pytest.approx(float(rows[-1]["z_cm"])) and pose[-1]["t_s"] == float(rows[-1]["t_s"])
    times = [m.log_time for _, _, m in reader.iter_messages(topics=["/cond"])]
    created = c.get(f"/api/runs/{run_id}").json()["created"]
    assert times[0] == int(created * 1e9) and times[1] - times[0] == round(1e9 / CFG.control.rate_hz)
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["run"]["id"] == run_id and json.loads(meta["run"]["payload"]) == unbalanced_document()
    csv_export = c.get(f"/api/runs/{run_id}/export", params={"format": "csv"})
    assert csv_export.status_code == 200 and csv_export.text == c.get(f"/api/runs/{run_id}/log.csv").text


def test_a_bad_export_format_names_the_allowed_ones(records_console):
    c = records_console.client()
    for params in ({"format": "rosbag"}, {}):
        r = c.get(f"/api/runs/{records_console.runs[0]}/export", params=params)
        assert r.status_code == 422, r.text
        assert "format" in r.text and ("'mcap'" in r.text and "'csv'" in r.text or not params), r.text
    assert c.get("/api/runs/nope/export", params={"format": "mcap"}).status_code == 404


def test_the_recheck_uses_the_payload_then_and_says_what_changed(records_console):
    c = records_console.client()
    first, second = records_console.runs
    r = c.get(f"/api/runs/{first}/recheck")
    assert r.status_code == 200, r.text
    got = r.json()
    assert got["check"]["ok"] is True and got["check"]["payload_kgf"] == pytest.approx(150.0)
    assert got["then"]["payload"] == unbalanced_document() and got["now"]["payload"] == {"masses": []}
    assert [ch["what"] for ch in got["changes"]] == ["payload"]
    message = got["changes"][0]["message"]
    assert message.startswith("payload changed since: 150 → 0 kgf (then 150 kgf at (") and "now none" in message, message
    same = c.get(f"/api/runs/{second}/recheck").json()
    assert same["changes"] == [] and same["check"]["payload_kgf"] == 0.0
    assert c.get("/api/runs/nope/recheck").status_code == 404


def test_runs_compare_on_trajectory_time(records_console):
    c = records_console.client()
    first, second = records_console.runs
    r = c.get("/api/runs/compare", params={"ids": f"{first},{second}", "points": 50})
    assert r.status_code == 200, r.text
    got = r.json()["runs"]
    assert [g["run"]["id"] for g in got] == [first, second]
    for g in got:
        s = g["series"]
        assert 2 <= len(s["t_s"]) <= 51 and s["t_s"][0] == 0.0 and s["t_s"] == sorted(s["t_s"])
        assert len(s["spread_cm"]) == len(s["t_s"]) and all(len(s[k]) == 6 for k in ("error_cm", "f_kgf", "u_V"))
        assert all(len(series) == len(s["t_s"]) for k in ("error_cm", "f_kgf", "u_V") for series in s[k])
        assert s["rows"] >= len(s["t_s"]) and s["t_s"][-1] == pytest.approx(1.5, abs=0.02)
    assert got[0]["run"]["payload_kgf"] == pytest.approx(150.0) and "spec" not in got[0]["run"]
    for ids in (first, f"{first},{first}", ",".join([first] * 7)):
        bad = c.get("/api/runs/compare", params={"ids": ids})
        assert bad.status_code == 422 and "2 to 6" in bad.text, bad.text
    assert c.get("/api/runs/compare", params={"ids": f"{first},nope"}).status_code == 404
    assert c.get("/api/runs/compare", params={"ids": f"{first},{second}", "points": 5}).status_code == 422
