"""Experiment 1 before and after a calibration (docs/SPEC.md section 12b, "Before and after"):
on the calibrated simulator (the realistic plant with an identified link model, no spread), the
paper's Experiment 1 (eq. (48), the unbalanced payload) under the constant gain k*, under the
nominal computed-force gain (46) and under the calibrated one, and the spread of each — the
figure of merit of section 10, max over time of (max_i ξ_i − min_i ξ_i), cm.

What the console shows after an identification, computed in the identification's worker
process, never in the control loop.
"""
from __future__ import annotations

from ..config import Config
from ..model.kinematics import Geometry
from ..model.link_model import LinkModel
from ..model.statics import unbalanced_payload

__all__ = ["SPREAD_RUNS", "experiment1_spreads"]

#: The three runs: (name in the result, controller, whether the calibration is in force).
SPREAD_RUNS = (("constant", "constant", False), ("nominal", "computed_force", False),
               ("calibrated", "computed_force", True))


def experiment1_spreads(cfg: Config, model: LinkModel, seed: int = 0) -> dict[str, float | None]:
    """Experiment 1's spread (cm) on the calibrated simulator of `model` (sensor noise of `seed`)
    under each of SPREAD_RUNS, as ``{"constant_cm", "nominal_cm", "calibrated_cm"}``; a run that
    halts gives None for its spread (and its reason under ``"<name>_halted"``)."""
    from ..hardware.sim.driver import SimulatorDriver
    from ..paper_experiments import analyse, run_controller
    from ..planning.trajectory import preset
    from ..runtime.loop import default_tau

    geom = Geometry.from_config(cfg)
    traj = preset("experiment1")
    payload = unbalanced_payload(geom)
    out: dict[str, float | None] = {}
    for name, controller, calibrated in SPREAD_RUNS:
        lm = model if calibrated else None
        driver = SimulatorDriver(cfg, "realistic", payload=payload, initial_pose=traj.pose_at(0.0), seed=seed,
                                 link_model=model)
        tau = default_tau(cfg, geom, traj, payload, lm) if controller == "computed_force" else None
        run = run_controller(cfg, traj, payload, controller, "realistic", driver=driver, tau=tau, link_model=lm,
                             calibration_id="identified" if calibrated else None)
        if run.status != "done":
            out[f"{name}_cm"] = None
            out[f"{name}_halted"] = run.halt_reason
            continue
        out[f"{name}_cm"] = round(float(analyse(cfg, geom, traj, run, tau or 1.0)["spread_max_cm"]), 4)
    return out
