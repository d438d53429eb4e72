"""Benchmark: the online generator and the envelope check, per control cycle.

    python bench/bench_motion.py [--cycles N]

One cycle of streaming as the loop runs it: a new target every 2nd cycle (a 50 Hz stream into the
100 Hz loop; a sum of sines in all six DOF), one ruckig update (MotionGenerator.step), then the
envelope on the generated pose (inverse kinematics, statics and cond(D), load margins, valve
speed). Prints median and p99 of each part and of both together against the 50 µs median target,
with the load average. The rest of the cycle is bench_step.py.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from control_core.config import load_config  # noqa: E402
from control_core.model.kinematics import Geometry  # noqa: E402
from control_core.planning.generator import Envelope, MotionGenerator, MotionLimits  # noqa: E402
from control_core.model.statics import StaticsModel, unbalanced_payload  # noqa: E402

TARGET_MEDIAN_US = 50.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=20000)
    args = ap.parse_args()
    cfg = load_config()
    geom = Geometry.from_config(cfg)
    dt = 1.0 / cfg.control.rate_hz
    statics = StaticsModel.build(cfg, geom, unbalanced_payload(geom))
    gen = MotionGenerator(MotionLimits.from_config(cfg), dt)
    env = Envelope(cfg, geom, statics, dt)
    neutral = np.array(cfg.motion.neutral_pose, float)
    neutral[3:] = np.radians(neutral[3:])
    gen.reset(neutral)
    amp = np.array([3.0, 3.0, 4.0, math.radians(3), math.radians(3), math.radians(3)])
    freq = np.array([0.21, 0.17, 0.13, 0.19, 0.23, 0.11])
    t_gen, t_env, t_both = [], [], []
    lengths = None
    refused = 0
    for k in range(args.cycles):
        t = k * dt
        if k % 2 == 0:
            gen.set_target(neutral + amp * np.sin(2 * math.pi * freq * t))
        t0 = time.perf_counter()
        step = gen.step()
        t1 = time.perf_counter()
        verdict, new_lengths = env.check(step.pose, lengths)
        t2 = time.perf_counter()
        refused += not verdict.ok
        lengths = new_lengths
        t_gen.append((t1 - t0) * 1e6)
        t_env.append((t2 - t1) * 1e6)
        t_both.append((t2 - t0) * 1e6)
    load = os.getloadavg()
    print(f"generator + envelope, {args.cycles} cycles of a 6-DOF sum-of-sines stream; "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {refused} poses refused")
    for name, v in (("ruckig step", t_gen), ("envelope check", t_env), ("both", t_both)):
        print(f"  {name:15s} median {statistics.median(v):6.1f} µs  p99 {np.percentile(v, 99):6.1f} µs")
    med = statistics.median(t_both)
    print(f"  target: median <= {TARGET_MEDIAN_US:.0f} µs (ratio {med / TARGET_MEDIAN_US:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
