"""The safety checks a console answers beside its loop: the off-line report of a trajectory (in
a worker when long), the path of a park / engage / move, and the check of a lowered halt
threshold against the running trajectory, all bounded by one gate on concurrent checks. The
mathematics is the control core's (control_core/safety/offline.py); this is where the server's options
(the payload and threshold in force, the control period, the bounds) are filled in.
"""
from __future__ import annotations

import numpy as np

from control_core.config import Config
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import ACTIVE_STATES, MOTION_STATES
from control_core.planning.generator import MotionError
from control_core.model.pose import pose_from_dict
from control_core.safety.offline import check_motion, check_trajectory, cond_along
from control_core.model.statics import Payload
from control_core.planning.trajectory import parse_document

from .limits import CheckGate, Refusal, check_poses, first_time_above, item
from ..loop_host.handle import LoopHandle
from ..persistence import Store


def check_report(cfg: Config, geom: Geometry, traj, payload: Payload, dt: float, cond_halt: float,
                 feedforward: bool = False, link_model=None) -> dict:
    """The off-line safety report (docs/API.md) of a trajectory with a payload, at every dt (s), as a
    dict (``feedforward``: with the valve demand of a run with feedforward; ``link_model``: the
    calibration in force). A plain function, so that a worker process can run it
    (server/loop_host/workers.py)."""
    return check_trajectory(cfg, geom, traj, payload, dt=dt, cond_halt=cond_halt, feedforward=feedforward,
                            link_model=link_model).to_dict()


class SafetyChecks:
    """The checks of one console: its platform (`cfg`, `geom`), its loop (the payload, threshold
    and pose in force), its store (the running trajectory) and the gate bounding concurrent
    checks (``limits.trajectory.check_concurrency`` / ``check_public_concurrency``). ``link_model``:
    the link model of the calibration in force (None: Table 1), set by the console's calibrations
    (server/operation/calibrations.py)."""

    def __init__(self, cfg: Config, geom: Geometry, loop: LoopHandle, store: Store) -> None:
        self.cfg = cfg
        self.geom = geom
        self.loop = loop
        self.store = store
        lim = cfg.limits.trajectory
        self.gate = CheckGate(lim.check_concurrency, lim.check_public_concurrency)
        self._cond_cache: tuple[str, float, np.ndarray, np.ndarray] | None = None  # run_id, payload kgf, t, cond
        self.link_model = None

    def check(self, traj, payload: Payload | None = None, dt: float | None = None,
              cond_halt: float | None = None, public: bool = False, feedforward: bool = False) -> dict:
        """Off-line safety report (docs/API.md) of a trajectory; defaults: the payload and the halt
        threshold in force, one control period as step (``feedforward``: a run's with feedforward,
        its valve demand checked too). Bounded: Refusal 422 beyond
        ``limits.trajectory.check_max_poses`` poses, 429 when ``check_concurrency`` checks (of which
        ``check_public_concurrency`` for ``public`` callers) are already being computed."""
        options = self._check_options(traj, payload, dt, cond_halt)
        with self.gate.slot(public):
            return check_report(self.cfg, self.geom, traj, *options, feedforward, self.link_model)

    async def check_in_worker(self, traj, payload: Payload | None = None, dt: float | None = None,
                              cond_halt: float | None = None, public: bool = False) -> dict:
        """`check` in a worker thread, or for a long trajectory a worker process
        (server/loop_host/workers.py): the event loop, and the halt it answers, never wait for a check.
        Bounded as `check`."""
        from ..loop_host.workers import offload_work

        options = self._check_options(traj, payload, dt, cond_halt)
        with self.gate.slot(public):
            return await offload_work(traj, check_report, self.cfg, self.geom, traj, *options, False, self.link_model)

    def _check_options(self, traj, payload: Payload | None, dt: float | None,
                       cond_halt: float | None) -> tuple[Payload, float, float]:
        """The check's options with their defaults; Refusal 422 beyond the pose ceiling."""
        if payload is None:
            payload = self.loop.payload
        if dt is None:
            dt = 1.0 / self.cfg.control.rate_hz
        if cond_halt is None:
            cond_halt = self.loop.thresholds()["cond_halt"]
        check_poses(self.cfg, traj, dt)
        return payload, dt, cond_halt

    def check_halt_lowering(self, cond_halt: float) -> None:
        """Refusal 409 when, during a run, cond_halt (dimensionless) is below cond(D) of the
        running trajectory at some time still ahead: it names that time (the run would halt
        there). Nothing to check outside a run."""
        snap = self.loop.snapshot()
        state, run_id = snap.get("state"), snap.get("run_id")
        if state not in ACTIVE_STATES or run_id is None:
            return
        run = self.store.get_run(run_id)
        record = self.store.get_trajectory(run["trajectory_id"]) if run else None
        if record is None:
            return
        times, cond = self._cond_along(run_id, record)
        t_now = float(snap.get("t") or 0.0) if state == "running" else 0.0
        t_halt = first_time_above(times, cond, cond_halt, max(t_now - 1.0 / self.cfg.control.rate_hz, 0.0))
        live = snap.get("cond")
        if t_halt is None and not (isinstance(live, (int, float)) and live > cond_halt):
            return
        ahead = cond[times >= (t_halt if t_halt is not None else t_now)]
        worst = float(np.max(ahead)) if ahead.size else float(live)
        when = f"at trajectory time t = {t_halt:.3f} s" if t_halt is not None else "at once"
        msg = (f"cond_halt {cond_halt:g} is below the running trajectory's cond(D) (up to {worst:.4g}): the run would "
               f"halt {when}; send \"force\": true to set it anyway")
        raise Refusal(409, msg, [item(msg, "cond_halt", cond_halt, round(worst, 6), "dimensionless",
                                      t=t_halt if t_halt is not None else t_now)])

    def _cond_along(self, run_id: str, record: dict) -> tuple[np.ndarray, np.ndarray]:
        """cond(D) of the running trajectory at every control period, with the payload in force
        (`control_core.safety.offline.cond_along`, computed once per run)."""
        payload = self.loop.payload
        cached = self._cond_cache
        if cached is not None and cached[0] == run_id and cached[1] == payload.weight:
            return cached[2], cached[3]
        traj = parse_document(record["document"])
        dt = 1.0 / self.cfg.control.rate_hz
        check_poses(self.cfg, traj, dt)
        with self.gate.slot(False):
            times, cond = cond_along(self.cfg, self.geom, traj, payload, dt)
        self._cond_cache = (run_id, payload.weight, times, cond)
        return times, cond

    def motion_start_pose(self) -> np.ndarray:
        """Where a new motion starts: the reference of the motion under way, else the estimated pose."""
        snap = self.loop.snapshot()
        pose = snap.get("pose_cmd") if snap.get("state") in MOTION_STATES and snap.get("pose_cmd") else snap["pose"]
        return pose_from_dict(pose)

    def check_motion(self, target: np.ndarray, speed_scale: float) -> dict:
        """The off-line safety report (`control_core.safety.offline.check_motion`) of the path the
        generator takes from where a new motion starts to ``target`` (cm, rad) at ``speed_scale``,
        with the payload and halt threshold in force. ValueError for a target it cannot aim at."""
        dt = 1.0 / self.cfg.control.rate_hz
        try:
            with self.gate.slot(False):  # the same bound on concurrent checks as every other check
                return check_motion(self.cfg, self.geom, self.motion_start_pose(), target, speed_scale,
                                    self.loop.payload, dt, self.loop.thresholds()["cond_halt"], self.link_model)
        except MotionError as exc:
            raise ValueError(str(exc)) from None

    def default_tau(self, traj) -> float:
        """τ of (49) for a trajectory with the payload and the calibration in force (docs/API.md,
        POST /api/runs), s."""
        from control_core.runtime.loop import default_tau
        return float(default_tau(self.cfg, self.geom, traj, self.loop.payload, self.link_model))
