"""PNG figures of an experiment, in the manner of the paper's Figs. 7-12 (matplotlib, Agg)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from control_core.paper_experiments import ExperimentResult, fk_poses, ideal_response_continuous  # noqa: E402
from control_core.model.kinematics import Geometry  # noqa: E402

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


def _save(fig, path: Path, dpi: int = 110) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _link_responses(result: ExperimentResult, out: Path) -> Path:
    """Fig. 7: reference, ideal system, fastest and slowest links per controller. Below: for
    Experiment 1 (every link has the same command) the spread max − min ξ_i; for Experiment 2
    (each link its own command) each link's error against its own ideal response (47), the
    spread there would measure the commanded geometry, not the tracking."""
    n = result.number
    fig, (ax, ax_low) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    ref_drawn = False
    for ctrl, run in result.runs.items():
        t, xi, r, _, _ = _series(run)
        if len(t) == 0:
            continue
        if not ref_drawn:
            ax.plot(t, r[:, 0], ":", color="k", label="reference r_i (link 1)")
            ideal = ideal_response_continuous(t, r[:, 0], xi[0, 0], result.tau)
            ax.plot(t[::15], ideal[::15], "o", mfc="none", color="k", label=f"ideal system (47), τ = {result.tau:.4f} s")
            ref_drawn = True
        mean = xi.mean(axis=0)
        fast, slow = int(np.argmax(mean)), int(np.argmin(mean))
        ax.plot(t, xi[:, fast], **STYLES[ctrl], label=f"{LABELS[ctrl]}: fastest link {fast + 1}")
        ax.plot(t, xi[:, slow], **STYLES[ctrl], alpha=0.6, label=f"{LABELS[ctrl]}: slowest link {slow + 1}")
        if n == 1:
            spread = xi.max(axis=1) - xi.min(axis=1)
            ax_low.plot(t, spread, **STYLES[ctrl], label=f"{LABELS[ctrl]}: max {spread.max():.3f} cm")
        else:
            ideal = np.stack([ideal_response_continuous(t, r[:, i], xi[0, i], result.tau) for i in range(6)], axis=1)
            err = np.abs(xi - ideal).max(axis=1)
            ax_low.plot(t, err, **STYLES[ctrl], label=f"{LABELS[ctrl]}: max {err.max():.3f} cm")
    ax_low.set_xlabel("t (s)")
    ax_low.set_ylabel("spread max−min ξ_i (cm)" if n == 1 else "max_i |ξ_i − ideal (47)| (cm)")
    ax_low.grid(True, alpha=0.3)
    ax_low.legend(fontsize=8)
    ax.set_ylabel("ξ_i (cm)")
    ax.set_title(f"Experiment {n} ({result.plant} plant): link responses (cf. paper Fig. 7)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out / "fig_link_responses.png")


def _control_signal(result: ExperimentResult, out: Path) -> Path:
    """Fig. 8: the control signal of link 6."""
    fig, ax = plt.subplots(figsize=(8, 4))
    for ctrl, run in result.runs.items():
        t, _, _, u, _ = _series(run)
        if len(t):
            ax.plot(t, u[:, 5], **STYLES[ctrl], label=LABELS[ctrl])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("u_6 (V)")
    ax.set_title(f"Experiment {result.number}: control signal of link 6 (cf. paper Fig. 8)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return _save(fig, out / "fig_control_link6.png")


def _pose_errors(result: ExperimentResult, geom: Geometry, retracted: float, out: Path) -> Path:
    """Figs. 9-12: pose trajectories (full FK off-line of the logged lengths) and tracking errors."""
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
    fig.suptitle(f"Experiment {result.number}: pose trajectories and tracking errors (cf. paper Figs. 9-12)")
    return _save(fig, out / "fig_pose_errors.png", dpi=100)


def write_figures(result: ExperimentResult, cfg, out: Path) -> list[Path]:
    """Write the figures to `out`; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    geom = Geometry.from_config(cfg)
    return [_link_responses(result, out), _control_signal(result, out),
            _pose_errors(result, geom, cfg.links.retracted_length_cm, out)]
