"""Every endpoint's bad inputs against a real server: 4xx with a message, nothing stored (the
list endpoints unchanged), nothing moving (state still idle, valves zero).

Source: issue 4 ("Every endpoint's bad inputs: malformed JSON, wrong types, NaN, t not
increasing, out-of-workspace poses, oversized bodies (a documented limit) → 4xx with a message,
nothing stored, nothing moving") and API.md (422 detail names the sample index and the field).
"""
from __future__ import annotations

import json

import httpx
import pytest

GOOD_SAMPLES = [{"t": 0.0, "x": 0, "y": 0, "z": 70, "alpha": 0, "beta": 0, "gamma": 0},
                {"t": 1.0, "x": 0, "y": 0, "z": 72, "alpha": 0, "beta": 0, "gamma": 0},
                {"t": 2.0, "x": 0, "y": 0, "z": 74, "alpha": 0, "beta": 0, "gamma": 0}]
CSV_HEADER = "t,x,y,z,alpha,beta,gamma\n"
FIVE_MB = 5 * 1024 * 1024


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


def message_of(response: httpx.Response) -> str:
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
    ("out of the workspace", json.dumps({"samples": samples_with(1, z=200)}), 1, "pose", "workspace"),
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
    ("out of the workspace", CSV_HEADER + "0,0,0,70,0,0,0\n\n1,0,0,71,0,0,0\n2,0,0,30,0,0,0\n", 5, "pose", "workspace"),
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
    """API.md: the off-line check runs nothing and stores nothing; an unreachable pose is in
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
    """API.md: 422 when the trajectory fails its safety check; the detail lists the violations."""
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
