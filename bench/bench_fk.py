"""Benchmark: full forward kinematics (Newton-Raphson on (7)), per solve (speed).

    python bench/bench_fk.py [--solves N] [--before REV]

Cases (the paper's Experiment 2 (51) sampled at 100 Hz, lengths from inverse kinematics):
  * warm, tracking: each solve starts from the previous cycle's pose, as the loop's "fk" and
    "fusion" orientation sources do (target <= 50 µs median);
  * warm, perturbed: the guess is the true pose plus ±1 cm / ±1° (a cold-ish start);
  * default guess: from the middle of the workspace (the first solve of a session).

Prints median, p90, p99 per solve, the mean number of Newton iterations, the largest pose error
against the true pose, and the ratio to the 50 µs target. With --before REV the same solves are
also timed on control_core as of git revision REV, interleaved, with the before/after ratio.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_cycle import current_modules, revision_modules  # noqa: E402

TARGET_MEDIAN_US = 50.0


def experiment2_poses(n: int, dt: float) -> np.ndarray:
    t = np.arange(n) * dt
    return np.stack([5 * t, 5 * t, np.full(n, 90.0), np.radians(-2.5 * t), np.radians(-5 * t),
                     np.radians(5 * t)], axis=1)


def time_solves(kin, geom, lengths: np.ndarray, guesses, truth: np.ndarray):
    """Per-solve µs, iterations, largest pose error. guesses None: track (previous result)."""
    forward_kinematics = kin.forward_kinematics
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
    parser.add_argument("--before", metavar="REV", help="also time control_core as of this git revision")
    args = parser.parse_args()

    versions = {"now": current_modules()}
    if args.before:
        sha, mods = revision_modules(args.before)
        versions[sha] = mods
    cfg = versions["now"].config.load_config()
    dt = 1.0 / cfg.control.rate_hz
    n_traj = int(round(2.0 / dt)) + 1
    base = experiment2_poses(n_traj, dt)
    reps = max(1, args.solves // n_traj)
    truth = np.concatenate([base] * reps)
    rng = np.random.default_rng(1)
    scale = np.array([1, 1, 1, math.radians(1), math.radians(1), math.radians(1)])
    perturbed = truth + rng.uniform(-1, 1, size=truth.shape) * scale
    setups = {}
    for label, mods in versions.items():
        geom = mods.kinematics.Geometry.from_config(mods.config.load_config())
        lengths = mods.kinematics.inverse_kinematics_batch(geom, truth)
        time_solves(mods.kinematics, geom, lengths[:200], None, truth[:200])  # warm-up
        setups[label] = (mods.kinematics, geom, lengths)

    print(f"full forward kinematics, Experiment 2 (51) at 100 Hz, {len(truth)} solves per case, "
          f"best of {args.repeats}{', interleaved with ' + sha if args.before else ''}")
    medians: dict = {}
    for case, guesses in (("warm, tracking (previous pose)", None),
                          ("warm, perturbed (±1 cm, ±1°)", perturbed),
                          ("default guess [0 0 80 0 0 0]", [None] * len(truth))):
        best: dict = {}
        for _ in range(args.repeats):
            for label, (kin, geom, lengths) in setups.items():
                parts = []
                for k in range(reps):  # tracking restarts at the true start pose each repeat
                    sl = slice(k * n_traj, (k + 1) * n_traj)
                    parts.append(time_solves(kin, geom, lengths[sl], None if guesses is None else guesses[sl],
                                             truth[sl]))
                us = np.concatenate([p[0] for p in parts])
                its = np.concatenate([p[1] for p in parts])
                worst = max(p[2] for p in parts)
                if label not in best or np.median(us) < np.median(best[label][0]):
                    best[label] = (us, its, worst)
        for label, (us, its, worst) in best.items():
            medians[(case, label)] = float(np.median(us))
            name = case if label == "now" else f"  at {label} (before)"
            print(f"{name:34s} median {np.median(us):6.1f} µs   p90 {np.percentile(us, 90):6.1f}   "
                  f"p99 {np.percentile(us, 99):6.1f}   iterations {its.mean():.2f}   max pose error {worst:.1e}")
    warm = medians[("warm, tracking (previous pose)", "now")]
    perturbed_now = medians[("warm, perturbed (±1 cm, ±1°)", "now")]
    print(f"warm-started median {warm:.1f} µs vs target {TARGET_MEDIAN_US:.0f} µs: "
          f"{'MET' if warm <= TARGET_MEDIAN_US else 'MISSED'} (ratio {warm / TARGET_MEDIAN_US:.2f}); "
          f"perturbed {perturbed_now / TARGET_MEDIAN_US:.2f}x target")
    if args.before:
        old = medians[("warm, tracking (previous pose)", sha)]
        print(f"before/after ({sha} → working tree), warm tracking median: {old:.1f} → {warm:.1f} µs "
              f"({old / warm:.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
