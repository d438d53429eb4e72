"""Mode sessions on the loop (simulator): each park, engage, move or stream start opens a session
whose every cycle is handed to record_sink with its id; the session lasts through the hold
that follows and ends (its last record ``session_end``) at the next mode command or run, a
halt, parked, or a reset; runs keep ``session=None``."""
from __future__ import annotations

import re

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.planning.trajectory import preset

CFG = load_config()
DT = 1.0 / CFG.control.rate_hz
PARK = np.array(CFG.motion.park_pose, float)
PARK[3:] = np.radians(PARK[3:])
SESSION_ID = re.compile(r"^(park|engage|move|stream)-\d{8}T\d{6}-[0-9a-f]{6}$")


def make_loop():
    records = []
    driver = SimulatorDriver(CFG, plant="ideal", initial_pose=PARK, seed=2)
    loop = ControlLoop(CFG, driver, record_sink=records.append)
    loop.step()
    return loop, records


def run_until(loop, states, max_s):
    for _ in range(int(max_s / DT)):
        loop.step()
        if loop.state in states:
            return
    pytest.fail(f"still {loop.state} after {max_s} s ({loop.halt_reason})")


def sessions(records):
    """{session id: its records}, in order."""
    out: dict[str, list] = {}
    for rec in records:
        if rec.session is not None:
            out.setdefault(rec.session, []).append(rec)
    return out


def test_an_engage_session_lasts_through_the_hold_and_ends_at_the_next_mode_command():
    loop, records = make_loop()
    assert records == []                                  # at rest, no session: nothing handed
    loop.engage()
    first = loop.motion_status()["session"]
    assert SESSION_ID.match(first) and first.startswith("engage-")
    run_until(loop, ("holding",), 30)
    for _ in range(20):
        loop.step()
    assert loop.motion_status()["session"] == first and loop.motion_status()["kind"] == "hold"
    loop.move(np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0]))
    second = loop.motion_status()["session"]
    assert second.startswith("move-") and second != first
    loop.step()
    by_id = sessions(records)
    old = by_id[first]
    assert {r.state for r in old} == {"moving", "holding"}
    assert [r.session_end for r in old].count(True) == 1 and old[-1].session_end
    assert old[-1].cycle == old[-2].cycle                 # its last record handed once more, marked
    assert by_id[second][0].state == "moving" and not by_id[second][0].session_end
    assert all(r.session is not None for r in records)


def test_a_park_session_ends_at_parked_and_nothing_is_handed_after():
    loop, records = make_loop()
    loop.engage()
    run_until(loop, ("holding",), 30)
    loop.park()
    sid = loop.motion_status()["session"]
    assert sid.startswith("park-")
    run_until(loop, ("parked",), 60)
    mine = sessions(records)[sid]
    assert mine[-1].state == "parked" and mine[-1].session_end
    assert [r.session_end for r in mine].count(True) == 1
    n = len(records)
    for _ in range(5):
        loop.step()
    assert len(records) == n and loop.motion_status() is None


def test_a_halt_is_the_sessions_last_record_and_a_reset_opens_none():
    loop, records = make_loop()
    loop.engage()
    sid = loop.motion_status()["session"]
    for _ in range(10):
        loop.step()
    loop.halt("operator halt")
    loop.step()
    last = records[-1]
    assert last.session == sid and last.session_end and last.state == "halted"
    assert last.halt_reason == "operator halt"
    n = len(records)
    loop.reset()
    for _ in range(5):
        loop.step()
    assert len(records) == n


def test_a_stream_session_follows_the_hold_and_a_run_ends_it_while_runs_carry_no_session():
    loop, records = make_loop()
    loop.engage()
    run_until(loop, ("holding",), 30)
    engage_id = loop.motion_status()["session"]
    loop.stream_start()
    stream_id = loop.motion_status()["session"]
    assert stream_id.startswith("stream-") and stream_id != engage_id
    for _ in range(5):
        loop.step()
    loop.stream_stop()
    for _ in range(5):
        loop.step()
    assert loop.motion_status()["session"] == stream_id and loop.state == "holding"
    loop.start_run(RunSpec("r1", preset("experiment1"), "constant", gain=1.8))
    loop.step()
    stream_records = sessions(records)[stream_id]
    assert {r.state for r in stream_records} == {"streaming", "holding"}
    assert stream_records[-1].session_end and [r.session_end for r in stream_records].count(True) == 1
    run_records = [r for r in records if r.run_id == "r1" and r.session is None]
    assert run_records and run_records[-1].state == "initial_test" and not run_records[-1].session_end
    assert loop.motion_status() is None


def test_the_session_id_names_its_kind_and_utc_time():
    from control_core.runtime.slot import new_session_id

    ids = {new_session_id(kind) for kind in ("park", "engage", "move", "stream") for _ in range(3)}
    assert len(ids) == 12 and all(SESSION_ID.match(i) for i in ids)
