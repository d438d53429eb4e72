"""Benchmark: full forward kinematics (Newton-Raphson on (7)), per solve (issue 2, "Speed").

    python bench/bench_fk.py [--solves N]

Cases (the paper's Experiment 2 (51) sampled at 100 Hz, lengths from inverse kinematics):
  * warm, tracking: each solve starts from the previous cycle's pose, as the loop's "fk" and
    "fusion" orientation sources do (the target of issue 2: <= 50 µs median);
  * warm, perturbed: the guess is the true pose plus ±1 cm / ±1° (a cold-ish start);
  * default guess: from the middle of the workspace (the first solve of a session).

Prints median, p90, p99 per solve, the mean number of Newton iterations, the largest pose error
against the true pose, and the ratio to the 50 µs target.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from control_core.config import load_config  # noqa: E402
from control_core.kinematics import Geometry, forward_kinematics, inverse_kinematics_batch  # noqa: E402

TARGET_MEDIAN_US = 50.0


def experiment2_poses(n: int, dt: float) -> np.ndarray:
    t = np.arange(n) * dt
    return np.stack([5 * t, 5 * t, np.full(n, 90.0), np.radians(-2.5 * t), np.radians(-5 * t),
                     np.radians(5 * t)], axis=1)


def time_solves(geom, lengths: np.ndarray, guesses, truth: np.ndarray):
    clock = time.perf_counter_ns
    times = np.empty(len(lengths))
    iterations = np.empty(len(lengths))
    worst = 0.0
    prev = truth[0].copy()
    for k in range(len(lengths)):
        guess = prev if guesses is None else guesses[k]
        t0 = clock()
        res = forward_kinematics(geom, lengths[k], guess)
        times[k] = clock() - t0
        iterations[k] = res.iterations
        worst = max(worst, float(np.abs(res.pose - truth[k]).max()))
        prev = res.pose
    return times / 1000.0, iterations, worst


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solves", type=int, default=4000, help="solves per case")
    parser.add_argument("--repeats", type=int, default=3, help="repeat and keep the best median (shared machine)")
    args = parser.parse_args()

    cfg = load_config()
    geom = Geometry.from_config(cfg)
    dt = 1.0 / cfg.control.rate_hz
    n_traj = int(round(2.0 / dt)) + 1
    base = experiment2_poses(n_traj, dt)
    reps = max(1, args.solves // n_traj)
    truth = np.concatenate([base] * reps)
    lengths = inverse_kinematics_batch(geom, truth)
    rng = np.random.default_rng(1)
    scale = np.array([1, 1, 1, math.radians(1), math.radians(1), math.radians(1)])
    perturbed = truth + rng.uniform(-1, 1, size=truth.shape) * scale

    time_solves(geom, lengths[:200], None, truth[:200])  # warm-up
    print(f"full forward kinematics, Experiment 2 (51) at 100 Hz, {len(truth)} solves per case, "
          f"best of {args.repeats}")
    medians = {}
    for name, guesses in (("warm, tracking (previous pose)", None),
                          ("warm, perturbed (±1 cm, ±1°)", perturbed),
                          ("default guess [0 0 80 0 0 0]", [None] * len(truth))):
        best = None
        for _ in range(args.repeats):
            if guesses is None:
                # Tracking restarts at each repeat of the trajectory from the true start pose.
                out = [time_solves(geom, lengths[k * n_traj:(k + 1) * n_traj], None, truth[k * n_traj:(k + 1) * n_traj])
                       for k in range(reps)]
                us = np.concatenate([o[0] for o in out])
                its = np.concatenate([o[1] for o in out])
                worst = max(o[2] for o in out)
            else:
                us, its, worst = time_solves(geom, lengths, guesses, truth)
            if best is None or np.median(us) < np.median(best[0]):
                best = (us, its, worst)
        us, its, worst = best
        medians[name] = float(np.median(us))
        print(f"{name:34s} median {np.median(us):6.1f} µs   p90 {np.percentile(us, 90):6.1f}   "
              f"p99 {np.percentile(us, 99):6.1f}   iterations {its.mean():.2f}   max pose error {worst:.1e}")
    warm = medians["warm, tracking (previous pose)"]
    print(f"warm-started median {warm:.1f} µs vs target {TARGET_MEDIAN_US:.0f} µs: "
          f"{'MET' if warm <= TARGET_MEDIAN_US else 'MISSED'} (ratio {warm / TARGET_MEDIAN_US:.2f}); "
          f"perturbed {medians['warm, perturbed (±1 cm, ±1°)'] / TARGET_MEDIAN_US:.2f}x target")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
