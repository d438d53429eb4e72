"""The paper's experiments run from the console (POST /api/experiments) through the real server.

Sources: the console's requirements ("Run history: ... the figures of an experiment report where one exists");
paper, Experiment 1 (docs/SPEC.md section 11: unbalanced payload 150 kgf at P_1; on the ideal plant
the computed-force gain leaves every link on the ideal response (47), spread < 0.01 cm, the
constant gain shows the plant's coupling, a few mm; τ = 0.1629 s from k* = 1.8 by (49));
docs/API.md (report.json: spread_max_cm, max_abs_error per pose variable, static/dynamic force
difference; authentication; extend, never break); the console's requirements (persistence across restarts, work
in progress when the process dies marked interrupted).
"""
from __future__ import annotations

import csv
import http.client
import io
import time

import pytest
from support.wait import hold_for

from control_core.paper_experiments import LOG_COLUMNS

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = {"fig_link_responses.png", "fig_control_link6.png", "fig_pose_errors.png"}
LOGS = {"log_constant.csv", "log_computed_force.csv"}
CONSOLE_ARGS = ("--plant", "ideal", "--no-viewer")


def raw_get(port: int, path: str) -> tuple[int, bytes]:
    """GET with the path sent exactly as given (no dot-segment resolution, no re-encoding)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", path)
        resp = conn.getresponse()
        return resp.status, resp.read()
    finally:
        conn.close()


def wait_experiment(client, exp_id: str, timeout: float = 90.0) -> dict:
    """Poll GET /api/experiments/{id} until it is no longer computing."""
    deadline = time.monotonic() + timeout
    while True:
        exp = client.get(f"/api/experiments/{exp_id}").json()
        if exp["status"] != "computing":
            return exp
        assert time.monotonic() < deadline, f"experiment {exp_id} still computing after {timeout} s"
        time.sleep(0.2)


@pytest.mark.slow
def test_experiment1_on_the_ideal_plant_through_the_api(start_console, tmp_path):
    data = tmp_path / "data"
    console = start_console(*CONSOLE_ARGS, data_dir=data)
    with console.client() as c, console.client(auth=False) as anon:
        # Bad requests first: nothing is started by any of them.
        assert anon.post("/api/experiments", json={"number": 1, "plant": "ideal"}).status_code == 401
        wrong = {"Authorization": "Bearer not-the-token-000000"}
        assert anon.post("/api/experiments", json={"number": 1}, headers=wrong).status_code == 401
        for body, field in (({"number": 3}, "number"), ({"number": 0}, "number"), ({"number": "1"}, "number"),
                            ({"number": True}, "number"), ({"number": 1.0}, "number"),
                            ({"number": 1, "plant": "foo"}, "plant"), ({"number": 1, "seed": -1}, "seed"),
                            ({"number": 1, "seed": 1.5}, "seed"), ({"number": 1, "extra": 1}, "extra"),
                            ({"plant": "ideal"}, "number")):
            r = c.post("/api/experiments", json=body)
            assert r.status_code == 422, (body, r.status_code, r.text)
            assert any(err["loc"][-1] == field for err in r.json()["detail"]), (body, r.json())
        r = c.post("/api/experiments", content=b'{"number": 1, "seed": NaN}', headers={"Content-Type": "application/json"})
        assert r.status_code == 422
        assert c.get("/api/experiments").json() == []
        schema = anon.get("/openapi.json").json()
        for path in ("/api/experiments", "/api/experiments/{exp_id}", "/api/experiments/{exp_id}/files/{name}"):
            assert path in schema["paths"], path
        request_fields = schema["components"]["schemas"]["ExperimentRequest"]["properties"]
        assert set(request_fields) == {"number", "plant", "seed"}
        assert all(f.get("description") for f in request_fields.values())

        # Experiment 1 on the ideal plant: accepted at once, one at a time.
        r = c.post("/api/experiments", json={"number": 1, "plant": "ideal"})
        assert r.status_code == 202, r.text
        exp_id = r.json()["id"]
        second = c.post("/api/experiments", json={"number": 2})
        assert second.status_code == 409 and exp_id in second.json()["detail"]
        listed = c.get("/api/experiments").json()
        assert [(e["id"], e["status"]) for e in listed] == [(exp_id, "computing")]
        assert listed[0]["files"] == [] and listed[0]["finished"] is None
        # The live console is not touched: still idle, a run can start meanwhile.
        assert c.get("/api/state").json()["state"] == "idle"

        exp = wait_experiment(c, exp_id)
        assert exp["status"] == "done", exp
        assert exp["number"] == 1 and exp["plant"] == "ideal" and exp["error"] is None and exp["finished"]
        report = exp["report"]
        cf, const = report["controllers"]["computed_force"], report["controllers"]["constant"]
        print(f"Exp. 1 ideal via the API: spread computed-force {cf['spread_max_cm']:.2e} cm, "
              f"constant {const['spread_max_cm']:.4f} cm, tau {report['tau_s']:.5f} s")
        assert cf["status"] == const["status"] == "done"
        assert cf["spread_max_cm"] < 0.01        # paper: every link the same first-order system
        assert const["spread_max_cm"] > 0.05     # the plant's coupling, a few mm
        assert report["tau_s"] == pytest.approx(0.1629, abs=2e-4)   # paper: (49) with k* = 1.8
        assert set(cf["max_abs_error"]) == {"x", "y", "z", "alpha", "beta", "gamma"}
        # The key numbers of the list are the report's.
        summary = c.get("/api/experiments").json()[0]
        assert summary["tau_s"] == report["tau_s"]
        assert summary["controllers"]["constant"]["spread_max_cm"] == const["spread_max_cm"]
        assert summary["spread_ratio_computed_over_constant"] == report["spread_ratio_computed_over_constant"]

        files = {f["name"]: f for f in exp["files"]}
        assert set(files) == FIGURES | LOGS | {"report.json"}
        assert set(report["files"]) == FIGURES | LOGS
        for name in FIGURES:
            r = c.get(files[name]["url"])
            assert r.status_code == 200 and r.headers["content-type"] == "image/png"
            assert r.content[:8] == PNG_MAGIC and len(r.content) > 10_000, name
            assert files[name]["bytes"] == len(r.content)
        r = c.get(f"/api/experiments/{exp_id}/files/report.json")
        assert r.status_code == 200 and r.headers["content-type"] == "application/json"
        assert r.json() == {**report}
        for name in LOGS:
            r = c.get(f"/api/experiments/{exp_id}/files/{name}")
            assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
            rows = list(csv.reader(io.StringIO(r.text)))
            assert tuple(rows[0]) == LOG_COLUMNS and len(rows) > 500

        # Only the listed names: anything else, dot-dot in every spelling, is 404 (sent as is:
        # httpx would resolve the dot segments before sending).
        for name in ("console.sqlite3", "fig_nothing.png", "..", "...", "../console.sqlite3",
                     "../../console.sqlite3", "../../../../etc/passwd", "..%2Fconsole.sqlite3",
                     "..%2F..%2Fconsole.sqlite3", "%2E%2E%2F..%2Fconsole.sqlite3", "..%5C..%5Cconsole.sqlite3",
                     "report.json%00.png", "REPORT.JSON", "./report.json", "%2Fetc%2Fpasswd"):
            status, body = raw_get(console.port, f"/api/experiments/{exp_id}/files/{name}")
            assert status == 404 and not body.startswith(PNG_MAGIC) and b"SQLite" not in body, (name, status)
        for path in ("/api/experiments/no-such-id", "/api/experiments/no-such-id/files/report.json",
                     "/api/experiments/..%2F..%2F/files/console.sqlite3", "/api/experiments/../files/report.json"):
            assert raw_get(console.port, path)[0] == 404, path
        png = c.get(files["fig_link_responses.png"]["url"]).content

    # The same data directory after a restart: the experiment, its report and its files.
    console.stop()
    again = start_console(*CONSOLE_ARGS, data_dir=data)
    with again.client(auth=False) as anon:
        assert anon.get(f"/api/experiments/{exp_id}").json() == exp
        assert [e["id"] for e in anon.get("/api/experiments").json()] == [exp_id]
        assert anon.get(f"/api/experiments/{exp_id}/files/fig_link_responses.png").content == png


@pytest.mark.slow
def test_an_experiment_cut_off_by_a_dying_console_is_interrupted(start_console, tmp_path):
    """SIGKILL of the console while an experiment computes: its process ends with the console
    (nothing more is written) and the next start marks it interrupted; a new one can run."""
    data = tmp_path / "data"
    first = start_console(*CONSOLE_ARGS, data_dir=data)
    with first.client() as c:
        exp_id = c.post("/api/experiments", json={"number": 1, "plant": "ideal"}).json()["id"]
        assert c.get(f"/api/experiments/{exp_id}").json()["status"] == "computing"
    killed_at = time.monotonic()
    first.kill()

    second = start_console(*CONSOLE_ARGS, data_dir=data)
    with second.client() as c:
        exp = c.get(f"/api/experiments/{exp_id}").json()
        assert exp["status"] == "interrupted" and exp["error"] and exp["finished"] is not None
        assert exp["report"] is None and exp["files"] == []
        assert c.get(f"/api/experiments/{exp_id}/files/report.json").status_code == 404
        # Longer than the whole experiment takes (about 3 s): an orphaned process would have
        # written its report by now.
        hold_for(lambda: not (data / "experiments" / exp_id / "report.json").exists(),
                 max(0.0, killed_at + 8.0 - time.monotonic()), what="no report written by an orphaned process")
        # Nothing is left computing: a new experiment is accepted.
        assert c.post("/api/experiments", json={"number": 1, "plant": "ideal"}).status_code == 202


@pytest.mark.slow
def test_a_failing_experiment_is_failed_with_its_reason(start_console, tmp_path):
    """An experiment whose files cannot be written (the experiments directory is a file) ends
    failed, naming why; the console goes on and accepts the next one."""
    data = tmp_path / "data"
    data.mkdir()
    (data / "experiments").write_text("not a directory")
    console = start_console(*CONSOLE_ARGS, data_dir=data)
    with console.client() as c:
        exp_id = c.post("/api/experiments", json={"number": 1, "plant": "ideal"}).json()["id"]
        exp = wait_experiment(c, exp_id)
        assert exp["status"] == "failed" and exp["report"] is None and exp["files"] == []
        assert "experiments" in exp["error"] and "Error" in exp["error"], exp["error"]
        assert c.post("/api/experiments", json={"number": 1, "plant": "ideal"}).status_code == 202
