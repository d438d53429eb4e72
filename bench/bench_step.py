"""Benchmark: the step the loop really runs each period, the plant excluded.

    python bench/bench_step.py [--runs N] [--plant realistic|ideal] [--controller computed_force|constant]
                               [--before REV]

`ControlLoop.step()` as the loop schedules it — sensor checks, the state machine, the pose
estimator, statics and cond(D), the on-line rules, the controller, saturation, the cycle record,
run metrics and the record sink the server uses (a queue) — over whole runs of the paper's
Experiment 1 (initial test, homing, running, done) with the unbalanced payload. The time spent
inside the driver's read()/write()/safe() (the simulated plant) is measured separately and
subtracted per cycle, so the figure is the console's own work in one cycle.

Prints median, p90, p99 and max per cycle against the targets (median <= 100 µs, p99 <= 250 µs),
the thread's CPU time per cycle beside the wall time (it leaves out preemption by other
processes), the same split by state, and the load average. With --before REV the same runs are
also made with control_core as of git revision REV (imported from `git archive`), run for run
interleaved with the working tree so that both see the same machine load, and the before/after
ratios are printed. The math-only figure is bench_cycle.py.
"""
from __future__ import annotations

import argparse
import os
import queue
import types
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

TARGET_MEDIAN_US = 100.0
TARGET_P99_US = 250.0


class TimedDriver:
    """Wraps a driver and adds up the wall time spent inside it during one step."""

    def __init__(self, inner):
        self.inner = inner
        self.mode = inner.mode
        self.paces_cycle = inner.paces_cycle
        self.spent = 0.0
        self.spent_cpu = 0.0

    def _timed(self, fn, *args):
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            return fn(*args)
        finally:
            self.spent += time.perf_counter() - t0
            self.spent_cpu += time.thread_time() - c0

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


def current_modules() -> types.SimpleNamespace:
    return _modules("control_core")


def _modules(package: str) -> types.SimpleNamespace:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_cycle import package_modules

    return package_modules(package, {
        "config": ("config",), "simulator": ("hardware.sim.driver", "drivers.simulator"),
        "loop": ("runtime.loop", "loop"), "kinematics": ("model.kinematics", "kinematics"),
        "statics": ("model.statics", "statics"), "trajectory": ("planning.trajectory", "trajectory")})


def revision_modules(rev: str) -> tuple[str, types.SimpleNamespace]:
    """control_core as of git revision `rev`, imported beside the current one as package
    control_core_<sha> (see bench_cycle.revision_modules). Returns (short sha, modules)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_cycle import revision_modules as extract

    sha, _ = extract(rev)
    return sha, _modules(f"control_core_{sha}")


class Variant:
    """One loop (one set of control_core modules) on its own simulator, and its samples."""

    def __init__(self, mods, plant: str, controller: str):
        cfg = mods.config.load_config()
        payload = mods.statics.unbalanced_payload(mods.kinematics.Geometry.from_config(cfg))
        self.mods, self.controller = mods, controller
        self.traj = mods.trajectory.parse_document({"preset": "experiment1"})
        self.driver = TimedDriver(mods.simulator.SimulatorDriver(cfg, plant=plant, payload=payload,
                                                                 initial_pose=self.traj.pose_at(0.0), seed=1))
        self.sink = queue.SimpleQueue()
        self.loop = mods.loop.ControlLoop(cfg, self.driver, payload, record_sink=self.sink.put)
        self.per_state: dict[str, list[float]] = defaultdict(list)
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self.runs = 0

    def run(self) -> str | None:
        """One whole Experiment 1 run; the halt reason if it halted."""
        loop, driver, sink = self.loop, self.driver, self.sink
        loop.step()
        loop.start_run(self.mods.loop.RunSpec(run_id=f"bench-{self.runs}", trajectory=self.traj,
                                              controller=self.controller))
        self.runs += 1
        clock, cpu = time.perf_counter, time.thread_time
        for _ in range(int(120 / loop.dt)):
            driver.spent = driver.spent_cpu = 0.0
            c0 = cpu()
            t0 = clock()
            rec = loop.step()
            t1 = clock()
            c1 = cpu()
            us = (t1 - t0 - driver.spent) * 1e6
            self.wall.append(us)
            self.cpu.append((c1 - c0 - driver.spent_cpu) * 1e6)
            self.per_state[rec.state].append(us)
            while not sink.empty():
                sink.get_nowait()
            if loop.state in ("done", "halted"):
                break
        return loop.halt_reason if loop.state == "halted" else None

    def report(self, name: str) -> dict:
        med, p99 = statistics.median(self.wall), pct(self.wall, 99)
        print(f"{name}: {len(self.wall)} cycles over {self.runs} runs")
        print(f"  wall: median {med:7.1f} µs  p90 {pct(self.wall, 90):7.1f} µs  p99 {p99:7.1f} µs  "
              f"max {max(self.wall):7.1f} µs | CPU: median {statistics.median(self.cpu):7.1f} µs  "
              f"p99 {pct(self.cpu, 99):7.1f} µs")
        print(f"  targets: median <= {TARGET_MEDIAN_US:.0f} µs (ratio {med / TARGET_MEDIAN_US:.2f}), "
              f"p99 <= {TARGET_P99_US:.0f} µs (ratio {p99 / TARGET_P99_US:.2f})")
        for state, values in self.per_state.items():
            print(f"  {state:13s} {len(values):6d} cycles  median {statistics.median(values):7.1f} µs  "
                  f"p99 {pct(values, 99):7.1f} µs")
        return {"median": med, "p99": p99, "cpu_median": statistics.median(self.cpu), "cpu_p99": pct(self.cpu, 99)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="whole Experiment 1 runs (about 9 s each at 100 Hz)")
    ap.add_argument("--plant", default="realistic", choices=("realistic", "ideal"))
    ap.add_argument("--controller", default="computed_force", choices=("computed_force", "constant"))
    ap.add_argument("--before", metavar="REV", help="also time the loop of control_core as of this git revision")
    args = ap.parse_args()

    variants = {"working tree": Variant(current_modules(), args.plant, args.controller)}
    if args.before:
        sha, mods = revision_modules(args.before)
        variants[f"{sha} (before)"] = Variant(mods, args.plant, args.controller)
    for v in variants.values():   # warm-up run, not counted
        v.run()
        v.wall.clear(), v.cpu.clear(), v.per_state.clear()
        v.runs = 0
    for _ in range(args.runs):
        for name, v in variants.items():
            reason = v.run()
            if reason is not None:
                print(f"{name}: run halted: {reason}")
                return 1
    load = os.getloadavg()
    print(f"loop step (plant excluded), {args.plant} plant, {args.controller}, Experiment 1 runs interleaved; "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")
    results = {name: v.report(name) for name, v in variants.items()}
    if args.before:
        new, old = results["working tree"], results[f"{sha} (before)"]
        print(f"before/after ({sha} → working tree): median {old['median']:.1f} → {new['median']:.1f} µs "
              f"({old['median'] / new['median']:.2f}x), p99 {old['p99']:.1f} → {new['p99']:.1f} µs "
              f"({old['p99'] / new['p99']:.2f}x); CPU median {old['cpu_median']:.1f} → {new['cpu_median']:.1f} µs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
