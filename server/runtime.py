"""What one console process runs beside its HTTP server: the driver, the control loop (in its own
thread at real-time priority, or with ``settings.loop_process`` in a process of its own), the
run-log writer, the viser 3D view, and the runner of the paper's experiments (each in a process
of its own, server/experiments.py), all built from the `Settings`.

The loop is used only through the `control_core.loop.ControlLoop` interface (state, start_run,
halt, reset, thresholds, payload, snapshot, step, run_realtime, timing, run_metrics), so a
process-hosted proxy with the same interface can take its place.

Pacing: the thread runs ``loop.run_realtime(stop, period=...)`` on absolute deadlines at the
configured rate. With ``settings.sim_speed = N > 1`` (simulator only, for tests and
demonstrations) the deadlines are N times closer together: the simulator advances one control
period per cycle whatever the wall clock does, so a run takes 1/N of its real duration and is
otherwise identical.
"""
from __future__ import annotations

import importlib
import logging
import os
import sys
import threading
import time

import numpy as np

from control_core.config import Config, load_config
from control_core.kinematics import Geometry, inverse_kinematics_batch
from control_core.statics import Payload

from .experiments import ExperimentRunner
from .journal import Journal
from .settings import Settings
from .store import RecordQueue, RunLogWriter, Store

log = logging.getLogger(__name__)

ACTIVE_STATES = ("initial_test", "homing", "running")
LOOP_SWITCH_INTERVAL_S = 0.0005


def build_driver(settings: Settings, cfg: Config):
    """The simulator (``settings.plant``) or, with ``settings.hardware``, the UDP hardware driver."""
    if settings.hardware_address is not None:
        from control_core.drivers.udp import UdpHardwareDriver
        return UdpHardwareDriver(settings.hardware, rate_hz=cfg.control.rate_hz, u_max_v=cfg.actuator.u_max_v)
    from control_core.drivers.simulator import SimulatorDriver
    return SimulatorDriver(cfg, plant=settings.plant, payload=Payload(), seed=settings.seed)


def set_realtime_priority(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO at `priority` (1-99; 0: leave it as it is).

    Woken at its deadline, a real-time thread gets a CPU at once instead of waiting behind the
    other processes of the machine (measured here: loop jitter p99 3.7 ms → 0.12 ms on a busy
    2-core machine). It needs CAP_SYS_NICE; without it the loop runs at normal priority, with a
    warning. Linux's real-time throttling keeps a runaway FIFO thread from freezing the machine.
    """
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        log.warning("control loop at normal priority (SCHED_FIFO %d refused: %s): expect more jitter",
                    priority, exc)
        return False
    log.info("control loop thread at real-time priority SCHED_FIFO %d", priority)
    return True


def driver_spec(settings: Settings) -> dict:
    """What `server.loop_process.LoopProcess` builds its driver from, in the loop's process."""
    if settings.hardware is not None:
        return {"kind": "hardware", "url": settings.hardware}
    return {"kind": "simulator", "plant": settings.plant, "seed": settings.seed}


def viewer_class():
    """`server.viewer.Viewer`, or None while that module is not there."""
    try:
        return importlib.import_module("server.viewer").Viewer
    except ModuleNotFoundError as exc:
        if exc.name != "server.viewer":
            raise
        return None


class Runtime:
    """Driver + loop + log writer + viewer of one console process.

    Parameters
    ----------
    settings : the console's settings.
    store : persistence (the data directory).
    cfg : the platform configuration; default: loaded from ``settings.config_file``.
    loop : an already-built loop (or a proxy with its interface), built with
        ``record_sink=records``; default: ``loop_factory(cfg, driver, payload=Payload(),
        record_sink=records)`` on `build_driver`'s driver.
    records : the `RecordQueue` the given loop writes its cycle records to (a new one by default).
    driver : the loop's driver, when given (closed at stop; on the simulator it also carries
        the payload).
    viewer : a viewer to start and stop; default: `server.viewer.Viewer` unless
        ``settings.viewer`` is False or that module is missing.
    loop_factory : builds the loop when none is given (default `control_core.loop.ControlLoop`,
        or with ``settings.loop_process`` the process-hosted `server.loop_process.LoopProcess`).
        A loop without ``run_realtime`` runs by itself: no thread is started for it, and its
        ``close()`` is called at stop.
    """

    def __init__(self, settings: Settings, store: Store, *, cfg: Config | None = None, loop=None,
                 records: RecordQueue | None = None, driver=None, viewer=None, loop_factory=None):
        from control_core import loop as loop_module

        self.settings = settings
        self.store = store
        self.cfg = cfg if cfg is not None else load_config(settings.config_file)
        self.geom = Geometry.from_config(self.cfg)
        self.log_columns = tuple(loop_module.LOG_COLUMNS)
        self.journal = Journal(store, max_events=settings.journal_max_events)
        self.writer = RunLogWriter(store, self.log_columns, metrics_for=self._run_metrics,
                                   halt_reason=self._halt_reason, records=records)
        self.driver = driver
        if loop is None and settings.loop_process:
            from .loop_process import LoopProcess
            loop = LoopProcess(self.cfg, driver_spec(settings), payload=Payload(), record_sink=self.writer.records,
                               speed=settings.sim_speed, rt_priority=settings.rt_priority)
        if loop is None:
            if self.driver is None:
                self.driver = build_driver(settings, self.cfg)
            factory = loop_factory or loop_module.ControlLoop
            loop = factory(self.cfg, self.driver, payload=Payload(), record_sink=self.writer.records)
        self.loop = loop
        if viewer is None and settings.viewer:
            cls = viewer_class()
            if cls is None:
                log.warning("server/viewer.py is not there: running without the 3D view")
            else:
                viewer = cls(self.cfg, snapshot=self.loop.snapshot, halt=self._viewer_halt,
                             host=settings.viser_host, port=settings.viser_port)
        self.viewer = viewer
        self.experiments = ExperimentRunner(store, self.cfg)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  # payload changes (loop + plant together)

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

    def _viewer_halt(self, reason: str) -> None:
        self.loop.halt(reason)
        self.journal.record("command", "viewer", f"halt (3D view): {reason}")

    def _run_metrics(self, run_id: str) -> dict | None:
        return self.loop.run_metrics(run_id)

    def _halt_reason(self) -> str | None:
        return self.loop.halt_reason

    # --- life cycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Recover the store (runs and experiments), start the log writer, the loop thread and the viewer."""
        self.journal.start()
        self.store.recover()
        self.experiments.start()
        self.writer.start()
        if hasattr(self.loop, "run_realtime"):  # a process-hosted loop runs itself
            # A thread waiting for the GIL gets it after at most the switch interval (5 ms by
            # default): the loop thread waking at its deadline must not wait that long.
            sys.setswitchinterval(LOOP_SWITCH_INTERVAL_S)
            self._thread = threading.Thread(target=self._run_loop, name="control-loop", daemon=True)
            self._thread.start()
        if self.viewer is not None:
            try:
                self.viewer.start()
            except Exception:  # the console (and its halt) must work without its 3D view
                log.exception("the 3D view did not start; running without it")
                self.viewer = None
            else:
                log.info("3D view at %s", self.viewer.url)

    def stop(self) -> None:
        """Halt an active run (its log ends with the halt cycle), stop the loop, end a computing
        experiment (interrupted), close everything."""
        if self.loop.state in ACTIVE_STATES:
            self.loop.halt("console shutdown")
            time.sleep(3.0 / (self.cfg.control.rate_hz * self.settings.sim_speed))
        self.experiments.stop()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        elif hasattr(self.loop, "close"):
            self.loop.close()
        if self.viewer is not None:
            self.viewer.stop()
        if self.driver is not None:
            self.driver.close()
        self.writer.stop()
        self.journal.stop()

    def _run_loop(self) -> None:
        set_realtime_priority(self.settings.rt_priority)
        # sim_speed N: the same cycles on deadlines N times closer together (simulator only).
        period = 1.0 / (self.cfg.control.rate_hz * self.settings.sim_speed)
        try:
            self.loop.run_realtime(self._stop, period=period)
        except Exception:
            log.exception("the control loop ended with an error")
            raise

    # --- operations the routers need beyond the loop's own interface --------------------------

    def set_payload(self, payload: Payload) -> None:
        """The payload of the loop's statics and, on the simulator, of the simulated plant too
        (the simulated world carries what the operator says it carries). StateError during a run."""
        with self._lock:
            self.loop.set_payload(payload)
            set_plant_payload = getattr(self.driver, "set_payload", None)
            if set_plant_payload is not None:
                set_plant_payload(payload)

    def check(self, traj, payload: Payload | None = None, dt: float | None = None,
              cond_halt: float | None = None) -> dict:
        """Off-line safety report (API.md) of a trajectory; defaults: the payload and the halt
        threshold in force, one control period as step."""
        from control_core.safety import check_trajectory

        if payload is None:
            payload = self.loop.payload
        if dt is None:
            dt = 1.0 / self.cfg.control.rate_hz
        if cond_halt is None:
            cond_halt = self.loop.thresholds()["cond_halt"]
        report = check_trajectory(self.cfg, self.geom, traj, payload, dt=dt, cond_halt=cond_halt)
        return report.to_dict()

    def unreachable_sample(self, traj) -> tuple[int, str] | None:
        """The first sample whose pose is outside the workspace (a link length of (7) outside
        its range ± tolerance), as (sample index, what is wrong); None when all are reachable."""
        links = self.cfg.links
        lo = links.min_length_cm - links.length_tolerance_cm
        hi = links.max_length_cm + links.length_tolerance_cm
        lengths = inverse_kinematics_batch(self.geom, traj.poses)
        bad = (lengths < lo) | (lengths > hi)
        if not bad.any():
            return None
        k, i = (int(v) for v in np.argwhere(bad)[0])
        return k, (f"pose outside the workspace: link {i + 1} would be {lengths[k, i]:.3f} cm long, "
                   f"outside [{links.min_length_cm}, {links.max_length_cm}] cm")

    def default_tau(self, traj) -> float:
        """τ of (49) for a trajectory with the payload in force (API.md, POST /api/runs), s."""
        from control_core.loop import default_tau
        return float(default_tau(self.cfg, self.geom, traj, self.loop.payload))
