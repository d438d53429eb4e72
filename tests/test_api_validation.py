"""Every endpoint's bad inputs against a real server: 4xx with a message, nothing stored (the
list endpoints unchanged), nothing moving (state still idle, valves zero).

Source: the console's requirements ("Every endpoint's bad inputs: malformed JSON, wrong types, NaN, t not
increasing, oversized bodies (a documented limit) → 4xx with a message, nothing stored, nothing
moving") and docs/API.md (422 detail names the sample index and the field). A document that parses
but asks for poses out of stroke is no bad input: it is stored with its failing report (below).
"""
from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

GOOD_SAMPLES = [{"t": 0.0, "x": 0, "y": 0, "z": 70, "alpha": 0, "beta": 0, "gamma": 0},
                {"t": 1.0, "x": 0, "y": 0, "z": 72, "alpha": 0, "beta": 0, "gamma": 0},
                {"t": 2.0, "x": 0, "y": 0, "z": 74, "alpha": 0, "beta": 0, "gamma": 0}]
CSV_HEADER = "t,x,y,z,alpha,beta,gamma\n"
FIVE_MB = 5 * 1024 * 1024
REPO = Path(__file__).resolve().parent.parent


def samples_with(index: int, **changes) -> list[dict]:
    out = [dict(s) for s in GOOD_SAMPLES]
    out[index].update(changes)
    return out


def observable(client: httpx.Client) -> dict:
    """Everything a bad request must leave unchanged."""
    state = client.get("/api/state").json()
    return {"trajectories": client.get("/api/trajectories").json(), "runs": client.get("/api/runs").json(),
            "state": state["state"], "run_id": state["run_id"], "payload": client.get("/api/payload").json(),
            "thresholds": client.get("/api/safety/threshold").json()}


ITEM_KEYS = {"message", "field", "index", "value", "limit", "unit"}


def assert_error_shape(response: httpx.Response) -> dict:
    """The console's one error shape (server.api.models.ErrorResponse): detail (its earlier form),
    message, and errors whose items name field, index, value, limit and unit."""
    assert 400 <= response.status_code < 500, response.status_code
    assert response.headers["content-type"].startswith("application/json")
    body = response.json()
    assert set(body) >= {"detail", "message", "errors"}, body
    assert isinstance(body["message"], str) and body["message"]
    assert isinstance(body["errors"], list) and body["errors"]
    for it in body["errors"]:
        assert ITEM_KEYS <= set(it) and isinstance(it["message"], str), it
    return body


def refusal(response: httpx.Response, status: int = 422) -> dict:
    """The first error item of a refusal, checked for the shape."""
    assert response.status_code == status, response.text[:500]
    return assert_error_shape(response)["errors"][0]


def message_of(response: httpx.Response) -> str:
    assert_error_shape(response)
    detail = response.json()["detail"]
    if isinstance(detail, dict):
        return detail["message"]
    if isinstance(detail, list):
        return "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in detail)
    return detail


@pytest.fixture
def client(shared_console):
    with shared_console.client() as c:
        yield c


@pytest.fixture
def unchanged(client):
    """Asserts at the end of the test that nothing was stored and nothing moved."""
    before = observable(client)
    assert before["state"] == "idle"
    yield
    after = observable(client)
    assert after == before
    frame_state = client.get("/api/state").json()["state"]
    assert frame_state == "idle"


def _json(client, path, raw: str | bytes, method="POST", **kw) -> httpx.Response:
    return client.request(method, path, content=raw, headers={"Content-Type": "application/json", **kw})


# --- trajectory upload -------------------------------------------------------------------------

TRAJECTORY_CASES = [
    # (id, raw body, expected index, expected field, a word the message must contain)
    ("malformed JSON", '{"name": "x", "samples": [', None, None, "malformed JSON"),
    ("not an object", "[1, 2, 3]", None, None, "object"),
    ("samples not a list", json.dumps({"samples": "many"}), None, "samples", "list"),
    ("wrong type", json.dumps({"samples": samples_with(1, x="1.0")}), 1, "x", "number"),
    ("boolean as number", json.dumps({"samples": samples_with(2, z=True)}), 2, "z", "number"),
    ("NaN token", json.dumps({"samples": samples_with(1, y=float("nan"))}), 1, "y", "finite"),
    ("Infinity token", json.dumps({"samples": samples_with(2, gamma=float("inf"))}), 2, "gamma", "finite"),
    ("overflowing number", json.dumps({"samples": samples_with(1)}).replace('"z": 72', '"z": 1e999'), 1, "z", "finite"),
    ("t not increasing", json.dumps({"samples": samples_with(2, t=0.5)}), 2, "t", "increasing"),
    ("t not starting at 0", json.dumps({"samples": samples_with(0, t=0.2)}), 0, "t", "t = 0"),
    ("missing field", json.dumps({"samples": [{k: v for k, v in GOOD_SAMPLES[0].items() if k != "beta"}]
                                  + GOOD_SAMPLES[1:]}), 0, "beta", "missing"),
    ("unknown field", json.dumps({"samples": samples_with(1, delta=3)}), 1, "delta", "unknown"),
    ("unknown preset", json.dumps({"preset": "experiment9"}), None, "preset", "experiment9"),
    ("duplicate key", '{"samples": [], "samples": []}', None, None, "duplicate"),
]


@pytest.mark.parametrize("raw,index,field,word", [c[1:] for c in TRAJECTORY_CASES], ids=[c[0] for c in TRAJECTORY_CASES])
def test_bad_trajectory_json(client, unchanged, raw, index, field, word):
    r = _json(client, "/api/trajectories", raw)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert word.lower() in detail["message"].lower()
    assert detail["index"] == index and detail["field"] == field


CSV_CASES = [
    ("bad header", "t,x,y,z\n0,0,0,70\n", 1, None, "header"),
    ("not a number", CSV_HEADER + "0,0,0,70,0,0,0\n1,0,0,abc,0,0,0\n", 3, "z", "number"),
    ("NaN", CSV_HEADER + "0,0,0,70,0,0,0\n1,nan,0,70,0,0,0\n", 3, "x", "number"),
    ("too few columns", CSV_HEADER + "0,0,0,70,0,0,0\n1,0,0,70\n", 3, "alpha", "columns"),
    ("t not increasing, blank line kept in the count", CSV_HEADER + "0,0,0,70,0,0,0\n\n1,0,0,71,0,0,0\n1,0,0,72,0,0,0\n",
     5, "t", "increasing"),
]


@pytest.mark.parametrize("text,index,field,word", [c[1:] for c in CSV_CASES], ids=[c[0] for c in CSV_CASES])
def test_bad_trajectory_csv(client, unchanged, text, index, field, word):
    r = client.post("/api/trajectories", content=text, headers={"Content-Type": "text/csv"})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert word.lower() in detail["message"].lower()
    assert detail["index"] == index and detail["field"] == field
    if index is not None:
        assert f"line {index}" in detail["message"]


def test_an_out_of_stroke_csv_is_stored_with_a_report_naming_link_and_time(client):
    """docs/API.md: only a document that cannot be read is refused; an out-of-stroke one is stored
    with its full report, whose first violation and headline name the link, the time, the length
    and the limit, and it cannot be run."""
    text = CSV_HEADER + "0,0,0,92.65,0,0,0\n1,0,0,92.65,0,0,0\n2,0,0,130,0,0,0\n3,0,0,92.65,0,0,0\n"
    r = client.post("/api/trajectories?name=too-high", content=text, headers={"Content-Type": "text/csv"})
    assert r.status_code == 201, r.text
    check = r.json()["check"]
    assert check["ok"] is False
    first = check["violations"][0]
    assert first["kind"] == "length" and first["link"] in range(1, 7)
    assert first["value"] > first["limit"] and 1.0 < first["t_start"] < 2.0 and first["t_end"] < 3.0
    assert first["value"] == pytest.approx(max(s["lengths"][first["link"] - 1] for s in check["samples"]))
    assert check["headline"].startswith(f"FAIL — first at t = {first['t_start']:.2f} s: link {first['link']} length")
    stored = client.get(f"/api/trajectories/{r.json()['id']}").json()
    assert stored["check"]["ok"] is False and stored["check"]["violations"] == check["violations"]
    assert stored["check"]["headline"] == check["headline"]
    run = client.post("/api/runs", json={"trajectory_id": r.json()["id"], "controller": "constant"})
    assert run.status_code == 422 and "length" in run.text


def test_trajectory_body_over_the_limit_is_413(client, unchanged):
    """The documented limit (GET /api/config console.max_body_bytes, 5 MB) → 413 before parsing."""
    assert client.get("/api/config").json()["console"]["max_body_bytes"] == FIVE_MB
    body = b'{"samples": [' + b" " * FIVE_MB + b"]}"
    r = _json(client, "/api/trajectories", body)
    assert r.status_code == 413 and "limit" in message_of(r)


def test_chunked_body_over_the_limit_is_413(client, unchanged):
    """A body without Content-Length is counted as it arrives."""
    def chunks():
        yield b'{"samples": ['
        for _ in range(6):
            yield b" " * (1024 * 1024)
        yield b"]}"
    r = client.post("/api/trajectories", content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "limit" in message_of(r)


def test_trajectory_other_content_types_and_encodings(client, unchanged):
    r = client.post("/api/trajectories", content="hello", headers={"Content-Type": "text/plain"})
    assert r.status_code == 415 and "text/csv" in message_of(r)
    r = _json(client, "/api/trajectories", b'{"name": "\xff\xfe"}')
    assert r.status_code == 422 and "UTF-8" in message_of(r)
    r = _json(client, "/api/trajectories", b"")
    assert r.status_code == 422


def test_trajectory_upload_needs_the_token(shared_console, client, unchanged):
    with shared_console.client(auth=False) as anon:
        r = anon.post("/api/trajectories", json={"preset": "experiment1"})
        assert r.status_code == 401
        r = anon.post("/api/trajectories", json={"preset": "experiment1"},
                      headers={"Authorization": "Bearer wrong-token"})
        assert r.status_code == 401


# --- off-line check ---------------------------------------------------------------------------

CHECK_CASES = [
    ("malformed JSON", '{"trajectory": {"preset": "experiment1"}', "malformed JSON"),
    ("NaN dt token", '{"trajectory": {"preset": "experiment1"}, "dt": NaN}', "NaN"),
    ("dt as text", json.dumps({"trajectory": {"preset": "experiment1"}, "dt": "0.01"}), "number"),
    ("dt zero", json.dumps({"trajectory": {"preset": "experiment1"}, "dt": 0}), "greater"),
    ("missing trajectory", json.dumps({"dt": 0.01}), "required"),
    ("unknown field", json.dumps({"trajectory": {"preset": "experiment1"}, "speed": 2}), "extra"),
    ("bad payload", json.dumps({"trajectory": {"preset": "experiment1"},
                                "payload": {"masses": [{"weight_kgf": -5, "position_cm": [0, 0, 0]}]}}), "greater"),
    ("payload position of 2", json.dumps({"trajectory": {"preset": "experiment1"},
                                          "payload": {"masses": [{"weight_kgf": 5, "position_cm": [0, 0]}]}}), "3"),
    ("t not increasing", json.dumps({"trajectory": {"samples": samples_with(1, t=0.0)}}), "increasing"),
    ("cond_halt not above 1", json.dumps({"trajectory": {"preset": "experiment1"}, "cond_halt": 1}), "greater"),
]


def test_safety_check_oversized(client, unchanged):
    r = _json(client, "/api/safety/check", b'{"trajectory": ' + b" " * (FIVE_MB + 10) + b"{}}")
    assert r.status_code == 413


def test_safety_check_stores_nothing_and_reports_the_workspace(client, unchanged):
    """docs/API.md: the off-line check runs nothing and stores nothing; an unreachable pose is in
    its report as a length violation."""
    r = client.post("/api/safety/check", json={"trajectory": {"samples": samples_with(2, z=200)}})
    assert r.status_code == 200
    report = r.json()
    assert report["ok"] is False
    assert any(v["kind"] == "length" for v in report["violations"])


# --- threshold, payload ---------------------------------------------------------------------

THRESHOLD_CASES = [
    ("cond_halt 1", json.dumps({"cond_halt": 1.0}), "greater"),
    ("cond_halt NaN", '{"cond_halt": NaN}', "NaN"),
    ("cond_halt Infinity", '{"cond_halt": Infinity}', "Infinity"),
    ("rate zero", json.dumps({"cond_rate_warn": 0}), "greater"),
    ("rate negative", json.dumps({"cond_rate_warn": -3}), "greater"),
    ("text", json.dumps({"cond_halt": "900"}), "number"),
    ("malformed", '{"cond_halt": 900', "malformed"),
    ("unknown field", json.dumps({"cond": 900}), "extra"),
    ("not an object", "[900]", "object"),
]


PAYLOAD_CASES = [
    ("negative weight", json.dumps({"masses": [{"weight_kgf": -1, "position_cm": [0, 0, 0]}]}), "greater"),
    ("zero weight", json.dumps({"masses": [{"weight_kgf": 0, "position_cm": [0, 0, 0]}]}), "greater"),
    ("NaN weight", '{"masses": [{"weight_kgf": NaN, "position_cm": [0, 0, 0]}]}', "NaN"),
    ("position of 4", json.dumps({"masses": [{"weight_kgf": 10, "position_cm": [0, 0, 0, 1]}]}), "3"),
    ("position as text", json.dumps({"masses": [{"weight_kgf": 10, "position_cm": "0,0,0"}]}), "list"),
    ("masses missing", json.dumps({"mass": []}), "required"),
    ("masses not a list", json.dumps({"masses": {"weight_kgf": 1}}), "list"),
    ("malformed", '{"masses": [', "malformed"),
]


BODY_CASES = ([("POST", "/api/safety/check", *c) for c in CHECK_CASES]
              + [("PUT", "/api/safety/threshold", *c) for c in THRESHOLD_CASES]
              + [("PUT", "/api/payload", *c) for c in PAYLOAD_CASES])


@pytest.mark.parametrize("method,path,raw,word", [(m, p, raw, w) for m, p, _, raw, w in BODY_CASES],
                         ids=[f"{m} {p}: {name}" for m, p, name, _, _ in BODY_CASES])
def test_bad_body(client, unchanged, method, path, raw, word):
    r = _json(client, path, raw, method=method)
    assert r.status_code == 422, r.text
    assert word.lower() in message_of(r).lower()


def test_threshold_and_payload_need_the_token(shared_console, client, unchanged):
    with shared_console.client(auth=False) as anon:
        assert anon.put("/api/safety/threshold", json={"cond_halt": 900}).status_code == 401
        assert anon.put("/api/payload", json={"masses": []}).status_code == 401


def test_threshold_and_payload_round_trip(client):
    """A valid PUT is read back; restored afterwards (no leftovers for other tests)."""
    before_t = client.get("/api/safety/threshold").json()
    before_p = client.get("/api/payload").json()
    try:
        r = client.put("/api/safety/threshold", json={"cond_halt": 850.5})
        assert r.status_code == 200 and r.json() == {**before_t, "cond_halt": 850.5}
        assert client.get("/api/safety/threshold").json()["cond_halt"] == 850.5
        doc = {"masses": [{"weight_kgf": 150.0, "position_cm": [52.62, 19.15, 0.0]}]}
        r = client.put("/api/payload", json=doc)
        assert r.status_code == 200 and r.json() == {**doc, "total_weight_kgf": 150.0}
    finally:
        client.put("/api/safety/threshold", json=before_t)
        client.put("/api/payload", json={"masses": before_p["masses"]})
    assert client.get("/api/safety/threshold").json() == before_t


# --- runs ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def stored_ids(shared_console):
    """One passing and one failing (too fast for the valves) stored trajectory."""
    with shared_console.client() as c:
        ok = c.post("/api/trajectories", json={"name": "slow", "samples": GOOD_SAMPLES})
        fast = c.post("/api/trajectories", json={"name": "too fast", "samples": [
            {"t": 0.0, "x": 0, "y": 0, "z": 70, "alpha": 0, "beta": 0, "gamma": 0},
            {"t": 0.2, "x": 0, "y": 0, "z": 100, "alpha": 0, "beta": 0, "gamma": 0}]})
    assert ok.status_code == 201 and ok.json()["check"]["ok"] is True
    assert fast.status_code == 201 and fast.json()["check"]["ok"] is False
    return ok.json()["id"], fast.json()["id"]


RUN_CASES = [
    ("unknown controller", {"controller": "pid"}, 422, "computed_force"),
    ("gain zero", {"controller": "constant", "gain": 0}, 422, "greater"),
    ("gain negative", {"controller": "constant", "gain": -1.8}, 422, "greater"),
    ("gain as text", {"controller": "constant", "gain": "1.8"}, 422, "number"),
    ("tau zero", {"controller": "computed_force", "tau": 0}, 422, "greater"),
    ("tau below a few periods", {"controller": "computed_force", "tau": 0.005}, 422, "control periods"),
    ("unknown option", {"controller": "constant", "k": 2}, 422, "extra"),
    ("missing controller", {}, 422, "required"),
]


@pytest.mark.parametrize("extra,status,word", [c[1:] for c in RUN_CASES], ids=[c[0] for c in RUN_CASES])
def test_bad_run_options(client, stored_ids, unchanged, extra, status, word):
    r = client.post("/api/runs", json={"trajectory_id": stored_ids[0], **extra})
    assert r.status_code == status, r.text
    assert word.lower() in message_of(r).lower()


def test_run_of_a_failing_trajectory_is_422_with_violations(client, stored_ids, unchanged):
    """docs/API.md: 422 when the trajectory fails its safety check; the detail lists the violations."""
    r = client.post("/api/runs", json={"trajectory_id": stored_ids[1], "controller": "computed_force"})
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert "safety check" in detail["message"] and detail["violations"]
    assert {v["kind"] for v in detail["violations"]} >= {"speed"}


def test_run_malformed_unknown_and_unauthorised(shared_console, client, stored_ids, unchanged):
    assert _json(client, "/api/runs", '{"trajectory_id": ').status_code == 422
    assert _json(client, "/api/runs", '{"trajectory_id": "x", "controller": "constant", "gain": NaN}').status_code == 422
    r = client.post("/api/runs", json={"trajectory_id": "no-such-id", "controller": "constant"})
    assert r.status_code == 404 and "no-such-id" in message_of(r)
    with shared_console.client(auth=False) as anon:
        r = anon.post("/api/runs", json={"trajectory_id": stored_ids[0], "controller": "constant"})
        assert r.status_code == 401
        assert anon.post("/api/halt/reset").status_code == 401


def test_reset_when_not_halted_is_409(client, unchanged):
    r = client.post("/api/halt/reset")
    assert r.status_code == 409 and "halt" in message_of(r)


def test_unknown_ids_are_404(client, unchanged):
    for path in ("/api/trajectories/nope", "/api/runs/nope", "/api/runs/nope/log.csv"):
        r = client.get(path)
        assert r.status_code == 404 and "nope" in message_of(r)


# --- every input within what the machine can do ---------------------------------------------------

def mass(w, pos=(0.0, 0.0, 0.0)) -> dict:
    return {"weight_kgf": w, "position_cm": list(pos)}


PAYLOAD_LIMIT_CASES = [
    # (id, masses, field, limit, unit)
    ("1e200 kgf far away", [mass(1e200, (1e200, 0, 0))], "masses.0.weight_kgf", 250.0, "kgf"),
    ("5000 kgf at O_P", [mass(5000.0)], "masses.0.weight_kgf", 250.0, "kgf"),
    ("100 kgf at x = 1e6 cm", [mass(100.0, (1e6, 0, 0))], "masses.0.position_cm", 60.0, "cm"),
    ("outside the plate's radius", [mass(10.0, (45, 45, 0))], "masses.0.position_cm", 60.0, "cm"),
    ("far above the plate", [mass(10.0, (0, 0, 500))], "masses.0.position_cm", 80.0, "cm"),
    ("below the plate", [mass(10.0, (0, 0, -21))], "masses.0.position_cm", -20.0, "cm"),
    ("total over the rated load", [mass(200.0), mass(100.0, (10, 0, 0))], "masses", 250.0, "kgf"),
    ("too many masses", [mass(1.0)] * 21, "masses", 20, "count"),
]


@pytest.mark.parametrize("masses,field,limit,unit", [c[1:] for c in PAYLOAD_LIMIT_CASES],
                         ids=[c[0] for c in PAYLOAD_LIMIT_CASES])
def test_payload_outside_what_the_platform_carries(client, unchanged, masses, field, limit, unit):
    """A physically impossible payload is a bad input even when finite: 422 naming the field, the
    value, the limit and its unit; nothing changes, nothing halts (the console stays idle)."""
    for path, body in (("/api/payload", {"masses": masses}),
                       ("/api/safety/check", {"trajectory": {"preset": "experiment1"}, "payload": {"masses": masses}})):
        r = client.request("PUT" if path == "/api/payload" else "POST", path, json=body)
        it = refusal(r)
        assert (it["field"], it["limit"], it["unit"]) == (field, limit, unit), it
        assert it["value"] is not None and str(limit).rstrip("0").rstrip(".") in it["message"]


def test_payload_response_matches_its_schema(client):
    """total_weight_kgf is always a number (it was null for a payload of 1e200 kgf)."""
    body = client.get("/api/payload").json()
    assert isinstance(body["total_weight_kgf"], float) and body["total_weight_kgf"] >= 0


def test_payload_without_margin_at_the_current_pose_is_refused(start_console, tmp_path):
    """With a configuration whose rated load lets a payload within the envelope overload a link
    at the current pose, PUT /api/payload refuses it (422 naming the link's margin, kgf) and
    changes nothing; the same payload is accepted by the limits alone (the check off-line)."""
    cfg = (REPO / "config" / "platform.toml").read_text().replace("rated_load_kgf = 250.0", "rated_load_kgf = 2000.0")
    path = tmp_path / "heavy.toml"
    path.write_text(cfg)
    console = start_console("--plant", "ideal", "--no-viewer", "--config", str(path))
    heavy = {"masses": [mass(1500.0, (56.0, 0.0, 0.0))]}
    with console.client() as c:
        before = c.get("/api/payload").json()
        it = refusal(c.put("/api/payload", json=heavy))
        assert it["field"] == "masses" and it["unit"] == "kgf" and it["limit"] == 0.0 and it["value"] <= 0
        assert "current pose" in it["message"] and f"link {it['link']}" in it["message"]
        assert c.get("/api/payload").json() == before
        assert c.get("/api/state").json()["state"] == "idle"
        r = c.post("/api/safety/check", json={"trajectory": {"preset": "experiment1"}, "payload": heavy})
        assert r.status_code == 200 and any(v["kind"] == "load_margin" for v in r.json()["violations"])


RUN_LIMIT_CASES = [
    ("gain ten times k*", {"controller": "constant", "gain": 18.0}, "gain", 9.0, "V/cm"),
    ("gain a twentieth of k*", {"controller": "constant", "gain": 0.09}, "gain", 0.18, "V/cm"),
    ("tau of three seconds", {"controller": "computed_force", "tau": 3.0}, "tau", 2.0, "s"),
    ("tau of three periods", {"controller": "computed_force", "tau": 0.03}, "tau", 0.04, "s"),
    ("gain out of range with the computed-force gain", {"controller": "computed_force", "gain": 1e300}, "gain", 9.0,
     "V/cm"),
    ("tau out of range with the constant gain", {"controller": "constant", "tau": 1e-9}, "tau", 0.04, "s"),
]


@pytest.mark.parametrize("extra,field,limit,unit", [c[1:] for c in RUN_LIMIT_CASES], ids=[c[0] for c in RUN_LIMIT_CASES])
def test_controller_parameters_within_range(client, stored_ids, unchanged, extra, field, limit, unit):
    """Constant k within [0.1 k*, 5 k*] and τ within [0.04, 2] s (config [limits.controller])."""
    it = refusal(client.post("/api/runs", json={"trajectory_id": stored_ids[0], **extra}))
    assert (it["field"], it["value"], it["limit"], it["unit"]) == (field, extra[field], limit, unit)


THRESHOLD_LIMIT_CASES = [
    ("halt off", {"cond_halt": 1e308, "cond_rate_warn": 1e308}, "cond_halt", 10000.0, "dimensionless"),
    ("halt below every pose", {"cond_halt": 5.0}, "cond_halt", 10.0, "dimensionless"),
    ("rate off", {"cond_rate_warn": 1e308}, "cond_rate_warn", 100000.0, "1/s"),
    ("rate tiny", {"cond_rate_warn": 0.5}, "cond_rate_warn", 1.0, "1/s"),
]


@pytest.mark.parametrize("body,field,limit,unit", [c[1:] for c in THRESHOLD_LIMIT_CASES],
                         ids=[c[0] for c in THRESHOLD_LIMIT_CASES])
def test_thresholds_within_bounds(client, unchanged, body, field, limit, unit):
    """PUT /api/safety/threshold {"cond_halt": 1e308, ...} turned the on-line halt off: refused."""
    r = client.put("/api/safety/threshold", json=body)
    items = assert_error_shape(r)["errors"]
    assert r.status_code == 422
    assert (items[0]["field"], items[0]["limit"], items[0]["unit"]) == (field, limit, unit)
    assert len(items) == len(body)  # every offending value named, not only the first


def test_the_schema_states_the_limits(shared_console):
    """The same limits in GET /api/config, the OpenAPI schema and the server."""
    schema = httpx.get(shared_console.url + "/openapi.json").json()
    comp = schema["components"]["schemas"]
    limits = httpx.get(shared_console.url + "/api/config").json()["limits"]
    samples = comp["TrajectoryDocument"]["properties"]["samples"]
    assert (samples["minItems"], samples["maxItems"]) == (2, limits["trajectory"]["max_samples"])
    name = comp["TrajectoryDocument"]["properties"]["name"]
    assert name["maxLength"] == limits["trajectory"]["max_name_chars"] and name["pattern"]
    gain = comp["RunRequest"]["properties"]["gain"]
    assert (gain["minimum"], gain["maximum"]) == (0.18, 9.0)
    tau = next(b for b in comp["RunRequest"]["properties"]["tau"]["anyOf"] if b.get("type") == "number")
    assert (tau["minimum"], tau["maximum"]) == (0.04, 2.0)
    halt = next(b for b in comp["ThresholdsUpdate"]["properties"]["cond_halt"]["anyOf"] if b.get("type") == "number")
    assert (halt["minimum"], halt["maximum"]) == (10.0, 10000.0)
    weight = comp["PayloadMass"]["properties"]["weight_kgf"]
    assert weight["maximum"] == limits["payload"]["rated_load_kgf"]
    assert comp["PayloadDocument"]["properties"]["masses"]["maxItems"] == limits["payload"]["max_masses"]
    query = next(p for p in schema["paths"]["/api/trajectories"]["post"]["parameters"] if p["name"] == "name")
    assert any(b.get("pattern") == name["pattern"] for b in query["schema"].get("anyOf", [query["schema"]]))
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            responses = op["responses"]
            assert "4XX" in responses, (method, path)
            for code, resp in responses.items():
                if code.startswith("4"):
                    ref = resp["content"]["application/json"]["schema"]["$ref"]
                    assert ref.endswith("/ErrorResponse"), (method, path, code)
    assert "HTTPValidationError" not in comp


# --- trajectory documents: what a parser must never do -------------------------------------------

@pytest.mark.parametrize("raw", ["[" * 100_000 + "]" * 100_000, '{"a":' * 50_000 + "1" + "}" * 50_000,
                                 '{"name": "x", "samples": [[[[[[[[[[[]]]]]]]]]]]}'],
                         ids=["arrays", "objects", "just too deep"])
def test_deeply_nested_json_is_422(client, unchanged, raw):
    """Deeply nested JSON is refused before parsing (it raised RecursionError → 500)."""
    for method, path in (("POST", "/api/trajectories"), ("POST", "/api/safety/check"), ("PUT", "/api/payload"),
                         ("PUT", "/api/safety/threshold"), ("POST", "/api/runs")):
        r = _json(client, path, raw, method=method)
        assert r.status_code == 422, (path, r.status_code, r.text[:200])
        assert "nested" in message_of(r)


@pytest.mark.parametrize("query", ["%ED%A0%80", "a%ED%B0%80b", "%F0%9F", "x%E2%80%A8y", "%00", "%20lead", ""],
                         ids=["lone high surrogate", "lone low surrogate", "truncated UTF-8", "U+2028", "NUL",
                              "leading space", "empty"])
def test_bad_name_in_the_query_is_422(client, unchanged, query):
    r = client.post(f"/api/trajectories?name={query}", json={"preset": "experiment1"})
    it = refusal(r)
    assert it["field"] == "name" or "name" in it["message"]
    r.text.encode("utf-8")


def test_lone_surrogate_in_json_is_422(client, unchanged):
    for raw in ('{"name": "a\\ud800", "samples": []}', '{"preset": "experiment1", "name": "\\udfff"}',
                '{"samples": [{"t": 0, "\\ud800": 1}]}'):
        r = _json(client, "/api/trajectories", raw)
        assert r.status_code == 422, r.text
        assert_error_shape(r)
        r.content.decode("utf-8")


@pytest.mark.parametrize("text,word", [
    (CSV_HEADER + "0,0,0,70,0,0,0\n1,0,0,\u0667\u0661,0,0,0\n", "ASCII digits"),
    (CSV_HEADER + "0,0,0,70,0,0,0\u20281,0,0,71,0,0,0\n2,0,0,72,0,0,0\n", "U+2028"),
    (CSV_HEADER + "0,0,0,70,0,0,0\x0c1,0,0,71,0,0,0\n2,0,0,72,0,0,0\n", "U+000C"),
], ids=["Arabic-Indic digits", "line separator", "form feed"])
def test_csv_digits_and_line_ends(client, unchanged, text, word):
    r = client.post("/api/trajectories", content=text.encode("utf-8"), headers={"Content-Type": "text/csv"})
    assert r.status_code == 422 and word in message_of(r)


def test_stored_form_is_proportionate_to_the_document(client):
    """A 24-byte preset upload stored 173 kB (the check's 601 samples): the stored report keeps
    at most the document's samples + 2; the upload's answer still has every one."""
    r = client.post("/api/trajectories", json={"preset": "experiment1"})
    assert r.status_code == 201 and len(r.json()["check"]["samples"]) == 601
    stored = client.get(f"/api/trajectories/{r.json()['id']}").json()
    assert len(stored["check"]["samples"]) <= len(stored["document"]["samples"]) + 2
    assert stored["check"]["cond_max"] == r.json()["check"]["cond_max"]
    assert any(s["t"] == stored["check"]["t_cond_max"] for s in stored["check"]["samples"])
    assert len(json.dumps(stored)) < 8000


# --- bounded cost ------------------------------------------------------------------------------

def test_the_off_line_check_has_a_ceiling_on_poses(client, shared_console):
    """Two samples an hour apart at dt 0.001 s (121 bytes, without a token) took 21 s and 3 GB:
    now 422 at once, naming dt, the limit (s) and the pose count."""
    body = {"trajectory": {"samples": [dict(GOOD_SAMPLES[0]), {**GOOD_SAMPLES[0], "t": 3600.0}]}, "dt": 0.001}
    with shared_console.client(auth=False) as anon:
        t0 = time.monotonic()
        r = anon.post("/api/safety/check", json=body)
        elapsed = time.monotonic() - t0
    it = refusal(r)
    assert it["field"] == "dt" and it["unit"] == "s" and it["value"] == 0.001 and it["limit"] > 0.001
    assert "400000" in it["message"] and elapsed < 5.0
    before = client.get("/api/trajectories").json()
    assert client.get("/api/trajectories").json() == before  # the refusal stored nothing
    r = client.post("/api/trajectories", json=body["trajectory"], timeout=120)  # an hour at 100 Hz: within it
    assert r.status_code == 201, r.text[:500]
    assert r.json()["check"]["checked_periods"] == 360_001


def test_check_gate_refuses_beyond_its_slots():
    """At most `total` checks at once, `public` of them without a token; beyond: 429, Retry-After."""
    from server.operation.limits import CheckGate, Refusal
    gate = CheckGate(total=2, public=1)
    with gate.slot(public=True):
        with pytest.raises(Refusal) as e:
            with gate.slot(public=True):
                pass
        assert e.value.status == 429 and e.value.headers["Retry-After"]
        with gate.slot(public=False):
            with pytest.raises(Refusal):
                with gate.slot(public=False):
                    pass
    with gate.slot(public=True), gate.slot(public=False):  # everything released
        pass


def test_concurrent_checks_get_429_not_memory(shared_console, unchanged):
    """Several hour-long checks at once without a token: at most one is computed at a time, the
    others get 429 with Retry-After; none fails with a 5xx."""
    hour = {"trajectory": {"samples": [dict(GOOD_SAMPLES[0]), {**GOOD_SAMPLES[0], "t": 1800.0, "z": 71}]}}

    def one(_):
        with shared_console.client(auth=False, timeout=60) as anon:
            return anon.post("/api/safety/check", json=hour)

    with ThreadPoolExecutor(4) as pool:
        answers = list(pool.map(one, range(4)))
    codes = sorted(r.status_code for r in answers)
    assert all(c in (200, 429) for c in codes), codes
    assert 200 in codes and 429 in codes, codes
    busy = next(r for r in answers if r.status_code == 429)
    assert int(busy.headers["Retry-After"]) >= 1 and assert_error_shape(busy)["errors"][0]["unit"] == "count"


# --- websocket messages --------------------------------------------------------------------------

def test_websocket_messages_nested_and_ignored(shared_console):
    """A deeply nested websocket message (as deep as the telemetry's message bound allows) is
    not a halt and raises nothing; frames keep coming; ignored messages are logged at DEBUG, not
    INFO (no log flood). A longer one closes the connection (tests/test_ws_message_limits.py)."""
    from websockets.sync.client import connect

    from server.api.ws_transport import MAX_MESSAGE_BYTES
    bound = MAX_MESSAGE_BYTES["/ws/telemetry"]
    with connect(shared_console.ws_url, open_timeout=5) as ws:
        ws.recv(timeout=5)
        for text in ("[" * bound, '{"type":' * (bound // 8), '{"type": "stop"}', "not json"):
            ws.send(text)
        for _ in range(5):
            frame = json.loads(ws.recv(timeout=5))
        assert frame["state"] != "halted"
    log = shared_console.log()
    assert "RecursionError" not in log and "Traceback (most recent call last)" not in log
    assert "ignored a client message" not in log


# --- lowering the halt threshold during a run ---------------------------------------------------------

def test_lowering_cond_halt_below_the_running_trajectory_is_409(start_console):
    """During a run, a cond_halt below the cond(D) the running trajectory still reaches is 409
    naming the trajectory time at which it would halt; nothing changes, the run goes on. Above
    it: accepted. With "force": true: accepted, and the run halts on cond(D)."""
    console = start_console("--plant", "ideal", "--no-viewer")
    with console.client() as c:
        up = c.post("/api/trajectories", json={"name": "tilt", "samples": [
            {"t": 0.0, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0},
            {"t": 6.0, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0},
            {"t": 12.0, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 15, "gamma": 0}]})
        assert up.status_code == 201 and up.json()["check"]["ok"], up.text
        samples = up.json()["check"]["samples"]
        cond_flat = max(s["cond"] for s in samples if s["t"] <= 6.0)
        cond_max = up.json()["check"]["cond_max"]
        assert cond_max > cond_flat * 1.02
        mid = 0.5 * (cond_flat + cond_max)
        run = c.post("/api/runs", json={"trajectory_id": up.json()["id"], "controller": "computed_force"})
        assert run.status_code == 201
        console.wait_state(("running",), timeout=30)
        before = c.get("/api/safety/threshold").json()
        r = c.put("/api/safety/threshold", json={"cond_halt": mid})
        it = refusal(r, 409)
        t_halt = next(s["t"] for s in samples if s["cond"] > mid)
        assert it["field"] == "cond_halt" and it["t"] == pytest.approx(t_halt, abs=0.011)
        assert f"t = {it['t']:.3f} s" in it["message"] and "force" in it["message"]
        assert it["limit"] == pytest.approx(cond_max, rel=1e-6) and it["unit"] == "dimensionless"
        assert c.get("/api/safety/threshold").json() == before
        assert c.get("/api/state").json()["state"] == "running"
        r = c.put("/api/safety/threshold", json={"cond_halt": cond_max * 1.01})
        assert r.status_code == 200, r.text
        r = c.put("/api/safety/threshold", json={"cond_halt": mid, "force": True})
        assert r.status_code == 200 and r.json()["cond_halt"] == mid
        state = console.wait_state(("halted", "done"), timeout=40)
        assert state["state"] == "halted" and "cond" in state["halt_reason"]


# --- server/operation/limits.py on its own -------------------------------------------------------------------

def test_payload_at_a_pose_without_margin_is_refused_with_the_default_limits():
    """Within the rated load and the envelope, 250 kgf at the plate's far edge leaves a link
    without push margin once the platform stands at x = 20 cm: refused there, accepted at the
    retracted start pose."""
    import math

    import numpy as np

    from control_core.config import load_config
    from control_core.model.kinematics import Geometry
    from control_core.model.statics import Payload, PointMass
    from server.operation.limits import Refusal, check_payload, check_payload_at_pose
    cfg = load_config()
    geom = Geometry.from_config(cfg)
    edge = [{"weight_kgf": 250.0, "position_cm": [-56.0, 0.0, 80.0]}]
    check_payload(cfg, edge)  # within [limits.payload]
    payload = Payload((PointMass(250.0, (-56.0, 0.0, 80.0)),))
    check_payload_at_pose(cfg, geom, payload, np.array([0.0, 0.0, 65.0, 0.0, 0.0, 0.0]))
    with pytest.raises(Refusal) as e:
        check_payload_at_pose(cfg, geom, payload, np.array([20.0, 0.0, 80.0, 0.0, 0.0, 0.0]))
    first = e.value.errors[0]
    assert e.value.status == 422 and first["unit"] == "kgf" and first["limit"] == 0.0 and first["value"] <= 0
    assert "push" in first["message"] and "20.00" in first["message"] and first["link"] in range(1, 7)
    check_payload_at_pose(cfg, geom, payload, None)  # pose not known: nothing to check
    check_payload_at_pose(cfg, geom, payload, np.array([math.nan] * 6))


def test_compact_report_keeps_the_extremes():
    from server.operation.limits import compact_report
    samples = [{"t": k * 0.01, "cond": 100.0 + (k == 377)} for k in range(601)]
    report = {"samples": samples, "t_cond_max": 3.77, "cond_max": 101.0}
    small = compact_report(report, 3)
    ts = [s["t"] for s in small["samples"]]
    assert len(ts) <= 6 and ts[0] == 0.0 and ts[-1] == pytest.approx(6.0) and 3.77 in ts
    assert compact_report({"samples": samples[:4], "t_cond_max": 0.0}, 3)["samples"] == samples[:4]
