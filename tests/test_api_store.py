"""Persistence (server/persistence/) and settings (server/settings.py), without a server.

Sources: docs/API.md (log.csv columns, run statuses), the console's requirements (a run active when the process dies is
"interrupted", its log kept up to the last flushed cycle; the writer flushes at least every 0.5 s).
"""
from __future__ import annotations

import csv
import io
import logging
import time
from dataclasses import dataclass

import pytest
from pydantic import ValidationError

from control_core.runtime.loop import LOG_COLUMNS
from control_core.runtime.metrics import RunEnd
from server.settings import Settings, resolve_token
from server.persistence import RecordQueue, RunLogWriter, Store, read_complete_rows


@dataclass
class Record:
    """The part of control_core.runtime.loop.CycleRecord the writer uses."""

    run_id: str | None
    row: tuple


@dataclass
class EndRecord(Record):
    """A run's terminal record with its end."""

    run_end: RunEnd | None = None


def row(t: float, state: str) -> tuple:
    return (t, 0, state) + tuple(float(i) for i in range(len(LOG_COLUMNS) - 3))


REPORT = {"ok": True, "cond_halt": 1000.0, "cond_max": 200.0, "t_cond_max": 1.0, "samples": [], "violations": []}


def test_trajectories_and_runs_round_trip(tmp_path):
    """property: what is stored is read back, lists newest first."""
    store = Store(tmp_path)
    doc = {"name": "a", "samples": [{"t": 0.0, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0}]}
    store.add_trajectory("t1", "a", doc, 1.0, 1, REPORT)
    store.add_trajectory("t2", "b", doc, 2.0, 1, {**REPORT, "ok": False})
    assert [t["id"] for t in store.list_trajectories()] == ["t2", "t1"]
    assert store.get_trajectory("t1")["document"] == doc
    assert store.get_trajectory("t2")["check"]["ok"] is False
    store.add_run("r1", "t1", {"controller": "constant", "gain": 1.8, "tau": None})
    store.add_run("r2", "t1", {"controller": "computed_force", "gain": None, "tau": 0.16})
    assert [r["id"] for r in store.list_runs()] == ["r2", "r1"]
    store.finish_run("r1", "done", {"spread_max_cm": 0.3, "cond_max": float("inf")}, None)
    run = store.get_run("r1")
    assert run["status"] == "done" and run["metrics"] == {"spread_max_cm": 0.3, "cond_max": None}
    assert store.get_trajectory("nope") is None and store.get_run("nope") is None
    store.close()


def test_recover_marks_active_runs_interrupted_and_cuts_partial_row(tmp_path):
    """A run in progress when the process died is interrupted, its log kept up to the
    last complete row."""
    store = Store(tmp_path)
    store.add_run("r1", "t1", {})
    store.set_run_status("r1", "running")
    store.add_run("r2", "t1", {})
    store.finish_run("r2", "done", {"spread_max_cm": 0.1}, None)
    header = ",".join(LOG_COLUMNS)
    store.log_path("r1").write_text(header + "\n-1.0,0,homing,1,2\n0.0,1,running,3,4\n0.01,2,runn")
    store.close()

    store = Store(tmp_path)
    assert store.recover() == ["r1"]
    r1, r2 = store.get_run("r1"), store.get_run("r2")
    assert r1["status"] == "interrupted" and r1["halt_reason"]
    assert r2["status"] == "done"
    assert store.log_path("r1").read_text() == header + "\n-1.0,0,homing,1,2\n0.0,1,running,3,4\n"
    assert store.recover() == []
    store.close()


def test_read_complete_rows_never_returns_a_half_row(tmp_path):
    path = tmp_path / "x.csv"
    assert read_complete_rows(path, "a,b") == b"a,b\n"
    path.write_bytes(b"a,b\n1,2\n3,")
    assert read_complete_rows(path, "a,b") == b"a,b\n1,2\n"


def test_writer_logs_rows_follows_status_and_stores_metrics(tmp_path):
    """docs/API.md log.csv: header LOG_COLUMNS, one row per cycle; the terminal (done/halted) row is the
    last; run status follows the logged state; metrics stored when the run ends."""
    store = Store(tmp_path)
    store.add_run("r1", "t1", {})
    metrics = {"r1": {"spread_max_cm": 0.004}}
    records = RecordQueue()
    writer = RunLogWriter(store, LOG_COLUMNS, metrics_for=metrics.get, halt_reason=lambda: "operator halt (REST)",
                          records=records)
    writer.start()
    try:
        records(Record(None, row(0.0, "idle")))  # no run: not logged
        for k, state in enumerate(["initial_test", "homing", "running", "running"]):
            records(Record("r1", row(k * 0.01, state)))
        assert writer.drain()
        assert store.get_run("r1")["status"] == "running"
        records(Record("r1", row(0.05, "halted")))
        records(Record("r1", row(0.06, "halted")))  # after the terminal row: ignored
        assert writer.drain()
    finally:
        writer.stop()
    run = store.get_run("r1")
    assert run["status"] == "halted" and run["halt_reason"] == "operator halt (REST)"
    assert run["metrics"] == {"spread_max_cm": 0.004} and run["ended"] is not None
    rows = list(csv.reader(io.StringIO(store.log_path("r1").read_text())))
    assert tuple(rows[0]) == LOG_COLUMNS
    assert [r[2] for r in rows[1:]] == ["initial_test", "homing", "running", "running", "halted"]
    assert float(rows[-1][0]) == 0.05
    store.close()


def test_writer_flushes_within_half_a_second_without_drain(tmp_path):
    """The writer flushes at least every 0.5 s, so a dying process loses at most that."""
    store = Store(tmp_path)
    store.add_run("r1", "t1", {})
    records = RecordQueue()
    writer = RunLogWriter(store, LOG_COLUMNS, metrics_for=lambda _: None, halt_reason=lambda: None,
                          records=records)
    writer.start()
    try:
        records(Record("r1", row(0.0, "running")))
        deadline = time.monotonic() + 0.5
        lines = 0
        while time.monotonic() < deadline and lines < 2:
            time.sleep(0.02)
            path = store.log_path("r1")
            lines = path.read_text().count("\n") if path.exists() else 0
        assert lines == 2  # header + the row, on disk within 0.5 s
    finally:
        writer.stop()
        store.close()


def test_writer_stores_the_run_end_its_terminal_record_carries(tmp_path):
    """A run's end is one event: the terminal record carries status, halt reason and metrics, and
    the writer stores them with the status at once (nothing asked of the loop afterwards)."""
    store = Store(tmp_path)
    store.add_run("r1", "t1", {})
    asked: list[str] = []
    records = RecordQueue()
    writer = RunLogWriter(store, LOG_COLUMNS, metrics_for=lambda run_id: asked.append(run_id),
                          halt_reason=lambda: "the loop's reason now", records=records, flush_s=0.05)
    writer.start()
    try:
        records(Record("r1", row(0.0, "running")))
        end = RunEnd("r1", "halted", {"spread_max_cm": 0.002}, "LVDT 3 stuck")
        records(EndRecord("r1", row(0.01, "halted"), end))
        assert writer.drain()
        run = store.get_run("r1")
        assert run["status"] == "halted" and run["metrics"] == {"spread_max_cm": 0.002}
        assert run["halt_reason"] == "LVDT 3 stuck" and asked == []
    finally:
        writer.stop()
        store.close()


@pytest.mark.parametrize("bad", [
    {"telemetry_hz": 19.9}, {"telemetry_hz": 100.1}, {"hardware": "tcp://127.0.0.1:9000"},
    {"hardware": "udp://127.0.0.1"}, {"hardware": "udp://127.0.0.1:9000", "sim_speed": 5.0},
    {"sim_speed": 0.5}, {"port": 70000}, {"token": "short"}, {"max_body_bytes": 0}, {"unknown": 1},
])
def test_settings_refuse_unsafe_values(bad):
    """STYLE.md 8: one Settings object whose validators reject unsafe values, naming the field."""
    with pytest.raises(ValidationError) as info:
        Settings(**bad)
    err = info.value.errors()[0]
    named = err["loc"][0] if err["loc"] else next(k for k in bad if k in err["msg"])
    assert named in bad


def test_settings_defaults_bind_loopback():
    """docs/API.md: the console binds 127.0.0.1 unless told otherwise; telemetry 30 Hz by default."""
    s = Settings()
    assert s.host == "127.0.0.1" and s.port == 8000 and s.viser_port == 8080 and s.telemetry_hz == 30.0
    assert Settings(hardware="udp://10.0.0.2:9100").hardware_address == ("10.0.0.2", 9100)


def test_token_from_env_then_settings_then_generated(monkeypatch, caplog):
    """docs/API.md Authentication: STEWART_TOKEN, else the config/settings, else generated (and shown
    once by `serve`, never logged)."""
    monkeypatch.setenv("STEWART_TOKEN", "from-the-environment")
    assert resolve_token(Settings(token="t" * 16)) == "from-the-environment"
    monkeypatch.delenv("STEWART_TOKEN")
    assert resolve_token(Settings(token="t" * 16)) == "t" * 16
    with caplog.at_level(logging.WARNING, logger="server.settings"):
        generated = resolve_token(Settings())
    assert len(generated) >= 24 and generated not in caplog.text
    assert resolve_token(Settings()) != generated
