"""Benchmark: the off-line safety check, batched (>= 200,000 poses per second).

A 10-minute trajectory at 100 Hz (60,001 control periods) moving all six pose variables, with the
paper's unbalanced payload (150 kgf at P_1), checked end to end by
control_core.safety.offline.check_trajectory. Also times the parts: the batched force system and the two
ways of computing cond(D) (eigenvalues of DᵀD as used, against np.linalg.cond's SVD), and the
statics module's own batched path for comparison.

    python bench/bench_offline_check.py [--runs N] [--before REV]

Prints the median (and min/max) of N runs and poses per second. With --before REV the end-to-end
check and the statics module's batched path are also timed on control_core as of git revision
REV, interleaved with the current code (both see the same machine load), with the ratio of
medians and the load average.
"""
from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import time
import types
from pathlib import Path

import numpy as np

from control_core.config import load_config
from control_core.model.kinematics import Geometry
from control_core.safety.offline import check_trajectory, cond_2norm, force_systems
from control_core.model.statics import StaticsModel, static_forces_batch, unbalanced_payload
from control_core.planning.trajectory import Trajectory

TARGET_POSES_PER_S = 200_000
BEFORE_MODULES = ("config", "kinematics", "statics", "safety", "trajectory")


def long_trajectory(duration_s: float = 600.0, sample_step_s: float = 0.1) -> Trajectory:
    """A smooth trajectory in the middle of the workspace, samples every 0.1 s (cm, rad)."""
    t = np.arange(0.0, duration_s + 1e-9, sample_step_s)
    q = np.column_stack([
        6 * np.sin(t / 7), 6 * np.sin(t / 11), 90 + 10 * np.sin(t / 13),
        np.radians(6) * np.sin(t / 5), np.radians(5) * np.sin(t / 9), np.radians(5) * np.sin(t / 6)])
    return Trajectory("bench-10min", t, q)


def timed(fn, runs: int) -> list[float]:
    fn()  # warm up
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def line(label: str, seconds: list[float], n: int) -> float:
    med = statistics.median(seconds)
    print(f"{label:<44} median {med * 1e3:8.1f} ms  (min {min(seconds) * 1e3:7.1f}, max {max(seconds) * 1e3:7.1f})"
          f"  {n / med:12,.0f} poses/s")
    return med


def _modules(package: str) -> types.SimpleNamespace:
    return types.SimpleNamespace(**{m: importlib.import_module(f"{package}.{m}") for m in BEFORE_MODULES})


def check_cases(mods) -> tuple:
    """(end-to-end check, statics batch) of the 10-minute trajectory with modules `mods`."""
    cfg = mods.config.load_config()
    geom = mods.kinematics.Geometry.from_config(cfg)
    payload = mods.statics.unbalanced_payload(geom)
    long = long_trajectory()
    traj = mods.trajectory.Trajectory(long.name, long.t, long.poses)
    dt = 1.0 / cfg.control.rate_hz
    poses = traj.sampled(dt)[1]
    model = mods.statics.StaticsModel.build(cfg, geom, payload)
    return (lambda: mods.safety.check_trajectory(cfg, geom, traj, payload, dt=dt),
            lambda: mods.statics.static_forces_batch(model, poses))


def before_after(rev: str, runs: int) -> None:
    """The end-to-end check and the statics batch, old and new interleaved; ratio of medians."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_cycle import revision_modules

    sha, _ = revision_modules(rev)
    cases = {"now": check_cases(_modules("control_core")), sha: check_cases(_modules(f"control_core_{sha}"))}
    times = {(label, k): [] for label in cases for k in range(2)}
    for fns in cases.values():
        for fn in fns:
            fn()  # warm up
    for r in range(runs):
        for label in (("now", sha) if r % 2 == 0 else (sha, "now")):
            for k, fn in enumerate(cases[label]):
                t0 = time.perf_counter()
                fn()
                times[(label, k)].append(time.perf_counter() - t0)
    load = os.getloadavg()[0]
    for k, name in enumerate(("check_trajectory (end to end)", "statics.static_forces_batch")):
        before, after = statistics.median(times[(sha, k)]), statistics.median(times[("now", k)])
        print(f"before/after ({sha} → working tree), {name}: median {before * 1e3:.1f} → {after * 1e3:.1f} ms "
              f"(after/before {after / before:.2f}), {runs} runs each, interleaved; load average {load:.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--before", metavar="REV", help="also time control_core as of this git revision")
    args = parser.parse_args()

    cfg = load_config()
    geom = Geometry.from_config(cfg)
    payload = unbalanced_payload(geom)
    traj = long_trajectory()
    dt = 1.0 / cfg.control.rate_hz
    times, poses = traj.sampled(dt)
    n = times.shape[0]
    report = check_trajectory(cfg, geom, traj, payload, dt=dt)
    print(f"trajectory: {traj.duration:g} s at dt = {dt:g} s -> {n} poses; payload {payload.weight:g} kgf at P_1; "
          f"report ok={report.ok}, cond_max={report.cond_max:.1f}, {len(report.samples)} samples")

    med = line("check_trajectory (end to end)", timed(lambda: check_trajectory(cfg, geom, traj, payload, dt=dt),
                                                       args.runs), n)

    model = StaticsModel.build(cfg, geom, payload)
    chunk = poses[:8192]
    _, D, _, _ = force_systems(model, chunk)
    m = chunk.shape[0]
    line("  force_systems (lengths, D, p), 8192", timed(lambda: force_systems(model, chunk), args.runs), m)
    fast = line("  cond_2norm (eigvalsh of DᵀD), 8192", timed(lambda: cond_2norm(D), args.runs), m)
    svd = line("  np.linalg.cond (SVD), 8192", timed(lambda: np.linalg.cond(D), args.runs), m)
    line("  np.linalg.solve f_P = D⁻¹p, 8192", timed(lambda: np.linalg.solve(D, D[:, :, :1]), args.runs), m)
    ref = line("statics.static_forces_batch (SVD cond)", timed(lambda: static_forces_batch(model, poses), args.runs), n)

    print(f"ratio cond: SVD / eigvalsh = {svd / fast:.2f}x; statics batch / whole check = {ref / med:.2f}x")
    rate = n / med
    print(f"RESULT: {rate:,.0f} poses/s, a 10-minute trajectory at 100 Hz in {med * 1e3:.0f} ms "
          f"(target >= {TARGET_POSES_PER_S:,} poses/s: {'met' if rate >= TARGET_POSES_PER_S else 'NOT met'}); "
          f"load average {os.getloadavg()[0]:.1f}")
    if args.before:
        before_after(args.before, args.runs)


if __name__ == "__main__":
    main()
