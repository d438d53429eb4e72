"""PNG figures of an experiment, in the manner of the paper's Figs. 7-12 (matplotlib, Agg)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from control_core.experiment import ExperimentResult, fk_poses, ideal_response_continuous  # noqa: E402
from control_core.kinematics import Geometry  # noqa: E402

STYLES = {"constant": dict(ls="--", color="tab:orange"), "computed_force": dict(ls="-", color="tab:blue")}
LABELS = {"constant": "constant gain k* = 1.8", "computed_force": "computed-force gain (46)"}
POSE_LABELS = ["x (cm)", "y (cm)", "z (cm)", "α (deg)", "β (deg)", "γ (deg)"]


def _series(run):
    idx = run.running()
    recs = [run.records[i] for i in idx]
    t = np.array([r.t for r in recs])
    xi = np.array([r.xi for r in recs])
    r = np.array([r.r for r in recs])
    u = np.array([rec.u for rec in recs])
    cmd = np.array([rec.pose_cmd for rec in recs])
    return t, xi, r, u, cmd


def write_figures(result: ExperimentResult, cfg, out: Path) -> list[Path]:
    """Write the figures to `out`; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    geom = Geometry.from_config(cfg)
    retracted = cfg.links.retracted_length_cm
    n = result.number
    paths = []

    # Fig. 7: reference, ideal system, fastest and slowest links per controller.
    fig, (ax, ax_spread) = plt.subplots(2, 1, figsize=(8, 7), sharex=True,
                                        gridspec_kw={"height_ratios": [3, 1.3]})
    ref_drawn = False
    for ctrl, run in result.runs.items():
        t, xi, r, _, _ = _series(run)
        if len(t) == 0:
            continue
        if not ref_drawn:
            link = 0
            ax.plot(t, r[:, link], ":", color="k", label="reference r_i (link 1)")
            ideal = ideal_response_continuous(t, r[:, link], xi[0, link], result.tau)
            ax.plot(t[::15], ideal[::15], "o", mfc="none", color="k", label=f"ideal system (47), τ = {result.tau:.4f} s")
            ref_drawn = True
        mean = xi.mean(axis=0)
        fast, slow = int(np.argmax(mean)), int(np.argmin(mean))
        ax.plot(t, xi[:, fast], **STYLES[ctrl], label=f"{LABELS[ctrl]}: fastest link {fast + 1}")
        ax.plot(t, xi[:, slow], **STYLES[ctrl], alpha=0.6, label=f"{LABELS[ctrl]}: slowest link {slow + 1}")
        spread = xi.max(axis=1) - xi.min(axis=1)
        ax_spread.plot(t, spread, **STYLES[ctrl], label=f"{LABELS[ctrl]}: max {spread.max():.3f} cm")
    ax_spread.set_xlabel("t (s)")
    ax_spread.set_ylabel("spread max−min ξ_i (cm)")
    ax_spread.grid(True, alpha=0.3)
    ax_spread.legend(fontsize=8)
    ax.set_ylabel("ξ_i (cm)")
    ax.set_title(f"Experiment {n} ({result.plant} plant): link responses (cf. paper Fig. 7)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    p = out / "fig_link_responses.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    # Fig. 8: control signal of link 6.
    fig, ax = plt.subplots(figsize=(8, 4))
    for ctrl, run in result.runs.items():
        t, _, _, u, _ = _series(run)
        if len(t):
            ax.plot(t, u[:, 5], **STYLES[ctrl], label=LABELS[ctrl])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("u_6 (V)")
    ax.set_title(f"Experiment {n}: control signal of link 6 (cf. paper Fig. 8)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    p = out / "fig_control_link6.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    # Figs. 9-12: pose trajectories (FK off-line from the logged lengths) and tracking errors.
    fig, axes = plt.subplots(6, 2, figsize=(11, 12), sharex=True)
    for ctrl, run in result.runs.items():
        t, xi, _, _, cmd = _series(run)
        if len(t) == 0:
            continue
        poses = fk_poses(geom, xi, cmd[0], retracted)
        err = cmd - poses
        for j in range(6):
            scale = 1.0 if j < 3 else 180.0 / np.pi
            axes[j, 0].plot(t, poses[:, j] * scale, **STYLES[ctrl], label=LABELS[ctrl])
            axes[j, 1].plot(t, err[:, j] * scale, **STYLES[ctrl], label=LABELS[ctrl])
            if ctrl == "computed_force":
                axes[j, 0].plot(t, cmd[:, j] * scale, ":", color="k", label="command")
            axes[j, 0].set_ylabel(POSE_LABELS[j])
    axes[0, 0].set_title("pose (full FK of the logged lengths)")
    axes[0, 1].set_title("tracking error (command − pose)")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    for a in axes.flat:
        a.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Experiment {n}: pose trajectories and tracking errors (cf. paper Figs. 9-12)")
    p = out / "fig_pose_errors.png"
    fig.tight_layout()
    fig.savefig(p, dpi=100)
    plt.close(fig)
    paths.append(p)
    return paths
