"""Benchmark: simulated seconds per wall second of both plants (speed).

    python bench/bench_simulation.py [--runs N] [--seconds S] [--before REV]

Each run drives a SimulatorDriver at 100 Hz (cfg.control.rate_hz) with a simple P controller,
u = k* (r − ξ_measured), k* = 1.8 V/cm, saturated at ±10 V, r the link references of the
paper's Experiment 1 (48) (z from 65 to 95 cm at 6 cm/s, then held), with the unbalanced
payload (150 kgf at P_1): read() (which advances the plant one period), volts → ξ, u, write().
The ratio of simulated to wall time is measured over whole runs (--seconds of simulated time),
and the per-cycle wall time over every cycle; medians, p99 and the targets are printed:
ideal >= 100x real time, realistic >= 10x (judged on the wall-time median). The ratio by process
CPU time and the one implied by the median cycle are printed beside it: on this shared 2-core
machine other jobs stretch the wall time (preemptions show in p99), much less the CPU time.
With --before REV the runs of each plant alternate with runs on control_core as of git revision
REV (both see the same machine load), and the ratio of the median wall times is printed.
"""
from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from control_core.config import load_config  # noqa: E402
from control_core.hardware.sim.driver import SimulatorDriver  # noqa: E402
from control_core.model.kinematics import Geometry, inverse_kinematics_batch  # noqa: E402
from control_core.model.statics import unbalanced_payload  # noqa: E402

TARGETS = {"ideal": 100.0, "realistic": 10.0}


def references(cfg, geom, dt: float, seconds: float) -> np.ndarray:
    """r_i(t) of Experiment 1 (48) at every control period, (n, 6) cm."""
    t = np.arange(int(round(seconds / dt))) * dt
    poses = np.zeros((t.size, 6))
    poses[:, 2] = 65.0 + 6.0 * np.minimum(t, 5.0)
    return inverse_kinematics_batch(geom, poses) - cfg.links.retracted_length_cm


def one_run(cfg, kind: str, refs: np.ndarray, seed: int, simulator=None) -> tuple[float, float, list[float]]:
    """Wall time and process CPU time of the whole run, s, and the wall time of each cycle, s.
    `simulator`: (SimulatorDriver, Geometry, unbalanced_payload) of another control_core."""
    driver_cls, geometry, payload_of = simulator or (SimulatorDriver, Geometry, unbalanced_payload)
    geom = geometry.from_config(cfg)
    driver = driver_cls(cfg, plant=kind, payload=payload_of(geom), seed=seed)
    k_star = cfg.control.k_star
    scale = cfg.sensors.lvdt_v_per_cm
    u_max = cfg.actuator.u_max_v
    cycles = []
    clock = time.perf_counter
    cpu_start = time.process_time()
    start = clock()
    for r in refs:
        t0 = clock()
        frame = driver.read()
        xi = frame.lvdt_v / scale
        driver.write(np.clip(k_star * (r - xi), -u_max, u_max))
        cycles.append(clock() - t0)
    return clock() - start, time.process_time() - cpu_start, cycles


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7, help="runs per plant (default 7)")
    ap.add_argument("--seconds", type=float, default=6.0, help="simulated seconds per run (default 6)")
    ap.add_argument("--before", metavar="REV", help="also run on control_core as of this git revision")
    args = ap.parse_args()
    old = revision_simulator(args.before) if args.before else None
    cfg = load_config()
    dt = 1.0 / cfg.control.rate_hz
    refs = references(cfg, Geometry.from_config(cfg), dt, args.seconds)
    simulated = refs.shape[0] * dt
    print(f"simulation speed, P controller k* = {cfg.control.k_star} V/cm at {cfg.control.rate_hz:g} Hz, "
          f"Experiment 1 references, unbalanced payload; {args.runs} runs of {simulated:g} s simulated; "
          f"internal step {cfg.plant.internal_step_s * 1e3:g} ms")
    ok = True
    for kind in ("ideal", "realistic"):
        one_run(cfg, kind, refs[:50], seed=1)             # warm-up (imports, caches)
        ratios, cpu_ratios, cycles = [], [], []
        walls, cpus, before_walls = [], [], []
        if old is not None:
            one_run(old[1], kind, refs[:50], seed=1, simulator=old[2])
        for n in range(args.runs):
            if old is not None and n % 2 == 1:
                before_walls.append(one_run(old[1], kind, refs, seed=1 + n, simulator=old[2])[:2])
            wall, cpu, per_cycle = one_run(cfg, kind, refs, seed=1 + n)
            if old is not None and n % 2 == 0:
                before_walls.append(one_run(old[1], kind, refs, seed=1 + n, simulator=old[2])[:2])
            walls.append(wall)
            cpus.append(cpu)
            ratios.append(simulated / wall)
            cpu_ratios.append(simulated / max(cpu, 1e-9))
            cycles.extend(per_cycle)
        cyc = np.array(cycles) * 1e6
        med = statistics.median(ratios)
        target = TARGETS[kind]
        passed = med >= target
        ok &= passed
        print(f"  {kind:9s}: median {med:7.1f}x real time (min {min(ratios):6.1f}x, max {max(ratios):6.1f}x); "
              f"by CPU time {statistics.median(cpu_ratios):7.1f}x; "
              f"per cycle median {np.median(cyc):6.1f} µs (= {dt * 1e6 / np.median(cyc):5.0f}x), "
              f"p99 {np.percentile(cyc, 99):6.1f} µs; "
              f"target >= {target:g}x: {'PASS' if passed else 'FAIL'}")
        if old is not None:
            before = statistics.median(w for w, _ in before_walls)
            before_cpu = statistics.median(c for _, c in before_walls)
            after, after_cpu = statistics.median(walls), statistics.median(cpus)
            print(f"  {kind:9s}: before/after ({old[0]} → working tree) median run {before * 1e3:.1f} → "
                  f"{after * 1e3:.1f} ms wall (after/before {after / before:.2f}), {before_cpu * 1e3:.1f} → "
                  f"{after_cpu * 1e3:.1f} ms CPU ({after_cpu / before_cpu:.2f}), interleaved")
    print(f"load average {os.getloadavg()[0]:.1f}")
    return 0 if ok else 1


def revision_simulator(rev: str):
    """(short sha, its Config, (SimulatorDriver, Geometry, unbalanced_payload)) of control_core as
    of git revision `rev` (imported beside the current one, see bench_cycle.revision_modules)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_cycle import revision_modules

    sha, _ = revision_modules(rev)
    pkg = f"control_core_{sha}"

    def mod(name):
        return importlib.import_module(f"{pkg}.{name}")
    return (sha, mod("config").load_config(),
            (mod("drivers.simulator").SimulatorDriver, mod("kinematics").Geometry, mod("statics").unbalanced_payload))


if __name__ == "__main__":
    sys.exit(main())
