"""A closed loop per link on the link model of docs/SPEC.md section 12b, for tests of the
identification without a console: u = k·(r − ξ_measured) at the loop's rate, saturated, held
over each period; the spool lag exact for a held input; the speed law integrated on a finer
grid; the LVDT quantised like the realistic plant's (0.2 V/cm, 12-bit over ±10 V) with noise.
The reference r(t) is a trajectory's link displacements; the force f that of its poses
(static, with a payload) plus a small dynamic term the log does not see."""
from __future__ import annotations

import math

import numpy as np

from control_core.config import Config
from control_core.model.kinematics import Geometry
from control_core.model.link_model import LinkModel
from control_core.model.geometry import StaticsModel
from control_core.model.statics import Payload, static_forces_batch

#: The ranges of a real platform's values (c± ±15 %, F_c 10-30 kgf, d 0.2-0.5 V,
#: |u0| <= 0.1 V, p_s 10.5-12 kgf/cm²).
RANGES = {"c": (0.85, 1.15), "coulomb": (10.0, 30.0), "deadband": (0.2, 0.5), "offset": (-0.1, 0.1),
          "p_s": (10.5, 12.0)}


def hidden_model(cfg: Config, seed: int, valve_lag_s: float = 0.01, viscous: float = 0.5) -> LinkModel:
    """A link model drawn in RANGES (seeded)."""
    rng = np.random.default_rng(seed)
    c = cfg.actuator.c_w
    return LinkModel(
        a1_cm2=cfg.actuator.a1_cm2, a2_cm2=cfg.actuator.a2_cm2,
        c_push=c * rng.uniform(*RANGES["c"], 6), c_pull=c * rng.uniform(*RANGES["c"], 6),
        coulomb_kgf=rng.uniform(*RANGES["coulomb"], 6), viscous_kgf_s_cm=np.full(6, viscous),
        deadband_v=rng.uniform(*RANGES["deadband"], 6), null_offset_v=rng.uniform(*RANGES["offset"], 6),
        p_s=float(rng.uniform(*RANGES["p_s"])), valve_lag_s=valve_lag_s, u_max_v=cfg.actuator.u_max_v)


def run_closed_loop(cfg: Config, geom: Geometry, traj, model: LinkModel, payload: Payload | None = None,
                    gain: float | None = None, seed: int = 0, substeps: int = 5) -> str:
    """The log (CSV text, columns t, xi1..6, u1..6, f1..6) of `traj` followed under constant gain."""
    dt = 1.0 / cfg.control.rate_hz
    gain = cfg.control.k_star if gain is None else gain
    times, poses = traj.sampled(dt)
    r = traj.reference_displacements(geom, cfg, dt)[1]
    f = static_forces_batch(StaticsModel.build(cfg, geom, payload or Payload()), poses).f_p
    rng = np.random.default_rng(seed + 1000)
    lsb = 2 * 10.0 / 2 ** 12
    xi = r[0].copy()
    spool = np.zeros(6)
    a = math.exp(-dt / substeps / model.valve_lag_s) if model.valve_lag_s > 0 else 0.0
    rows = []
    for k in range(len(times)):
        volts = 0.2 * xi + rng.normal(0.0, 0.002, 6)
        measured = np.round(volts / lsb) * lsb / 0.2
        u = np.clip(gain * (r[k] - measured), -model.u_max_v, model.u_max_v)
        rows.append([times[k], *measured, *u, *f[k]])
        w = model.deadband(u)
        f_true = f[k] + 2.0 * np.sin(0.7 * times[k] + np.arange(6))
        for _ in range(substeps):
            spool = w + (spool - w) * a
            speed, _m = model.speed(spool, f_true)
            xi = xi + speed * dt / substeps
    head = "t," + ",".join(f"xi{i}" for i in range(1, 7)) + "," + ",".join(f"u{i}" for i in range(1, 7)) + "," \
        + ",".join(f"f{i}" for i in range(1, 7))
    return head + "\n" + "\n".join(",".join(f"{v:.6g}" for v in row) for row in rows) + "\n"
