"""The paper's two experiments, run in the simulator faster than real time (docs/SPEC.md section 11).

Both use the unbalanced payload (150 kgf point mass at P_1 on the 150 kgf platform) and are run
once with the constant gain k* = 1.8 V/cm and once with the computed-force gain (46) with τ from
(49) (0.1628 s for Experiment 1, 0.1621 s for Experiment 2). The analysis follows the paper:
link spread (longest minus shortest ξ_i), the ideal response (47), the pose solved off-line by
full forward kinematics from the logged link lengths, and tracking errors. Plotting lives
elsewhere (server/api/figures.py): this module is numbers only.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .config import Config
from .hardware.interface import Driver
from .hardware.registry import build_driver, simulator_url
from .errors import ControlCoreError
from .model.kinematics import Geometry, forward_kinematics
from .runtime.loop import LOG_COLUMNS, POSE_NAMES, ControlLoop, CycleRecord, RunSpec, default_tau
from .model.statics import Payload, unbalanced_payload
from .planning.trajectory import Trajectory, preset

CONTROLLERS = ("constant", "computed_force")

#: The paper's hardware figures, for comparison in the report.
PAPER = {
    1: {"spread_constant_cm": 2.393, "spread_computed_force_cm": 0.952, "tau_s": 0.1629},
    2: {"tau_s": 0.1621},
}


@dataclass
class ControllerRun:
    """One controller's run: the loop's records, the simulator's truth, and the derived series."""

    controller: str
    records: list[CycleRecord]
    truth: list[dict]
    tau: float | None
    gain: float
    metrics: dict
    status: str
    halt_reason: str | None

    def running(self) -> list[int]:
        return [i for i, r in enumerate(self.records) if r.state == "running"]


def ideal_response(r: np.ndarray, xi0: np.ndarray, tau: float, dt: float) -> np.ndarray:
    """The ideal first-order system (47), ξ̇ = (r − ξ)/τ, as realised by the sampled loop.

    With u held over each period and the model (43)/(44) the closed loop is exactly
    ξ_{n+1} = ξ_n + (Δt/τ)(r_n − ξ_n) (the link speed is constant within a period), so this is
    the discrete equivalent of (47) that a perfect computed-force loop follows.
    r : shape (N, 6) cm, xi0 : shape (6,) cm. Returns shape (N, 6) cm.
    """
    out = np.empty_like(r)
    xi = np.array(xi0, dtype=float)
    a = dt / tau
    for n in range(r.shape[0]):
        out[n] = xi
        xi = xi + a * (r[n] - xi)
    return out


def ideal_response_continuous(times: np.ndarray, r: np.ndarray, xi0: float, tau: float) -> np.ndarray:
    """The continuous solution of (47) for a reference sampled at `times` (linear between samples)."""
    out = np.empty(len(times))
    xi = float(xi0)
    out[0] = xi
    for n in range(1, len(times)):
        h = times[n] - times[n - 1]
        steps = 10
        for s in range(steps):
            rr = r[n - 1] + (r[n] - r[n - 1]) * (s + 0.5) / steps
            xi += (h / steps) * (rr - xi) / tau
        out[n] = xi
    return out


def fk_poses(geom: Geometry, xi: np.ndarray, guess: np.ndarray, retracted: float) -> np.ndarray:
    """Poses solved off-line by full FK from logged displacements ξ (N, 6) cm, as the paper's
    Figs. 9-12; each solve warm-started from the previous pose (a failed solve repeats it)."""
    out = np.empty((len(xi), 6))
    for n in range(len(xi)):
        try:
            guess = forward_kinematics(geom, xi[n] + retracted, guess=guess).pose
        except ControlCoreError:
            pass
        out[n] = guess
    return out


def run_controller(cfg: Config, traj: Trajectory, payload: Payload, controller: str, plant: str,
                   seed: int | None = None, tau: float | None = None, gain: float | None = None,
                   max_seconds: float = 120.0, driver: Driver | None = None,
                   truth_of: Callable[[], dict] | None = None, link_model=None,
                   calibration_id: str | None = None) -> ControllerRun:
    """Run one controller from rest at the trajectory's first pose, cycle after cycle as fast as
    the driver answers.

    driver : default the simulator ``sim:<plant>`` of the driver registry, carrying `payload`
        and started at the trajectory's first pose; a given driver must have its platform there.
    truth_of : the platform's true state per cycle (default ``driver.truth``), for the analysis.
    link_model, calibration_id : the calibration in force (docs/SPEC.md section 12b; None: nominal).
    """
    if driver is None:
        driver = build_driver(simulator_url(plant, seed), cfg, payload=payload, initial_pose=traj.pose_at(0.0))
    truth_fn = driver.truth if truth_of is None else truth_of
    records: list[CycleRecord] = []
    truth: list[dict] = []

    def sink(rec: CycleRecord) -> None:
        records.append(rec)
        truth.append(truth_fn())

    loop = ControlLoop(cfg, driver, payload, record_sink=sink)
    if link_model is not None:
        loop.set_calibration(link_model.values(), calibration_id or "calibration")
    loop.step()  # one cycle at rest: the pose estimate from full FK
    gain = cfg.control.k_star if gain is None else gain
    run_id = f"experiment-{controller}"
    loop.start_run(RunSpec(run_id=run_id, trajectory=traj, controller=controller, gain=gain, tau=tau,
                           calibration_id=loop.calibration_id))
    for _ in range(int(max_seconds / loop.dt)):
        loop.step()
        if loop.state in ("done", "halted"):
            break
    metrics = loop.run_metrics(run_id) or {}
    return ControllerRun(controller=controller, records=records, truth=truth, tau=metrics.get("tau"),
                         gain=gain, metrics=metrics, status=loop.state, halt_reason=loop.halt_reason)


def analyse(cfg: Config, geom: Geometry, traj: Trajectory, run: ControllerRun, tau_ideal: float) -> dict:
    """The paper's figures of merit for one run (running phase only).

    spread_max_cm : max over time of (max ξ_i − min ξ_i), cm.
    max_abs_error : per pose variable (cm, deg), commanded minus the pose solved off-line by full
        FK from the logged link lengths (as the paper's Figs. 9-12).
    static_dynamic_force_diff_max_pct : max over time and links of |f_dyn − f_static| divided by
        the largest |f_static| of that instant, of the simulated plant's true forces, %.
    ideal_deviation_max_cm : max |ξ_i − ξ_ideal| against the sampled ideal system (47).
    """
    idx = run.running()
    if not idx:
        return {"status": run.status, "halt_reason": run.halt_reason, "spread_max_cm": None}
    recs = [run.records[i] for i in idx]
    xi = np.array([r.xi for r in recs])
    rr = np.array([r.r for r in recs])
    u = np.array([r.u for r in recs])
    cmd = np.array([r.pose_cmd for r in recs])
    poses = fk_poses(geom, xi, cmd[0], cfg.links.retracted_length_cm)
    err = cmd - poses
    err[:, 3:] = np.degrees(err[:, 3:])
    spread = xi.max(axis=1) - xi.min(axis=1)
    st = np.array([run.truth[i]["static_forces"] for i in idx])
    dy = np.array([run.truth[i]["dynamic_forces"] for i in idx])
    # Relative to the largest static link force of the same instant: a link whose static force
    # crosses zero would otherwise make any difference an "infinite" percentage.
    denom = np.maximum(np.abs(st).max(axis=1, keepdims=True), 1e-9)
    diff_pct = float(np.max(np.abs(dy - st) / denom) * 100.0)
    diff_kgf = float(np.max(np.abs(dy - st)))
    dt = 1.0 / cfg.control.rate_hz
    ideal = ideal_response(rr, xi[0], tau_ideal, dt)
    return {
        "status": run.status,
        "halt_reason": run.halt_reason,
        "tau_s": run.tau,
        "gain_v_per_cm": run.gain if run.controller == "constant" else None,
        "spread_max_cm": float(spread.max()),
        "t_spread_max_s": float(recs[int(np.argmax(spread))].t),
        "max_abs_error": {name: float(np.max(np.abs(err[:, j]))) for j, name in enumerate(POSE_NAMES)},
        "max_abs_link_error_cm": float(np.max(np.abs(rr - xi))),
        "ideal_deviation_max_cm": float(np.max(np.abs(xi - ideal))),
        "static_dynamic_force_diff_max_pct": diff_pct,
        "static_dynamic_force_diff_max_kgf": diff_kgf,
        "u_max_abs_v": float(np.max(np.abs(u))),
        "cond_max": float(max(r.cond for r in recs)),
        "cycles": len(recs),
        "fastest_link": int(np.argmax(xi.mean(axis=0))) + 1,
        "slowest_link": int(np.argmin(xi.mean(axis=0))) + 1,
        "largest_compression_link": int(np.argmin(np.array([r.f for r in recs]).min(axis=0))) + 1,
    }


def commanded_force_difference(cfg: Config, traj: Trajectory, payload: Payload) -> float:
    """The paper's comparison of static and dynamic link forces along the commanded motion, %.

    Inverse dynamics of the realistic plant's rigid bodies along the trajectory sampled at the
    control period (plant.trajectory_link_forces), relative to the largest static force of each
    instant. Samples within two periods of a breakpoint of the piecewise-linear command are left
    out: there the commanded velocity steps, an infinite acceleration no real motion has.
    Paper: at most 1e-5 % (Experiment 1) and 0.1 % (Experiment 2).
    """
    from .hardware.sim.plant import trajectory_link_forces

    dt = 1.0 / cfg.control.rate_hz
    times, poses = traj.sampled(dt)
    f_s, f_d = trajectory_link_forces(cfg, payload, times, poses)
    near_kink = np.min(np.abs(times[:, None] - traj.t[None, :]), axis=1) <= 2 * dt + 1e-9
    keep = ~near_kink
    if not np.any(keep):
        return float("nan")
    rel = np.abs(f_d - f_s)[keep].max(axis=1) / np.abs(f_s[keep]).max(axis=1)
    return float(rel.max() * 100.0)


@dataclass
class ExperimentResult:
    number: int
    plant: str
    trajectory: Trajectory
    payload: Payload
    tau: float
    runs: dict[str, ControllerRun]
    report: dict


def run_experiment(cfg: Config, number: int, plant: str = "realistic", seed: int | None = None,
                   calibration: str | None = None, calibrated_gain: bool = True) -> ExperimentResult:
    """Run the paper's Experiment `number` (1 or 2) with both controllers; return logs and report.

    calibration : a calibration document file (docs/SPEC.md section 12b). With plant
        "calibrated" the simulated plant has its model; with ``calibrated_gain`` it is also in
        force for the controllers (the calibrated computed-force gain and τ), on any plant.
    """
    if number not in (1, 2):
        raise ValueError(f"experiment must be 1 or 2, got {number!r}")
    geom = Geometry.from_config(cfg)
    traj = preset(f"experiment{number}")
    payload = unbalanced_payload(geom)
    doc = None
    if calibration is not None:
        from .calibration.use import read_document
        doc = read_document(calibration, cfg.actuator)
    model = doc.model(cfg.actuator) if doc is not None and calibrated_gain else None
    tau = default_tau(cfg, geom, traj, payload, model)
    runs = {}
    results = {}
    for controller in CONTROLLERS:
        driver = None
        if plant == "calibrated":
            driver = build_driver(simulator_url(plant, seed, calibration), cfg, payload=payload,
                                  initial_pose=traj.pose_at(0.0))
        run = run_controller(cfg, traj, payload, controller, plant, seed=seed,
                             tau=tau if controller == "computed_force" else None, driver=driver,
                             link_model=model, calibration_id=None if model is None else doc.id)
        runs[controller] = run
        results[controller] = analyse(cfg, geom, traj, run, tau)
    report = {
        "experiment": number,
        "plant": plant,
        "seed": cfg.plant.seed if seed is None else seed,
        "calibration": None if model is None else doc.id,
        "payload": payload.to_document(),
        "trajectory": traj.name,
        "tau_s": tau,
        "k_star_v_per_cm": cfg.control.k_star,
        "controllers": results,
        "paper": PAPER[number],
    }
    report["static_dynamic_force_diff_commanded_pct"] = commanded_force_difference(cfg, traj, payload)
    c, f = results["constant"].get("spread_max_cm"), results["computed_force"].get("spread_max_cm")
    if c and f is not None:
        report["spread_ratio_computed_over_constant"] = f / c
    return ExperimentResult(number, plant, traj, payload, tau, runs, report)


def log_rows(run: ControllerRun) -> list[tuple]:
    """The run's log.csv rows (LOG_COLUMNS order)."""
    return [r.row for r in run.records]


__all__ = ["run_experiment", "run_controller", "analyse", "ideal_response", "ideal_response_continuous",
           "log_rows", "LOG_COLUMNS", "ExperimentResult", "ControllerRun", "PAPER"]
