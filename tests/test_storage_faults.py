"""Storage faults: a data directory that is read-only or full at start, a run whose log cannot be
created, a log that stops being writable mid-run, a database that refuses writes.

At start (a real `serve` process): the console refuses to start with exit status 2 and a
one-line reason, no traceback. The tests run as root, which ignores file permissions: the
directory is made read-only by a read-only bind mount, and full by a tiny tmpfs, each in a mount
namespace of its own (`unshare -m`); without root they fall back to chmod, or are skipped.

During operation (the app in this process, the loop in a thread): the writer's file object is
patched to raise OSError(ENOSPC); the run is refused (507) before anything moves, or halted
cleanly mid-run with its record closed and the error logged once; no endpoint answers 500.
"""
from __future__ import annotations

import errno
import logging
import os
import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support.wait import hold_for
from fastapi.testclient import TestClient

import server.persistence.files as store_module
from control_core.runtime.loop import LOG_COLUMNS
from server.app import create_app
from server.settings import Settings
from server.persistence import StorageError, Store

REPO = Path(__file__).resolve().parent.parent
TOKEN = "storage-faults-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


# ------------------------------------------------------------------ at start (a real process)

def _can_unshare() -> bool:
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode == 0


def _serve(data: Path, wrap: str | None = None) -> subprocess.CompletedProcess:
    """`serve` on `data`; `wrap`: shell commands run first in a private mount namespace."""
    serve = [sys.executable, "-m", "server.cli", "serve", "--port", "0", "--no-viewer", "--data", str(data)]
    env = dict(os.environ, STEWART_TOKEN=TOKEN, PYTHONUNBUFFERED="1")
    if wrap is None:
        cmd = serve
    else:
        cmd = ["unshare", "-m", "sh", "-c", f"{wrap} && exec \"$@\"", "sh", *serve]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=60)


def _assert_refused(proc: subprocess.CompletedProcess, *words: str) -> str:
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out
    assert "Traceback" not in out, out
    errors = [line for line in out.splitlines() if " ERROR " in line]
    assert len(errors) == 1, out
    for w in words:
        assert w in errors[0], errors[0]
    return errors[0]


def _read_only(path: Path) -> str | None:
    """Shell commands making `path` read-only in a mount namespace (root), or None after chmod."""
    if _can_unshare():
        return f"mount --bind '{path}' '{path}' && mount -o remount,bind,ro '{path}'"
    if os.geteuid() == 0:
        pytest.skip("root without mount namespaces: no way to make a directory read-only for root")
    for p in [path, *path.rglob("*")]:
        p.chmod(0o555 if p.is_dir() else 0o444)
    return None


@pytest.mark.slow
@pytest.mark.parametrize("existing", [False, True], ids=["empty", "with-a-database"])
def test_a_read_only_data_directory_refuses_to_start_with_status_2_and_one_line(tmp_path, existing):
    data = tmp_path / "data"
    data.mkdir()
    if existing:
        Store(data).close()  # a console ran here before: the database opens, but takes no writes
    proc = _serve(data, _read_only(data))
    line = _assert_refused(proc, "storage: cannot use the data directory", str(data))
    assert "Read-only file system" in line or "Permission denied" in line, line


@pytest.mark.slow
@pytest.mark.skipif(not _can_unshare(), reason="needs root and mount namespaces for a tiny tmpfs")
def test_a_full_data_directory_refuses_to_start_with_status_2_and_one_line(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    fill = f"mount -t tmpfs -o size=256k tmpfs '{data}' && (cat /dev/zero > '{data}/filler' 2>/dev/null; true)"
    proc = _serve(data, fill)
    _assert_refused(proc, "storage: cannot use the data directory", "No space left on device")


def test_store_maps_its_own_failures_to_507_or_503(tmp_path):
    err = store_module.storage_error("write x", OSError(errno.ENOSPC, "No space left on device"))
    assert err.status == 507 and "No space left on device" in str(err) and "free space" in str(err)
    assert store_module.storage_error("write x", sqlite3.OperationalError("database or disk is full")).status == 507
    assert store_module.storage_error("write x", sqlite3.OperationalError("attempt to write a readonly database")).status == 507
    assert store_module.storage_error("read x", sqlite3.DatabaseError("file is not a database")).status == 503
    (tmp_path / "a-file").write_text("x")
    with pytest.raises(StorageError) as info:
        Store(tmp_path / "a-file" / "data")   # a data directory below a regular file
    assert info.value.status in (503, 507) and "a-file" in str(info.value)


# ------------------------------------------------------------------ during operation (in process)

class FullDisk:
    """Patches the one place logs are opened: once `full` is set, every write to a log (and every
    new log) raises OSError(ENOSPC), as a full disk does at the next flush or write."""

    def __init__(self, monkeypatch):
        self.full = False
        real = store_module.open_log
        outer = self

        class Guard:
            def __init__(self, fh):
                self._fh = fh

            def write(self, text):
                outer.check()
                return self._fh.write(text)

            def flush(self):
                outer.check()
                return self._fh.flush()

            def __getattr__(self, name):
                return getattr(self._fh, name)

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self._fh.close()

        def open_log(path, mode="a"):
            outer.check()
            return Guard(real(path, mode))

        monkeypatch.setattr(store_module, "open_log", open_log)

    def check(self):
        if self.full:
            raise OSError(errno.ENOSPC, "No space left on device")


@pytest.fixture
def app_runtime(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", plant="ideal", viewer=False, loop_process=False,
                        rt_priority=0, sim_speed=5.0, token=TOKEN)
    app = create_app(settings)
    with TestClient(app, raise_server_exceptions=False, base_url="http://127.0.0.1") as client:
        client.headers.update(AUTH)
        yield client, app.state.runtime


def _wait(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while not (value := pred()):
        assert time.monotonic() < deadline, what
        time.sleep(0.01)
    return value


def _upload(client) -> str:
    r = client.post("/api/trajectories", json={"preset": "experiment1"})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_a_run_whose_log_cannot_be_created_is_refused_before_anything_moves(app_runtime, monkeypatch):
    client, runtime = app_runtime
    traj = _upload(client)
    disk = FullDisk(monkeypatch)
    disk.full = True
    r = client.post("/api/runs", json={"trajectory_id": traj, "controller": "constant"})
    assert r.status_code == 507, r.text
    assert "No space left on device" in r.json()["detail"]["message"]
    assert client.get("/api/runs").json() == []
    assert list((runtime.store.logs_dir).glob("*.csv")) == []
    hold_for(lambda: client.get("/api/state").json()["state"] == "idle", 0.1, what="idle after the refusal")
    assert all(u == 0.0 for u in runtime.loop.snapshot()["u"])
    disk.full = False
    assert client.post("/api/runs", json={"trajectory_id": traj, "controller": "constant"}).status_code == 201


def test_a_run_is_refused_when_the_disk_lacks_the_space_its_log_needs(app_runtime, monkeypatch):
    client, runtime = app_runtime
    traj = _upload(client)
    monkeypatch.setattr(Store, "free_bytes", lambda self: 3_000_000)
    r = client.post("/api/runs", json={"trajectory_id": traj, "controller": "constant"})
    assert r.status_code == 507, r.text
    assert "3.0 MB free" in r.json()["detail"]["message"]
    assert client.get("/api/runs").json() == [] and client.get("/api/state").json()["state"] == "idle"


def test_a_log_that_cannot_be_written_mid_run_halts_it_cleanly_logged_once(app_runtime, monkeypatch, caplog):
    client, runtime = app_runtime
    traj = _upload(client)
    disk = FullDisk(monkeypatch)
    run_id = client.post("/api/runs", json={"trajectory_id": traj, "controller": "constant"}).json()["id"]
    _wait(lambda: client.get("/api/state").json()["state"] == "running", 30, "never running")
    time.sleep(0.2)
    with caplog.at_level(logging.WARNING):
        disk.full = True
        t_full = time.monotonic()
        state = _wait(lambda: (s := client.get("/api/state").json())["state"] == "halted" and s, 5, "not halted")
        halted_after = time.monotonic() - t_full
        assert "the run log cannot be written (No space left on device)" in state["halt_reason"]
        run = _wait(lambda: (r := client.get(f"/api/runs/{run_id}").json())["status"] == "halted" and r, 5,
                    "run record not closed")
        assert run["halt_reason"] == state["halt_reason"] and run["ended"] is not None
        assert run["metrics"]["status"] == "halted"
        assert "No space left on device" in run["metrics"]["log_error"]
        # The loop keeps cycling while halted: nothing more is logged.
        hold_for(lambda: sum(r.levelno >= logging.ERROR for r in caplog.records) <= 1, 0.5,
                 what="one error logged for the failed log")
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "No space left on device" in errors[0].getMessage(), \
        [r.getMessage() for r in errors]
    assert not any(r.exc_info for r in caplog.records)
    assert all(u == 0.0 for u in runtime.loop.snapshot()["u"])
    # Every endpoint still answers, never 500: the log up to the last flushed row, 409 for a run
    # while halted, 507 for a new run after the reset while the disk is still full.
    log_csv = client.get(f"/api/runs/{run_id}/log.csv")
    assert log_csv.status_code == 200 and log_csv.text.startswith(",".join(LOG_COLUMNS))
    assert client.get("/api/runs").status_code == 200 and client.get("/api/timing").status_code == 200
    assert client.post("/api/runs", json={"trajectory_id": traj, "controller": "constant"}).status_code == 409
    assert client.post("/api/halt/reset").status_code == 200
    r = client.post("/api/runs", json={"trajectory_id": traj, "controller": "constant"})
    assert r.status_code == 507 and "No space left on device" in r.json()["detail"]["message"]
    print(f"\nlog write failure → halted after {halted_after * 1e3:.0f} ms (API poll)")


def test_a_database_that_refuses_writes_answers_507_not_500(app_runtime, monkeypatch):
    client, runtime = app_runtime
    store = runtime.store
    real = store._db

    class FullDatabase:
        def execute(self, sql, args=()):
            if sql.lstrip().upper().startswith(("INSERT", "UPDATE", "DELETE")):
                raise sqlite3.OperationalError("database or disk is full")
            return real.execute(sql, args)

    monkeypatch.setattr(store, "_db", FullDatabase())
    r = client.post("/api/trajectories", json={"preset": "experiment1"})
    assert r.status_code == 507 and "disk is full" in r.json()["detail"]["message"], r.text
    assert client.get("/api/trajectories").status_code == 200
    monkeypatch.setattr(store, "_db", real)
    traj = _upload(client)
    monkeypatch.setattr(store, "_db", FullDatabase())
    r = client.post("/api/runs", json={"trajectory_id": traj, "controller": "constant"})
    assert r.status_code == 507, r.text
    assert client.get("/api/state").json()["state"] == "idle"
