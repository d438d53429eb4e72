"""The real-time loop: state machine and on-line safety, on the simulator driver.

Each fault must halt within one cycle with the right reason and write zero valves.
"""
from __future__ import annotations

import math
import threading
from dataclasses import replace

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware.interface import Driver, SensorFrame
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import LOG_COLUMNS, ControlLoop, RunSpec, StateError, default_tau
from control_core.model.statics import Payload, PointMass, unbalanced_payload
from control_core.planning.trajectory import preset
from server.api.telemetry_frame import telemetry_frame

CFG = load_config()
GEOM = Geometry.from_config(CFG)
MAX_LOST = round(CFG.safety.lost_frames_s * CFG.control.rate_hz)   # frames lost in a row that halt


class FaultyDriver(Driver):
    """Wraps a driver; `inject(frame) -> frame` can corrupt frames; records every valve write."""

    def __init__(self, inner: Driver):
        self.inner = inner
        self.inject = None
        self.written: list[np.ndarray] = []
        self.safe_calls = 0
        self.mode = inner.mode

    def read(self) -> SensorFrame:
        frame = self.inner.read()
        return self.inject(frame) if self.inject else frame

    def write(self, u):
        self.written.append(np.array(u, dtype=float))
        self.inner.write(u)

    def safe(self):
        self.safe_calls += 1
        self.written.append(np.zeros(6))
        self.inner.safe()

    def recover(self):
        self.inner.recover()

    def truth(self):
        return self.inner.truth()


def make_loop(plant="ideal", payload=None, q0=(0.0, 0.0, 65.0, 0.0, 0.0, 0.0), cfg=CFG):
    payload = unbalanced_payload(GEOM) if payload is None else payload
    inner = SimulatorDriver(cfg, plant=plant, payload=payload, initial_pose=np.array(q0), seed=3)
    drv = FaultyDriver(inner)
    records = []
    loop = ControlLoop(cfg, drv, payload, record_sink=records.append)
    return loop, drv, records


def run_until(loop, pred, max_cycles=3000):
    for _ in range(max_cycles):
        rec = loop.step()
        if pred(rec):
            return rec
    raise AssertionError(f"condition not reached in {max_cycles} cycles (state {loop.state})")


def start_running(loop, controller="computed_force", traj=None):
    loop.step()
    loop.start_run(RunSpec("r", traj or preset("experiment1"), controller))
    return run_until(loop, lambda r: r.state == "running" and r.t > 0.5)


def assert_halted_now(loop, drv, rec, reason_part):
    assert rec.state == "halted", rec.state
    assert reason_part in (loop.halt_reason or ""), loop.halt_reason
    assert np.all(rec.u == 0.0)
    assert np.all(drv.written[-1] == 0.0)
    # and stays zero while latched
    for _ in range(3):
        r = loop.step()
        assert r.state == "halted" and np.all(r.u == 0.0) and np.all(drv.written[-1] == 0.0)


def test_states_follow_initial_test_homing_running_done():
    """Module docstring of control_core.runtime.loop: idle → initial_test → homing → running → done;
    valves non-zero only in homing and running; t negative before running, 0 at its start."""
    cfg = CFG.model_copy(update={"control": CFG.control.model_copy(update={"initial_test_s": 0.2})})
    loop, drv, records = make_loop(cfg=cfg)
    loop.step()
    assert loop.state == "idle"
    loop.start_run(RunSpec("r1", preset("experiment1"), "constant", gain=1.8))
    run_until(loop, lambda r: r.state == "done", max_cycles=2000)
    states = [r.state for r in records]
    order = [s for i, s in enumerate(states) if i == 0 or states[i - 1] != s]
    assert order == ["initial_test", "homing", "running", "done"]
    for r in records:
        if r.state not in ("homing", "running"):
            assert np.all(r.u == 0.0), r.state
        if r.state in ("initial_test", "homing"):
            assert r.t < 0
    first_running = next(r for r in records if r.state == "running")
    assert first_running.t == 0.0
    assert len(records[0].row) == len(LOG_COLUMNS)
    m = loop.run_metrics("r1")
    assert m["status"] == "done" and m["cycles_running"] == 601


def test_operator_halt_zeroes_valves_in_the_next_cycle():
    """docs/API.md: a halted run's last row is the halt cycle itself, valves zero."""
    loop, drv, records = make_loop()
    rec = start_running(loop)
    assert np.any(rec.u != 0)
    loop.halt("operator halt (test)")
    assert np.all(drv.written[-1] == 0.0), "halt() must zero the valves at once"
    rec = loop.step()
    assert records[-1] is rec
    assert_halted_now(loop, drv, rec, "operator halt (test)")
    assert loop.run_metrics("r")["status"] == "halted"
    with pytest.raises(StateError):
        loop.start_run(RunSpec("r2", preset("experiment1"), "constant"))
    loop.reset()
    assert loop.state == "idle"
    with pytest.raises(StateError):
        loop.reset()


@pytest.mark.timing
def test_halt_from_another_thread_while_realtime():
    """halt() is thread-safe: a halt from another thread latches within one period."""
    # A thread at normal priority on a busy machine can be late by far more than the stall limit
    # (which would halt first): the limit is raised to its maximum here; test_stall.py tests it.
    cfg = CFG.model_copy(update={"safety": CFG.safety.model_copy(update={"stall_s": 0.5})})
    loop, drv, records = make_loop(cfg=cfg)
    loop.step()
    loop.start_run(RunSpec("r", preset("experiment1"), "computed_force"))
    stop = threading.Event()
    th = threading.Thread(target=loop.run_realtime, args=(stop,), kwargs={"max_cycles": 400})
    th.start()
    try:
        for _ in range(400):
            if loop.state == "homing":
                break
            threading.Event().wait(0.01)
        loop.halt("operator halt (thread)")
        for _ in range(100):
            if loop.state == "halted":
                break
            threading.Event().wait(0.005)
    finally:
        stop.set()
        th.join(5)
    assert loop.state == "halted" and loop.halt_reason == "operator halt (thread)"
    halted = [r for r in records if r.state == "halted"]
    assert halted and np.all(halted[0].u == 0)


def test_cond_above_threshold_halts():
    """On-line safety: cond(D) above the halt threshold → halt (paper section II.2)."""
    loop, drv, _ = make_loop()
    rec = start_running(loop)
    loop.set_thresholds(cond_halt=rec.cond * 0.9)
    rec = loop.step()
    assert_halted_now(loop, drv, rec, "cond(D)")


def test_cond_rising_fast_warns():
    """On-line safety: cond(D) rising faster than the warning rate → a warning, no halt."""
    loop, drv, _ = make_loop()
    start_running(loop)
    loop.set_thresholds(cond_rate_warn=1e-6)
    rec = run_until(loop, lambda r: bool(r.warnings), max_cycles=50)
    assert "cond(D) rising" in rec.warnings[0]
    assert loop.state == "running"
    assert any("cond(D) rising" in w for w in telemetry_frame(loop.status())["warnings"])


def test_bad_thresholds_refused():
    loop, _, _ = make_loop()
    for bad in (dict(cond_halt=math.nan), dict(cond_halt=0.5), dict(cond_rate_warn=-1.0)):
        with pytest.raises(ValueError):
            loop.set_thresholds(**bad)
    assert loop.thresholds() == {"cond_halt": CFG.safety.cond_halt, "cond_rate_warn": CFG.safety.cond_rate_warn}


@pytest.mark.parametrize("kind,expect", [
    ("nan_lvdt", "LVDT 3 reads a non-finite value"),
    ("nan_gyro", "gyro Q reads a non-finite value"),
    ("length", "link 2 length"),
    ("gyro_saturated", "gyro R saturated"),
    ("lost", "lost I/O frames"),
    ("lost_gap", "lost I/O frames"),
])
def test_sensor_faults_halt_within_one_cycle(kind, expect):
    """On-line safety: NaN / out-of-range sensors and lost I/O frames halt with the reason."""
    loop, drv, _ = make_loop()
    start_running(loop)
    count = {"n": 0}

    def inject(frame):
        lv, gv = frame.lvdt_v.copy(), frame.gyro_v.copy()
        if kind == "nan_lvdt":
            lv[2] = math.nan
        elif kind == "nan_gyro":
            gv[1] = math.inf
        elif kind == "length":
            lv[1] = (CFG.links.max_length_cm - CFG.links.retracted_length_cm + 1.0) * CFG.sensors.lvdt_v_per_cm
        elif kind == "gyro_saturated":
            gv[2] = -2.5
        elif kind == "lost":
            count["n"] += 1
            return SensorFrame(frame.seq, frame.timestamp, np.full(6, np.nan), np.full(3, np.nan), valid=False)
        elif kind == "lost_gap":
            return replace(frame, lost=MAX_LOST)
        return replace(frame, lvdt_v=lv, gyro_v=gv)

    drv.inject = inject
    if kind == "lost":
        # One or two missing frames are held over; the lost_frames_s-th one halts.
        for _ in range(MAX_LOST - 1):
            rec = loop.step()
            assert rec.state == "running"
    rec = loop.step()
    assert_halted_now(loop, drv, rec, expect)


def test_stuck_lvdt_halts():
    """On-line safety: a link driven (|u| > 1 V) whose LVDT does not change is a stuck sensor."""
    loop, drv, _ = make_loop()
    start_running(loop)
    frozen = {}

    def inject(frame):
        lv = frame.lvdt_v.copy()
        frozen.setdefault("v", lv[4])
        lv[4] = frozen["v"]
        return replace(frame, lvdt_v=lv)

    drv.inject = inject
    rec = run_until(loop, lambda r: r.state == "halted", max_cycles=200)
    assert_halted_now(loop, drv, rec, "LVDT 5 stuck")


def test_load_margin_fault_halts_not_nan():
    """docs/SPEC.md section 9: a load margin <= 0 is a fault, never a NaN reaching a valve."""
    loop, drv, _ = make_loop()
    loop.step()
    heavy = Payload((PointMass(3000.0, (0.0, 0.0, 0.0)),))
    loop.set_payload(heavy)
    loop.start_run(RunSpec("r", preset("experiment1"), "constant"))
    rec = run_until(loop, lambda r: r.state == "halted", max_cycles=10)
    assert "load margin" in loop.halt_reason
    assert np.all(rec.u == 0) and all(np.all(np.isfinite(u)) for u in drv.written)


def test_run_refused_while_active_and_bad_specs():
    loop, _, _ = make_loop()
    loop.step()
    for spec in (RunSpec("x", preset("experiment1"), "pid"),
                 RunSpec("x", preset("experiment1"), "constant", gain=-1.0),
                 RunSpec("x", preset("experiment1"), "constant", gain=math.nan),
                 RunSpec("x", preset("experiment1"), "computed_force", tau=0.0),
                 RunSpec("x", preset("experiment1"), "computed_force", tau=0.001)):
        with pytest.raises(ValueError):
            loop.start_run(spec)
    assert loop.state == "idle"
    loop.start_run(RunSpec("a", preset("experiment1"), "constant"))
    with pytest.raises(StateError):
        loop.start_run(RunSpec("b", preset("experiment1"), "constant"))
    with pytest.raises(StateError):
        loop.set_payload(Payload())


def test_default_tau_matches_paper():
    """docs/API.md / paper eq. (49): default τ is 0.1629 s for Experiment 1 and 0.1621 s for Experiment 2
    (the formula gives 0.16279 for Experiment 1; the paper rounds up, hence the 2e-4 s tolerance)."""
    pl = unbalanced_payload(GEOM)
    assert default_tau(CFG, GEOM, preset("experiment1"), pl) == pytest.approx(0.1629, abs=2e-4)
    assert default_tau(CFG, GEOM, preset("experiment2"), pl) == pytest.approx(0.1621, abs=1e-4)


def test_snapshot_has_the_telemetry_frame_shape():
    """docs/API.md websocket frame keys."""
    loop, _, _ = make_loop()
    start_running(loop)
    snap = telemetry_frame(loop.status())
    for key in ("t", "state", "xi", "r", "u", "k", "f", "pose", "cond", "warnings", "loop"):
        assert key in snap
    assert set(snap["pose"]) == {"x", "y", "z", "alpha", "beta", "gamma"}
    assert set(snap["loop"]) >= {"period_ms", "jitter_ms_p99", "overruns"}
    assert len(snap["xi"]) == 6 and snap["state"] == "running"


def _orientation_errors(source, initial_test_s=2.0, seed=2):
    cfg = CFG.model_copy(update={"control": CFG.control.model_copy(
        update={"orientation_source": source, "initial_test_s": initial_test_s})})
    payload = unbalanced_payload(GEOM)
    traj = preset("experiment2")
    drv = SimulatorDriver(cfg, plant="realistic", payload=payload, initial_pose=traj.pose_at(0.0), seed=seed)
    errs = []

    def sink(rec):
        if rec.state == "running":
            errs.append(np.degrees(rec.pose[3:] - drv.truth()["pose"][3:]))

    loop = ControlLoop(cfg, drv, payload, record_sink=sink)
    loop.step()
    loop.start_run(RunSpec("o", traj, "computed_force"))
    run_until(loop, lambda r: r.state in ("done", "halted"), max_cycles=2000)
    assert loop.state == "done", loop.halt_reason
    assert loop.run_metrics("o")["orientation_source"] == source
    return np.abs(np.array(errs)).max()


@pytest.mark.slow
@pytest.mark.parametrize("source", ["gyro", "fk", "fusion"])
def test_each_orientation_source_tracks_the_true_attitude(source):
    """Orientation from gyro integration (37) with the bias removed, from full FK on the
    LVDTs, or a fusion; the run reports which one it used. Realistic plant (noisy, biased gyros,
    quantised LVDTs), Experiment 2: within 0.1 deg of the simulator's true attitude."""
    assert _orientation_errors(source) < 0.1


@pytest.mark.slow
def test_initial_test_bias_removal_matters():
    """Paper section III: without the initial test the gyro bias (0.2 deg/s at a cold start,
    config [plant]) integrates into an attitude error; with it the error stays small."""
    with_test = _orientation_errors("gyro", initial_test_s=2.0)
    without = _orientation_errors("gyro", initial_test_s=0.0)
    assert without > 3 * with_test, (without, with_test)


def test_an_exception_inside_a_cycle_halts_instead_of_ending_the_loop():
    """Module docstring of control_core.runtime.loop: halted is latched with a reason; valves safe."""
    loop, drv, _ = make_loop()
    start_running(loop)

    def explode(frame):
        raise OSError("I/O unit link down")

    drv.inject = explode
    stop = threading.Event()
    loop.run_realtime(stop, max_cycles=3, period=0.001)
    assert loop.state == "halted" and "internal error" in loop.halt_reason
    assert np.all(drv.written[-1] == 0.0)
    assert loop.run_metrics("r")["status"] == "halted"


def test_a_frame_never_pairs_a_new_run_with_the_old_state():
    """Telemetry consistency: between start_run and the next cycle the frame still shows the last
    cycle (state done) with the run that cycle belonged to; the next cycle shows the new run."""
    cfg = CFG.model_copy(update={"control": CFG.control.model_copy(update={"initial_test_s": 0.05, "homing_min_s": 0.05})})
    loop, _, _ = make_loop(cfg=cfg)
    loop.step()
    loop.start_run(RunSpec("first", preset("experiment1"), "constant"))
    run_until(loop, lambda r: r.state == "done")
    loop.start_run(RunSpec("second", preset("experiment1"), "constant"))
    snap = telemetry_frame(loop.status())
    assert (snap["state"], snap["run_id"]) == ("done", "first")
    assert loop.run_id == "second"  # GET /api/state names the run being started
    loop.step()
    snap = telemetry_frame(loop.status())
    assert (snap["state"], snap["run_id"]) == ("initial_test", "second")


def test_an_internal_error_every_cycle_halts_once_logs_once_and_reset_brings_the_plant_back(caplog):
    """No state a cycle cannot leave: a simulated plant whose state became NaN makes every read
    raise; the loop halts once with the cause named, logs one traceback (not one per cycle), logs
    the halt cycle with zero valves and closes the run; reset puts the plant back at rest at a
    finite pose and a new run completes."""
    cfg = CFG.model_copy(update={"control": CFG.control.model_copy(update={"initial_test_s": 0.05, "homing_min_s": 0.05})})
    loop, drv, records = make_loop(cfg=cfg)
    start_running(loop, "constant")
    drv.inner.plant._xi[:] = math.nan   # the plant's state is corrupt: every later step raises
    stop = threading.Event()
    with caplog.at_level("WARNING", logger="control_core.runtime.loop"):
        loop.run_realtime(stop, max_cycles=200, period=0.0005)
    assert loop.state == "halted"
    assert loop.halt_reason.startswith("internal error in the control cycle (ForwardKinematicsError: ")
    assert "reset to continue" in loop.halt_reason
    tracebacks = [r for r in caplog.records if r.exc_info]
    assert len(tracebacks) == 1, [r.getMessage() for r in caplog.records]
    assert len([r for r in caplog.records if r.getMessage().startswith("halt:")]) == 1
    assert len(caplog.records) <= 3
    halt_rows = [r for r in records if r.state == "halted"]
    assert len(halt_rows) == 1 and np.all(halt_rows[0].u == 0) and halt_rows[0].halt_reason == loop.halt_reason
    assert loop.run_metrics("r")["status"] == "halted"
    assert np.all(drv.inner.valves == 0)

    loop.reset()
    assert drv.inner.plant.is_finite() and np.all(drv.inner.plant.xi_dot == 0)
    assert loop.state == "idle"
    rec = loop.step()
    assert rec.state == "idle" and np.all(np.isfinite(rec.pose))
    loop.start_run(RunSpec("again", preset("experiment1"), "constant"))
    rec = run_until(loop, lambda r: r.state in ("done", "halted"))
    assert rec.state == "done", loop.halt_reason


def test_reset_that_cannot_recover_the_plant_says_why_and_stays_halted():
    """A payload that makes the simulated plant's forces non-finite even at rest: the cycle fails,
    the console halts, and reset answers with the reason and what to do; once a physical payload
    is in force, reset works."""
    loop, drv, _ = make_loop()
    loop.step()
    absurd = Payload((PointMass(1e200, (1e200, 0.0, 0.0)),))
    with np.errstate(all="ignore"):
        drv.inner.set_payload(absurd)
        stop = threading.Event()
        loop.run_realtime(stop, max_cycles=5, period=0.0005)
        assert loop.state == "halted" and "internal error" in loop.halt_reason
        with pytest.raises(StateError, match=r"cannot reset: .*not finite.*PUT /api/payload"):
            loop.reset()
    assert loop.state == "halted"
    drv.inner.set_payload(unbalanced_payload(GEOM))
    loop.reset()
    assert loop.step().state == "idle"


def test_run_metrics_count_per_run():
    """frames_lost, stalls and overruns in a run's metrics are that run's, not the loop's lifetime."""
    cfg = CFG.model_copy(update={"control": CFG.control.model_copy(update={"initial_test_s": 0.05, "homing_min_s": 0.05})})
    loop, drv, _ = make_loop(cfg=cfg)
    loop.step()
    drv.inject = lambda frame: replace(frame, lost=1)
    for _ in range(10):
        loop.step()     # idle: 10 frames lost before any run
    drv.inject = None
    loop.start_run(RunSpec("a", preset("experiment1"), "constant"))
    lost_once = {"n": 0}

    def lose_two(frame):
        lost_once["n"] += 1
        return replace(frame, lost=2) if lost_once["n"] == 30 else frame

    drv.inject = lose_two
    run_until(loop, lambda r: r.state == "done")
    m = loop.run_metrics("a")
    assert m["frames_lost"] == 2
    assert m["loop"]["overruns"] == 0 and m["loop"]["stalls"] == 0
    assert m["cycles"] > 600
