"""What one console process runs beside its HTTP server: the driver, the control loop (in its own
thread at real-time priority, or with ``settings.loop_process`` in a process of its own), the
run-log writer, the viser 3D view, and the runner of the paper's experiments (each in a process
of its own, server/operation/experiments.py), all built from the `Settings`.

The loop is used only through the `server.loop_host.handle.LoopHandle` interface: the in-thread
`ThreadedLoop` and the process-hosted `server.loop_host.process.LoopProcess` both implement it.

Pacing: the loop runs on absolute deadlines at the configured rate. With ``settings.sim_speed =
N > 1`` (simulator only, for tests and demonstrations) the deadlines are N times closer together:
the simulator advances one control period per cycle whatever the wall clock does, so a run takes
1/N of its real duration and is otherwise identical.
"""
from __future__ import annotations

import importlib
import logging
import sys
import threading
import time
import uuid

import numpy as np

from control_core.calibration.use import read_document
from control_core.config import Config, load_config
from control_core.hardware.interface import Driver
from control_core.hardware.registry import build_driver as build_from_url
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import ACTIVE_STATES, LOG_COLUMNS, START_STATES, RunSpec, StateError
from control_core.model.pose import pose_from_api, pose_from_dict
from control_core.planning.trajectory import parse_document
from control_core.model.statics import Payload

from .alarms import AlarmBoard
from .calibrating import Calibrator
from .calibrations import Calibrations
from .checks import SafetyChecks
from .control import ControlAuthority
from .experiments import ExperimentRunner
from ..persistence.journal import UNAUTHENTICATED_BURST, UNAUTHENTICATED_INTERVAL_S, Journal
from .limits import check_payload_at_pose, compact_report
from .run_record import canonical_sha256, config_sha256, run_spec_document, software_version, changes_since
from ..loop_host.handle import LoopHandle, ThreadedLoop
from ..loop_host.process import LoopProcess
from ..persistence.motion_marker import MotionMarker
from ..loop_host.realtime import LOOP_SWITCH_INTERVAL_S, raise_server_priority
from ..settings import Settings
from ..persistence import RunLogWriter, SessionLogs, Store
from ..api.stream_ws import StreamForwarder, StreamGate

log = logging.getLogger(__name__)


def build_driver(settings: Settings, cfg: Config) -> Driver:
    """The driver of ``settings.driver_url`` from the driver registry (the simulator of
    ``settings.plant``, or the hardware driver of ``settings.hardware``)."""
    return build_from_url(settings.driver_url, cfg, payload=Payload())


def driver_spec(settings: Settings) -> dict:
    """What `server.loop_host.process.LoopProcess` builds its driver from, in the loop's process: the
    driver registry's URL and the mode it names."""
    kind = "hardware" if settings.hardware is not None else "simulator"
    return {"kind": kind, "url": settings.driver_url}


def viewer_class():
    """`server.viewer.Viewer`, or None while that module is not there."""
    try:
        return importlib.import_module("server.viewer").Viewer
    except ModuleNotFoundError as exc:
        if exc.name != "server.viewer":
            raise
        return None


class RunRefused(Exception):
    """A run the console will not start, with the status and detail of its HTTP answer: 404 (no
    such trajectory), 422 (its safety check fails, detail with the violations; or the loop
    refuses the run's parameters)."""

    def __init__(self, status: int, detail: str | dict) -> None:
        super().__init__(detail if isinstance(detail, str) else detail.get("message", ""))
        self.status = status
        self.detail = detail


def build_loop(settings: Settings, cfg: Config, record_sink) -> LoopHandle:
    """The console's control loop, writing its cycle records to `record_sink`: in a supervised
    process of its own (``settings.loop_process``, the default) or in a thread of this process,
    on the driver of ``settings.driver_url``. With ``settings.sim_speed = N`` the simulator's
    cycles run on deadlines N times closer together."""
    if settings.loop_process:
        return LoopProcess(cfg, driver_spec(settings), payload=Payload(), record_sink=record_sink,
                           speed=settings.sim_speed, rt_priority=settings.rt_priority)
    wall_period = 1.0 / (cfg.control.rate_hz * settings.sim_speed)
    return ThreadedLoop(cfg, build_driver(settings, cfg), Payload(), record_sink=record_sink,
                        wall_period=wall_period, rt_priority=settings.rt_priority)


def build_viewer(settings: Settings, cfg: Config, loop: LoopHandle, halt, holder=None):
    """The viser 3D view of `loop`'s snapshots (with ``control``: ``holder()``, the user in
    control, when given), its HALT calling ``halt(reason)``; None when ``settings.viewer`` is off
    or server/viewer/ is not there."""
    if not settings.viewer:
        return None
    cls = viewer_class()
    if cls is None:
        log.warning("server/viewer/ is not there: running without the 3D view")
        return None
    snapshot = loop.snapshot if holder is None else _with_holder(loop.snapshot, holder)
    return cls(cfg, snapshot=snapshot, halt=halt, host=settings.viser_host, port=settings.viser_port,
               allowed_origins=settings.console_origins)


def _with_holder(snapshot, holder):
    def frame() -> dict | None:
        snap = snapshot()
        return {**snap, "control": holder()} if isinstance(snap, dict) else snap
    return frame


def build_halt_port(settings: Settings, loop: LoopHandle, journal: Journal, halt_socket=None):
    """The halt port's supervisor (server/halt/port.py) on `halt_socket`, or on one bound on
    ``settings.halt_port`` (OSError when it cannot be); None when there is neither. Its listener
    runs one SCHED_FIFO level below the loop (normal scheduling when the loop has none)."""
    if halt_socket is None and settings.halt_port is not None:
        from ..halt.port import bind
        halt_socket = bind(settings.host, settings.halt_port)
    if halt_socket is None:
        return None
    from ..halt.port import HaltPort
    rt_priority = max(1, settings.rt_priority - 1) if settings.rt_priority > 0 else 0
    return HaltPort(halt_socket, loop, journal=journal, rt_priority=rt_priority, origins=settings.console_origins)


class Runtime:
    """Driver + loop + log writer + viewer of one console process, built from the settings.

    Parameters
    ----------
    settings : the console's settings.
    store : persistence (the data directory).
    cfg : the platform configuration; default: loaded from ``settings.config_file``.
    halt_socket : the bound, listening socket of the halt port (server/halt/port.py), whose
        listener process starts with the runtime and stops after the loop; None: one bound on
        ``settings.halt_port`` when that is set (OSError when it cannot be), else no halt port.
    """

    def __init__(self, settings: Settings, store: Store, *, cfg: Config | None = None, halt_socket=None):
        self.settings = settings
        self.store = store
        self.motion_marker = MotionMarker(store.data_dir)
        if settings.rt_priority > 0:
            # Before any thread is started: the loop proxy's telemetry thread holds the GIL
            # while it unpickles, and must not be preempted with it held.
            raise_server_priority()
        self.cfg = cfg if cfg is not None else load_config(settings.config_file)
        self.geom = Geometry.from_config(self.cfg)
        if settings.calibration_file is not None:   # a bad file stops the start here, named (put in force at start)
            read_document(settings.calibration_file, self.cfg.actuator)
        self.log_columns = tuple(LOG_COLUMNS)
        self.journal = Journal(store, max_events=settings.journal_max_events)
        self.control = ControlAuthority(self.journal, lambda: self.loop.state, settings.control_idle_s,
                                        arm_required=settings.hardware is not None,
                                        arm_timeout_s=settings.arm_timeout_s,
                                        halt_reason=lambda: self.loop.halt_reason)
        self.alarms = AlarmBoard(self.journal, settings.alarm_max_shelve_min,
                                 stream_timeout_ms=self.cfg.motion.stream_timeout_ms,
                                 stream_park_s=self.cfg.motion.stream_park_s)
        self._commanded: dict[str, str] = {}   # a mode command's kind → who sent the last one
        sessions = SessionLogs(store, ",".join(self.log_columns), int(self.cfg.logs.session_max_mb * 1e6),
                               user_of=self._commanded.get, report=self._session_report)
        self.writer = RunLogWriter(store, self.log_columns, metrics_for=self._run_metrics,
                                   halt_reason=self._halt_reason, on_failure=self._log_failed, sessions=sessions)
        self.loop: LoopHandle = build_loop(settings, self.cfg, self.writer.records)
        self.viewer = build_viewer(settings, self.cfg, self.loop, self._viewer_halt, lambda: self.control.holder)
        self.experiments = ExperimentRunner(store, self.cfg)
        self.stream_udp = None
        self.stream_gate = StreamGate()   # a "ws" stream's websocket session (server/api/stream_ws.py)
        # The websocket's targets reach the loop from a thread of their own (as the UDP listener's).
        self.stream_forwarder = StreamForwarder(lambda *args: self.loop.stream_target(*args),
                                                lambda count: self.loop.stream_dropped(count))
        self.halt_port = build_halt_port(settings, self.loop, self.journal, halt_socket)
        self._lock = threading.Lock()  # payload changes (loop + plant together)
        self.checks = SafetyChecks(self.cfg, self.geom, self.loop, self.store)
        self.config_sha256 = config_sha256(self.cfg)
        self.calibrations = Calibrations(self)
        self.calibrator = Calibrator(self)

    @property
    def mode(self) -> str:
        return self.loop.mode

    @property
    def viewer_url(self) -> str | None:
        """http://host:port of the running 3D view; None when it is disabled or not running."""
        if self.viewer is None:
            return None
        try:
            return self.viewer.url
        except RuntimeError:  # not started (or stopped)
            return None

    @property
    def halt_url(self) -> str | None:
        """http://host:port/api/halt of the halt port; None when there is none."""
        return self.halt_port.url if self.halt_port is not None else None

    def _viewer_halt(self, reason: str) -> None:
        self.loop.halt(reason)
        self.control.disarm()
        self.journal.record("command", "viewer", f"halt (3D view): {reason}", key="viewer-halt",
                            every_s=UNAUTHENTICATED_INTERVAL_S, burst=UNAUTHENTICATED_BURST,
                            label="halts (3D view)")

    def _run_metrics(self, run_id: str) -> dict | None:
        return self.loop.run_metrics(run_id)

    def _halt_reason(self) -> str | None:
        return self.loop.halt_reason

    def note_command(self, kind: str, user: str) -> None:
        """Who sent a mode command (park, engage, move, stream): the session it starts names them."""
        self._commanded[kind] = user

    def _session_report(self, message: str, data: dict) -> None:
        self.journal.record("warning", "loop", message, data, key=f"session-log:{data.get('session')}")

    def _udp_dropped(self, count: int) -> None:
        self.stream_gate.udp_dropped(count)
        self.loop.stream_dropped(count)

    def _log_failed(self, run_id: str, reason: str) -> None:
        """The run's log cannot be written: a run must not go on unrecorded."""
        self.loop.halt(f"{reason}: run halted")

    # --- life cycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Recover the store (runs and experiments), start the log writer, the loop thread and the viewer.

        On hardware, a run the previous console process left active (it died mid-run) latches
        the console halted until an operator has looked at the platform and reset."""
        self.journal.start()
        interrupted = self.store.recover()
        self.store.recover_sessions()
        if interrupted and self.loop.mode == "hardware":
            self.loop.halt(f"previous run interrupted: run {interrupted[-1]} was active when the console "
                           f"process ended; check the platform, then reset")
        previous = self.motion_marker.read()   # a mode (park, move, hold, stream) the process died in
        if previous is not None:
            text = (f"previous motion interrupted: {previous['state']} was active when the console process "
                    f"ended; check the platform, then reset")
            self.journal.record("warning", "cli", text, previous)
            if self.loop.mode == "hardware" and not interrupted:
                self.loop.halt(text)
            else:
                self.motion_marker.clear()
        free = self.store.free_bytes()
        if free is not None and free < self.store.min_free_bytes:
            log.warning("data directory %s has %.1f MB free: runs are refused until space is freed",
                        self.store.data_dir, free / 1e6)
        self.experiments.start()
        self.calibrator.recover()
        self.writer.start()
        # A thread waiting for the GIL gets it after at most the switch interval (5 ms by
        # default): neither the loop thread waking at its deadline nor the event loop answering
        # a halt while a worker parses an upload may wait that long.
        sys.setswitchinterval(LOOP_SWITCH_INTERVAL_S)
        self.loop.start()
        if self.halt_port is not None:
            self.halt_port.start()  # never raises: without its listener the other halts still work
        if self.settings.stream_udp_port is not None:
            from control_core.planning.stream_format import StreamFormat
            from .stream_udp import UdpPoseStream
            self.stream_udp = UdpPoseStream(self.settings.host, self.settings.stream_udp_port,
                                            StreamFormat.from_config(self.cfg.stream),
                                            self.loop.stream_target, self._udp_dropped,
                                            streaming=lambda: self.loop.state == "streaming")
            self.stream_udp.start()
        if self.viewer is not None:
            try:
                self.viewer.start()
            except Exception:  # the console (and its halt) must work without its 3D view
                log.exception("the 3D view did not start; running without it")
                self.viewer = None
            else:
                log.info("3D view at %s", self.viewer.url)
        from .in_force import restore
        restore(self)  # the payload and thresholds last accepted, validated again
        self.calibrations.restore(self.settings.calibration_file)   # serve --calibration, else the kept one

    def stop(self) -> None:
        """Halt an active run (its log ends with the halt cycle), stop the loop, end a computing
        experiment (interrupted), close everything."""
        if self.loop.state in ACTIVE_STATES:
            self.loop.halt("console shutdown")
            time.sleep(3.0 / (self.cfg.control.rate_hz * self.settings.sim_speed))
        self.experiments.stop()
        self.calibrator.close()
        if self.stream_udp is not None:
            self.stream_udp.stop()
        self.stream_forwarder.stop()
        self.loop.close()
        self.motion_marker.clear()   # a clean stop: the next start is not an interrupted motion
        if self.halt_port is not None:  # after the loop: a halt is possible as long as it runs
            self.halt_port.stop()
        if self.viewer is not None:
            self.viewer.stop()
        self.writer.stop()
        self.journal.stop()

    # --- operations the routers need beyond the loop's own interface --------------------------

    def set_payload(self, payload: Payload) -> None:
        """The payload of the loop's statics and, on the simulator, of the simulated plant too
        (the simulated world carries what the operator says it carries). StateError during a run;
        Refusal 422 when it would leave a link without push or pull margin at the current pose."""
        with self._lock:
            state = self.loop.state
            if state in ACTIVE_STATES:
                raise StateError(f"cannot change the payload while a run is {state}")
            check_payload_at_pose(self.cfg, self.geom, payload, self.current_pose())
            self.loop.set_payload(payload)

    def current_pose(self) -> np.ndarray | None:
        """The pose estimated on-line (cm, rad), or None when it is not known."""
        pose = self.loop.snapshot().get("pose")
        if not isinstance(pose, dict):
            return None
        try:
            q = pose_from_dict(pose)
        except (KeyError, TypeError, ValueError):
            return None
        return q if np.all(np.isfinite(q)) else None

    # --- runs ---------------------------------------------------------------------------------

    def start_run(self, trajectory_id: str, controller: str, gain: float, tau: float | None,
                  feedforward: bool = False) -> str:
        """Start a stored trajectory (initial_test → homing → running → done) and record the run;
        its identifier. The trajectory's safety check is run again with the payload and the halt
        threshold in force and stored as its last check. StateError unless the console is in a
        state a run starts from; RunRefused 404 for an unknown trajectory, 422 for a failing
        check or parameters the loop refuses (nothing recorded then)."""
        self._require_start_state()
        record = self.store.get_trajectory(trajectory_id)
        if record is None:
            raise RunRefused(404, f"no trajectory {trajectory_id!r}")
        traj = parse_document(record["document"])
        check = self.checks.check(traj, feedforward=feedforward)
        self.store.update_check(trajectory_id, compact_report(check, len(record["document"]["samples"])))
        if not check["ok"]:
            raise RunRefused(422, {
                "message": f"trajectory {trajectory_id!r} fails its safety check "
                           f"({check.get('violation_count', len(check['violations']))} violation(s))",
                "violations": check["violations"]})
        computed_force = controller == "computed_force"
        tau_given = tau is not None
        if computed_force and tau is None:
            tau = self.checks.default_tau(traj)
        spec = RunSpec(run_id=uuid.uuid4().hex[:16], trajectory=traj, controller=controller, gain=gain,
                       tau=tau if computed_force else None, feedforward=feedforward,
                       calibration_id=self.calibrations.active_id)
        self.store.add_run(spec.run_id, trajectory_id, run_spec_document(
            trajectory_id=trajectory_id, trajectory=record["document"], trajectory_name=traj.name,
            controller=controller, gain=None if computed_force else gain, tau=spec.tau, tau_given=tau_given,
            feedforward=feedforward, payload=self.loop.payload.to_document(), thresholds=self.loop.thresholds(),
            calibration_id=spec.calibration_id, cfg=self.cfg))
        self._start_recorded_run(spec)
        return spec.run_id

    def conditions_now(self, trajectory_document: dict | None) -> dict:
        """The conditions a run started now would record (the keys of a run's spec that can change:
        payload, thresholds, calibration, configuration, software; the trajectory's hash when its
        document is given)."""
        now = {"payload": self.loop.payload.to_document(), "thresholds": self.loop.thresholds(),
               "calibration_id": self.calibrations.active_id, "config_sha256": self.config_sha256,
               "software_version": software_version()}
        if trajectory_document is not None:
            now["trajectory_sha256"] = canonical_sha256(trajectory_document)
        return now

    def recheck_run(self, run_id: str) -> dict:
        """A stored run checked again with the payload and halt threshold it ran with, and what
        changed since: {"run_id", "check" (the safety report), "then" (the run's conditions),
        "now" (the conditions in force), "changes" (run_record.changes_since)}. RunRefused 404
        for an unknown run or a trajectory no longer stored."""
        run = self.store.get_run(run_id)
        if run is None:
            raise RunRefused(404, f"no run {run_id!r}")
        record = self.store.get_trajectory(run["trajectory_id"])
        if record is None:
            raise RunRefused(404, f"run {run_id!r}: its trajectory {run['trajectory_id']!r} is no longer stored")
        spec = run["spec"]
        payload = Payload.from_document(spec.get("payload")) if spec.get("payload") is not None else self.loop.payload
        cond_halt = (spec.get("thresholds") or {}).get("cond_halt")
        check = self.checks.check(parse_document(record["document"]), payload=payload, cond_halt=cond_halt,
                                  feedforward=bool(spec.get("feedforward", False)))
        now = self.conditions_now(record["document"])
        then = {k: spec.get(k) for k in now if k in spec}
        then.setdefault("payload", payload.to_document())
        return {"run_id": run_id, "check": check, "then": then, "now": now, "changes": changes_since(then, now)}

    def _require_start_state(self) -> None:
        state = self.loop.state
        if state not in START_STATES:
            reason = f" ({self.loop.halt_reason})" if state == "halted" else ""
            raise StateError(f"a run can start only when {', '.join(START_STATES)}; the console is {state}{reason}")

    def _start_recorded_run(self, spec: RunSpec) -> None:
        """Hand the recorded run to the loop; its record is deleted when the loop refuses it."""
        try:
            self.loop.start_run(spec)
        except StateError:
            self.store.delete_run(spec.run_id)
            raise
        except ValueError as exc:  # the loop's own validation of the spec
            self.store.delete_run(spec.run_id)
            raise RunRefused(422, {"message": str(exc)}) from None

    # --- operating modes ----------------------------------------------------------------------

    def neutral_pose(self) -> np.ndarray:
        """The engage target (``motion.neutral_pose``) in the loop's units (cm, rad)."""
        return pose_from_api(self.cfg.motion.neutral_pose)
