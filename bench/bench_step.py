"""Benchmark: the step the loop really runs each period, the plant excluded.

    python bench/bench_step.py [--runs N] [--plant realistic|ideal] [--controller computed_force|constant]

`ControlLoop.step()` as the loop schedules it — sensor checks, the state machine, the pose
estimator, statics and cond(D), the on-line rules, the controller, saturation, the cycle record,
run metrics and the record sink the server uses (a queue) — over whole runs of the paper's
Experiment 1 (initial test, homing, running, done) with the unbalanced payload. The time spent
inside the driver's read()/write()/safe() (the simulated plant) is measured separately and
subtracted per cycle, so the figure is the console's own work in one cycle.

Prints median, p90, p99 and max per cycle against the targets (median <= 100 µs, p99 <= 250 µs),
the same split by state, and the load average. The math-only figure is bench_cycle.py.
"""
from __future__ import annotations

import argparse
import os
import queue
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from control_core.config import load_config  # noqa: E402
from control_core.drivers.simulator import SimulatorDriver  # noqa: E402
from control_core.loop import ControlLoop, RunSpec  # noqa: E402
from control_core.kinematics import Geometry  # noqa: E402
from control_core.statics import unbalanced_payload  # noqa: E402
from control_core.trajectory import parse_document  # noqa: E402

TARGET_MEDIAN_US = 100.0
TARGET_P99_US = 250.0


class TimedDriver:
    """Wraps a driver and adds up the wall time spent inside it during one step."""

    def __init__(self, inner):
        self.inner = inner
        self.mode = inner.mode
        self.paces_cycle = inner.paces_cycle
        self.spent = 0.0

    def _timed(self, fn, *args):
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            self.spent += time.perf_counter() - t0

    def read(self):
        return self._timed(self.inner.read)

    def write(self, u):
        return self._timed(self.inner.write, u)

    def safe(self):
        return self._timed(self.inner.safe)

    def close(self):
        self.inner.close()

    def truth(self):
        return self.inner.truth()

    def __getattr__(self, name):
        return getattr(self.inner, name)


def pct(values: list[float], p: float) -> float:
    return float(np.percentile(values, p)) if values else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="whole Experiment 1 runs (about 30 s each at 100 Hz)")
    ap.add_argument("--plant", default="realistic", choices=("realistic", "ideal"))
    ap.add_argument("--controller", default="computed_force", choices=("computed_force", "constant"))
    args = ap.parse_args()

    cfg = load_config()
    payload = unbalanced_payload(Geometry.from_config(cfg))
    traj = parse_document({"preset": "experiment1"})
    driver = TimedDriver(SimulatorDriver(cfg, plant=args.plant, payload=payload,
                                         initial_pose=traj.pose_at(0.0), seed=1))
    sink = queue.SimpleQueue()
    loop = ControlLoop(cfg, driver, payload, record_sink=lambda rec: sink.put(rec))
    per_state: dict[str, list[float]] = defaultdict(list)
    every: list[float] = []
    for n in range(args.runs):
        loop.step()
        loop.start_run(RunSpec(run_id=f"bench-{n}", trajectory=traj, controller=args.controller))
        for _ in range(int(120 / loop.dt)):
            driver.spent = 0.0
            t0 = time.perf_counter()
            rec = loop.step()
            us = (time.perf_counter() - t0 - driver.spent) * 1e6
            every.append(us)
            per_state[rec.state].append(us)
            while not sink.empty():
                sink.get_nowait()
            if loop.state in ("done", "halted"):
                break
        if loop.state == "halted":
            print(f"run {n} halted: {loop.halt_reason}")
            return 1
    load = os.getloadavg()
    med, p99 = statistics.median(every), pct(every, 99)
    print(f"loop step (plant excluded), {args.plant} plant, {args.controller}, {len(every)} cycles "
          f"over {args.runs} Experiment 1 runs; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(f"  median {med:7.1f} µs  p90 {pct(every, 90):7.1f} µs  p99 {p99:7.1f} µs  max {max(every):7.1f} µs")
    print(f"  targets: median <= {TARGET_MEDIAN_US:.0f} µs (ratio {med / TARGET_MEDIAN_US:.2f}), "
          f"p99 <= {TARGET_P99_US:.0f} µs (ratio {p99 / TARGET_P99_US:.2f})")
    for state, values in per_state.items():
        print(f"  {state:13s} {len(values):6d} cycles  median {statistics.median(values):7.1f} µs  "
              f"p99 {pct(values, 99):7.1f} µs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
