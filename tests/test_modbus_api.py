"""`serve --hardware modbus-tcp://127.0.0.1:PORT?unit=1` end to end: a real console process drives
the Modbus emulator (`stewart-console emulator --protocol modbus`, a process of its own) through
the API; a run completes; a console killed mid-run leaves the valves to the unit's watchdog."""
from __future__ import annotations

import json
import os
import re
import signal
from pathlib import Path

import pytest
from support import REPO  # noqa: F401
from support.console import TEST_STALL_S
from support.emulators import EmulatorProcess, realtime_threads
from support.wait import hold_for, wait_until
from support.runs import read_log, spread_cm, start_experiment1, unbalanced_document

from control_core.config import DEFAULT_CONFIG_PATH, load_config
from control_core.model.kinematics import Geometry
from control_core.model.statics import unbalanced_payload


def _config(tmp_path: Path, timeout_ms: float) -> Path:
    """The platform's configuration with another request timeout, and the stall limit of the
    tests that are not about stalls (support.console.TEST_STALL_S)."""
    text = DEFAULT_CONFIG_PATH.read_text()
    text, n = re.subn(r"(?m)^timeout_ms = [0-9.]+", f"timeout_ms = {timeout_ms}", text)
    assert n == 1
    text, n = re.subn(r"(?m)^stall_s = [0-9.]+", f"stall_s = {TEST_STALL_S}", text)
    assert n == 1
    path = tmp_path / "platform.toml"
    path.write_text(text)
    return path


def _emulator(tmp_path: Path, *args: str) -> EmulatorProcess:
    payload = tmp_path / "payload.json"
    payload.write_text(json.dumps(unbalanced_payload(Geometry.from_config(load_config())).to_document()))
    return EmulatorProcess(tmp_path, "--payload", str(payload), *args, protocol="modbus", log_name="modbus-emulator.log")


@pytest.mark.slow
def test_serve_on_a_modbus_unit_runs_experiment1_through_the_api(start_console, tmp_path):
    # A timeout of 0.5 s and a watchdog of 1 s: this test is about the path, and a loaded shared
    # machine can pause a process for longer than the 10 ms and 50 ms a real installation uses.
    emulator = _emulator(tmp_path, "--lockstep", "--watchdog-ms", "1000")
    log_path = emulator.log_path
    try:
        console = start_console("--hardware", emulator.url, "--no-viewer", "--config", str(_config(tmp_path, 500.0)))
        with console.client() as c:
            state = c.get("/api/state").json()
            assert state["mode"] == "hardware" and state["state"] == "idle", state
            assert c.get("/api/config").json()["console"]["plant"] is None
            assert c.put("/api/payload", json=unbalanced_document()).status_code == 200
            run_id = start_experiment1(c, controller="computed_force")
            run = console.wait_run(run_id, ("done", "halted"), timeout=60)
            assert run["status"] == "done", (run["metrics"]["halt_reason"], log_path.read_text()[-2000:])
            rows = read_log(c, run_id)
            assert rows[-1]["state"] == "done" and sum(r["state"] == "running" for r in rows) == 601
            # Ideal plant behind 16-bit registers: the links stay together within a few counts.
            assert spread_cm(rows) < 0.01 and run["metrics"]["spread_max_cm"] < 0.01
            assert abs(float(rows[-1]["xi1_cm"]) + 74.68 - 101.86) < 0.05   # z = 95 cm: l = 101.86 cm (paper)
    finally:
        stats = emulator.stop()
    assert stats["fault"] is None and stats["writes"] > 900 and stats["writes_refused"] == 0


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


@pytest.mark.slow
def test_a_console_killed_mid_run_leaves_the_valves_to_the_units_watchdog(start_console, tmp_path):
    """SIGKILL of the console mid-run, its loop process first (so nothing can write safe()):
    the unit zeroes and disables the valves 50 ms after the last heartbeat change."""
    emulator = _emulator(tmp_path)
    log_path = emulator.log_path
    realtime_threads(emulator.proc.pid)
    try:
        console = start_console("--hardware", emulator.url, "--no-viewer", "--config", str(_config(tmp_path, 500.0)))
        with console.client() as c:
            start_experiment1(c, controller="constant")
            console.wait_state(("running",), timeout=30)
            hold_for(lambda: c.get("/api/state").json()["state"] == "running", 0.3, what="the run going on")
        for child in _children(console.proc.pid):
            os.kill(child, signal.SIGKILL)
        console.kill()
        wait_until(lambda: "watchdog: heartbeat unchanged for" in emulator.log(), timeout=10,
                   what="the unit's watchdog trip in its log")
    finally:
        stats = emulator.stop()
    assert stats["watchdog_trips"] == 1, stats
    assert 0.05 <= stats["last_trip_after_s"] < 0.1, stats
    assert "watchdog: heartbeat unchanged for" in log_path.read_text()
