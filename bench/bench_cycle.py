"""Benchmark: one control cycle's computation, volts in → volts out (speed).

    python bench/bench_cycle.py [--cycles N] [--before REV]

The cycle, as the loop runs it with the paper's on-line estimate:

    LVDT volts → ξ, lengths                       (0.2 V/cm, Table 1)
    gyro volts → GyroOrientation.update           (37), bias removed
    rotation_matrix + HalfForwardKinematics       (1), (9)-(16)
    static_forces (D, p, f_P = D⁻¹p, cond(D))     (17)-(33)
    cond(D) against the halt threshold
    computed_force_gain                           (46)
    u = k (r − ξ), saturation to ±u_max           (45)

Inputs are the paper's Experiment 2 (51) with the unbalanced payload (150 kgf at P_1), sampled
at 100 Hz: LVDT volts from the lengths along the trajectory, gyro volts from its body rates
(35) plus a bias, r_i(t) a little ahead of ξ (a realistic tracking error). r_i(t) is read from a
precomputed table, as the loop does (the trajectory's references are computed before a run).

Prints the median, p90, p99 and max of the per-cycle wall time, against the 100 µs p99 target,
with the thread's CPU time per cycle beside it (it leaves out preemption by other processes,
which dominates the wall-clock tail on a loaded 2-core machine), the load average, and
the same cycle with the statics done by the generic batched path (static_forces_batch on one
pose, the off-line code) for comparison. With --before REV the same cycle is also run on
control_core as of git revision REV (imported from `git archive`), interleaved with the current
code so that both see the same machine load, and the before/after ratio is printed.
"""
from __future__ import annotations

import argparse
import atexit
import importlib
import io
import os
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
import types
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

# Where each module the cycle uses lives: in the sub-packages of control_core, or (revisions before
# the sub-packages) directly under it. --before REV imports the revision's own layout.
MODULES = {"config": ("config",), "kinematics": ("model.kinematics", "kinematics"),
           "statics": ("model.statics", "statics"), "controller": ("control.gains", "controller"),
           "orientation": ("model.orientation", "orientation"), "errors": ("errors",)}
TARGET_P99_US = 100.0


def import_first(package: str, candidates: tuple[str, ...]):
    """The first of `package`.`candidate` that exists (one module under its names across layouts)."""
    for candidate in candidates:
        try:
            return importlib.import_module(f"{package}.{candidate}")
        except ModuleNotFoundError as exc:
            if not (exc.name or "").startswith(package):
                raise
    raise ModuleNotFoundError(f"none of {candidates} in {package}")


def package_modules(package: str, table: dict[str, tuple[str, ...]]) -> types.SimpleNamespace:
    return types.SimpleNamespace(**{k: import_first(package, c) for k, c in table.items()})


def current_modules() -> types.SimpleNamespace:
    """The working tree's control_core modules."""
    return package_modules("control_core", MODULES)


def revision_modules(rev: str) -> tuple[str, types.SimpleNamespace]:
    """control_core (and config/) as of git revision `rev`, imported as package control_core_<sha>
    from a temporary directory (removed at exit). Returns (short sha, modules)."""
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", rev], capture_output=True, text=True,
                         check=True).stdout.strip()
    archive = subprocess.run(["git", "-C", str(REPO), "archive", sha, "control_core", "config"], capture_output=True,
                             check=True).stdout
    tmp = Path(tempfile.mkdtemp(prefix="bench-before-"))
    atexit.register(shutil.rmtree, tmp, True)
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(tmp, filter="data")
    name = f"control_core_{sha}"
    (tmp / "control_core").rename(tmp / name)
    sys.path.insert(0, str(tmp))
    return sha, package_modules(name, MODULES)


def experiment2_inputs(mods, cfg, geom, dt: float, n: int):
    """LVDT volts (n, 6), gyro volts (n, 3), references r (n, 6) cm along eq. (51), the gyro bias
    (3,) V and the start pose."""
    kin, ori = mods.kinematics, mods.orientation
    t = np.arange(n) * dt
    rates_deg = np.array([-2.5, -5.0, 5.0])
    poses = np.stack([5 * t, 5 * t, np.full(n, 90.0), *[np.radians(r * t) for r in rates_deg]], axis=1)
    xi = kin.inverse_kinematics_batch(geom, poses) - cfg.links.retracted_length_cm
    lvdt_v = xi * cfg.sensors.lvdt_v_per_cm
    bias_v = np.array([0.01, -0.006, 0.004])
    gyro_v = np.array([ori.rates_to_gyro_volts(ori.body_rates(p[3:], np.radians(rates_deg)), cfg.sensors) + bias_v
                       for p in poses])
    ahead = poses.copy()
    ahead[:, :2] += 5 * 0.05
    ahead[:, 3:] += np.radians(rates_deg) * 0.05
    r = kin.inverse_kinematics_batch(geom, ahead) - cfg.links.retracted_length_cm
    return lvdt_v, gyro_v, r, bias_v, poses[0]


class Setup:
    """Everything one variant of the cycle needs, built from one set of control_core modules."""

    def __init__(self, mods, batched_statics: bool = False):
        self.mods = mods
        cfg = self.cfg = mods.config.load_config()
        kin, st = mods.kinematics, mods.statics
        geom = self.geom = kin.Geometry.from_config(cfg)
        self.model = st.StaticsModel.build(cfg, geom, st.unbalanced_payload(geom))
        balanced = st.StaticsModel.build(cfg, geom, st.balanced_payload(150.0))
        f_star = st.static_forces(balanced, np.array([0, 0, 90.0, 0, 0, 0])).f_p[0]
        self.tau = mods.controller.tau_from_k_star(cfg.control.k_star, f_star, cfg.actuator)
        self.dt = 1.0 / cfg.control.rate_hz
        (self.lvdt_v, self.gyro_v, self.r, bias_v,
         self.start) = experiment2_inputs(mods, cfg, geom, self.dt, int(round(2.0 / self.dt)) + 1)
        self.gyro = mods.orientation.GyroOrientation(cfg.sensors, angles=self.start[3:])
        self.gyro.bias_v = bias_v
        self.cycle = self._make_cycle(batched_statics)

    def _make_cycle(self, batched: bool):
        mods, cfg, model, gyro, tau = self.mods, self.cfg, self.model, self.gyro, self.tau
        kin, st, ctl = mods.kinematics, mods.statics, mods.controller
        half = kin.HalfForwardKinematics(self.geom)
        rotation_matrix, static_forces, static_forces_batch = kin.rotation_matrix, st.static_forces, st.static_forces_batch
        computed_force_gain, control_signal = ctl.computed_force_gain, ctl.control_signal
        SingularConfiguration = mods.errors.SingularConfiguration
        v_per_cm = cfg.sensors.lvdt_v_per_cm
        retracted = cfg.links.retracted_length_cm
        act = cfg.actuator
        u_max = act.u_max_v
        cond_halt = cfg.safety.cond_halt
        dt = self.dt

        def cycle(lvdt_v: np.ndarray, gyro_v: np.ndarray, r: np.ndarray) -> np.ndarray:
            xi = lvdt_v / v_per_cm                                   # volts in
            lengths = xi + retracted
            angles = gyro.update(gyro_v, dt)                         # (37)
            R = rotation_matrix(angles[0], angles[1], angles[2])     # (1)
            pos = half.position(lengths, R)                          # (9)-(16)
            q = np.concatenate((pos, angles))
            if batched:
                res = static_forces_batch(model, q[None])
                f, cond = res.f_p[0], float(res.cond[0])
            else:
                res = static_forces(model, q)                        # (17)-(33), cond(D)
                f, cond = res.f_p, res.cond
            if not cond < cond_halt:
                raise SingularConfiguration(f"cond(D) = {cond:.1f} above the halt threshold", cond)
            k = computed_force_gain(tau, f, r - xi, act)             # (46)
            u = control_signal(k, r, xi)                             # (45)
            return np.minimum(np.maximum(u, -u_max), u_max)          # saturation, volts out

        return cycle

    def run(self, n_cycles: int) -> np.ndarray:
        """Per-cycle times over n_cycles (the 2 s trajectory repeated), shape (n_cycles, 2), µs:
        wall clock, and the thread's CPU time (which leaves out the time the thread was
        preempted by other processes on this shared machine)."""
        times = np.empty((n_cycles, 2))
        n = len(self.lvdt_v)
        clock, cpu = time.perf_counter_ns, time.thread_time_ns
        cycle, gyro = self.cycle, self.gyro
        for k in range(n_cycles):
            j = k % n
            if j == 0:
                gyro.reset(self.start[3:])
            a, b, c = self.lvdt_v[j], self.gyro_v[j], self.r[j]
            c0 = cpu()
            t0 = clock()
            u = cycle(a, b, c)
            t1 = clock()
            c1 = cpu()
            times[k, 0] = t1 - t0
            times[k, 1] = c1 - c0
            if not np.all(np.isfinite(u)):
                raise RuntimeError("non-finite valve command")
        return times / 1000.0


def summary(name: str, us: np.ndarray) -> dict:
    wall, cpu = us[:, 0], us[:, 1]
    d = {"median": float(np.median(wall)), "p90": float(np.percentile(wall, 90)),
         "p99": float(np.percentile(wall, 99)), "max": float(wall.max()),
         "cpu_median": float(np.median(cpu)), "cpu_p99": float(np.percentile(cpu, 99))}
    print(f"{name:42s} wall: median {d['median']:6.1f} µs  p90 {d['p90']:6.1f}  p99 {d['p99']:7.1f}  "
          f"max {d['max']:8.1f} | CPU: median {d['cpu_median']:6.1f}  p99 {d['cpu_p99']:6.1f}")
    return d


def measure(setups: dict, cycles: int, repeats: int) -> dict:
    """Run the variants interleaved in blocks (so they share the machine's load) and keep, per
    variant, the repeat with the lowest p99."""
    for s in setups.values():
        s.run(2000)  # warm-up
    best: dict = {}
    block = 1000
    for _ in range(repeats):
        samples = {name: [] for name in setups}
        for _ in range(max(1, cycles // block)):
            for name, s in setups.items():
                samples[name].append(s.run(block))
        for name, parts in samples.items():
            us = np.concatenate(parts)
            if name not in best or np.percentile(us[:, 0], 99) < np.percentile(best[name][:, 0], 99):
                best[name] = us
    return {name: summary(name, us) for name, us in best.items()}


def stage_medians(s: Setup) -> str:
    """Median µs of each stage alone (single-pose path)."""
    kin, st, ctl = s.mods.kinematics, s.mods.statics, s.mods.controller
    half = kin.HalfForwardKinematics(s.geom)
    q = s.start.copy()
    R = kin.rotation_matrix(*q[3:])
    lengths = kin.inverse_kinematics(s.geom, q)
    f = st.static_forces(s.model, q).f_p
    e = s.r[0] - (lengths - s.cfg.links.retracted_length_cm)
    k = ctl.computed_force_gain(s.tau, f, e, s.cfg.actuator)
    gyro = s.mods.orientation.GyroOrientation(s.cfg.sensors, angles=q[3:])
    stages = {
        "GyroOrientation.update": lambda: gyro.update(s.gyro_v[0], 0.0),
        "rotation_matrix": lambda: kin.rotation_matrix(q[3], q[4], q[5]),
        "HalfForwardKinematics.position": lambda: half.position(lengths, R),
        "static_forces (with cond)": lambda: st.static_forces(s.model, q),
        "computed_force_gain": lambda: ctl.computed_force_gain(s.tau, f, e, s.cfg.actuator),
        "control_signal + saturation": lambda: np.minimum(np.maximum(ctl.control_signal(k, s.r[0], lengths), -10.0),
                                                          10.0),
    }
    out = []
    for name, fn in stages.items():
        samples = []
        for _ in range(3000):
            t0 = time.perf_counter_ns()
            fn()
            samples.append(time.perf_counter_ns() - t0)
        out.append(f"{name} {statistics.median(samples) / 1000:.1f}")
    return "; ".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=20000, help="timed cycles per variant and repeat")
    parser.add_argument("--repeats", type=int, default=3, help="repeat and keep the best p99 (shared machine)")
    parser.add_argument("--before", metavar="REV", help="also time control_core as of this git revision")
    args = parser.parse_args()

    current = current_modules()
    setups = {"cycle (static_forces, single-pose path)": Setup(current),
              "cycle with static_forces_batch(N=1)": Setup(current, batched_statics=True)}
    if args.before:
        sha, before = revision_modules(args.before)
        setups[f"cycle at {sha} (before)"] = Setup(before)
    first = next(iter(setups.values()))
    print(f"one control cycle (Experiment 2, unbalanced payload, computed-force gain, τ = {first.tau:.4f} s); "
          f"{args.cycles} cycles x {args.repeats} repeats, interleaved, best p99 kept")
    results = measure(setups, args.cycles, args.repeats)
    print("stages (median µs):", stage_medians(first))
    if args.before:
        print(f"stages at {sha} (median µs):", stage_medians(setups[f"cycle at {sha} (before)"]))

    single = results["cycle (static_forces, single-pose path)"]
    batched = results["cycle with static_forces_batch(N=1)"]
    load = os.getloadavg()[0]
    print(f"wall p99 {single['p99']:.1f} µs vs target {TARGET_P99_US:.0f} µs: "
          f"{'MET' if single['p99'] <= TARGET_P99_US else 'MISSED'} (ratio {single['p99'] / TARGET_P99_US:.2f}); "
          f"CPU-time p99 {single['cpu_p99']:.1f} µs (ratio {single['cpu_p99'] / TARGET_P99_US:.2f}); "
          f"load average {load:.1f} on {os.cpu_count()} cores")
    print(f"single-pose path {batched['median'] / single['median']:.2f}x faster than the batched path (median)")
    if args.before:
        old = results[f"cycle at {sha} (before)"]
        print(f"before/after ({sha} → working tree): median {old['median']:.1f} → {single['median']:.1f} µs "
              f"({old['median'] / single['median']:.2f}x), p99 {old['p99']:.1f} → {single['p99']:.1f} µs "
              f"({old['p99'] / single['p99']:.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
