"""Benchmark: the recovery of hidden platform values by the standard excitation and the
identification, over every transport (the recovery targets), the identification's time (target
<= 60 s) and the control loop's timing while a console identifies (it must not delay the loop).

1. Recovery: for each seed and transport ("sim" in-process, "udp" and "modbus" through their
   emulators in lockstep on loopback), the standard excitation run by a ControlLoop in stepped
   time on the realistic plant with the seed's hidden values (tests/support/hidden_plant.py),
   the orientation from the gyros on even seeds and from FK on odd ones (``--orientation`` to
   force one), then the identification (the forces from the logged lengths, as the console
   does). Per run the error of c⁺, c⁻, p_s, F_c, d, u0 (the worst link) and its ratio to the
   target, the validation fit %; then the worst case of each against its target, and the
   identification's time (median, min, max). On the "sim" runs, Experiment 1 on the same hidden
   plant with the constant gain, the nominal computed-force gain and the identified calibration
   in force, and the calibrated simulator's constant-gain spread (the calibration's claim: calibrated
   <= 0.5 x nominal and <= 0.2 x constant; the prediction within 25 % or 0.1 cm).
2. On a console (`stewart-console serve`, realistic plant with the same hidden values, real
   time): POST /api/calibrations {"excitation": "standard"}; once it is identifying, Experiment 1
   is run on the live loop while the worker computes. GET /api/timing before the excitation and
   after the identification (overruns, stalls, jitter p99, largest gap), the Experiment 1 run's
   own timing metrics, and the identification's seconds in the console are printed.

    python bench/bench_identify.py [--seeds N] [--transport sim,udp,modbus] [--orientation gyro|fk]
                                   [--no-console | --console-only]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

from control_core.calibration.excitation import standard_excitation  # noqa: E402
from control_core.calibration.identify import identify  # noqa: E402
from control_core.calibration.loads import forces_from_lengths  # noqa: E402
from control_core.config import load_config  # noqa: E402
from control_core.model.kinematics import Geometry  # noqa: E402
from control_core.model.statics import Payload  # noqa: E402
from support.hidden_plant import (TARGETS, TRANSPORTS, excitation_log, experiment1_spreads,  # noqa: E402
                                  hidden_config_file, recovery)

TARGET_S = 60.0
SEED = 0


def recovery_run(cfg, geom, traj, seed: int, transport: str, orientation: str) -> dict:
    """One excitation over `transport` and its identification: the recovery figures."""
    t0 = time.perf_counter()
    log = excitation_log(cfg, seed, traj, transport=transport, orientation=orientation)
    run_s = time.perf_counter() - t0
    log = forces_from_lengths(cfg, geom, Payload(), log)
    result = identify([log], cfg.actuator, f"cal-{seed}")
    out = {"seed": seed, "transport": transport, "orientation": orientation, "run_s": run_s,
           "identify_s": result.seconds, "fit": min(result.fit_pct), "recovery": recovery(result.document, cfg, seed)}
    if transport == "sim":
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "cal.json"
            path.write_text(json.dumps(result.document.to_json()))
            out["spreads"] = experiment1_spreads(cfg, seed, result.document.model(cfg.actuator), path)
    return out


def bench_recovery(cfg, seeds: list[int], transports: list[str], orientation: str | None) -> None:
    geom = Geometry.from_config(cfg)
    traj = standard_excitation(cfg, geom, Payload()).trajectory
    print(f"standard excitation: {traj.duration:.1f} s; targets: "
          + ", ".join(f"{n} {r * 100:g} %" + (f" or {a:g}" if a else "") for n, (r, a) in TARGETS.items()))
    runs = []
    for transport in transports:
        for seed in seeds:
            mode = orientation or ("gyro" if seed % 2 == 0 else "fk")
            r = recovery_run(cfg, geom, traj, seed, transport, mode)
            runs.append(r)
            rec = r["recovery"]
            print(f"{transport:6s} {mode:4s} seed {seed}: run {r['run_s']:.0f} s, identification {r['identify_s']:.1f} s, "
                  f"min fit {r['fit']:.1f} %; " + "; ".join(
                      f"{n} {v['error']:+.3g} ({v['ratio']:.2f}{'' if v['determined'] else ', UNDETERMINED'})"
                      for n, v in rec.items()), flush=True)
    print("worst case against each target (ratio |error| / target, <= 1 meets it):")
    for name in TARGETS:
        worst = max(runs, key=lambda r: r["recovery"][name]["ratio"])
        v = worst["recovery"][name]
        undetermined = sum(not r["recovery"][name]["determined"] for r in runs)
        print(f"  {name}: {v['ratio']:.2f} (error {v['error']:+.3g}, {worst['transport']} {worst['orientation']} seed "
              f"{worst['seed']} link {v['link']}); undetermined in {undetermined} of {len(runs)} runs")
    spreads = [r for r in runs if "spreads" in r]
    if spreads:
        print("Experiment 1 spreads (cm) on the hidden plant with the identified calibration (sim runs):")
        for r in spreads:
            sp = r["spreads"]
            print(f"  seed {r['seed']}: constant {sp['constant']:.3f}, nominal computed-force {sp['nominal']:.3f}, "
                  f"calibrated {sp['calibrated']:.3f} (x{sp['calibrated'] / sp['nominal']:.2f} of nominal, "
                  f"x{sp['calibrated'] / sp['constant']:.2f} of constant); calibrated simulator's constant-gain "
                  f"spread {sp['predicted']:.3f} (off by {sp['predicted'] - sp['constant']:+.3f})")
        worst_n = max(r["spreads"]["calibrated"] / r["spreads"]["nominal"] for r in spreads)
        worst_c = max(r["spreads"]["calibrated"] / r["spreads"]["constant"] for r in spreads)
        worst_p = max(abs(r["spreads"]["predicted"] - r["spreads"]["constant"])
                      / max(0.25 * r["spreads"]["constant"], 0.1) for r in spreads)
        print(f"  worst: calibrated/nominal {worst_n:.2f} (target <= 0.5), calibrated/constant {worst_c:.2f} "
              f"(target <= 0.2), prediction error / max(25 %, 0.1 cm) {worst_p:.2f} (target <= 1)")
    fits = [r["fit"] for r in runs]
    secs = [r["identify_s"] for r in runs]
    print(f"  validation fit: worst link {min(fits):.1f} % (target >= 85 %); the excitation never halted ({len(runs)} runs)")
    print(f"identification of a standard excitation: median {statistics.median(secs):.1f} s (min {min(secs):.1f}, "
          f"max {max(secs):.1f}, {len(secs)} runs; target <= {TARGET_S:g} s: "
          f"{'met' if max(secs) <= TARGET_S else 'NOT met'})")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")


def _wait(c, path: str, key: str, values: tuple[str, ...], timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        body = c.get(path).json()
        if body.get(key) in values:
            return body
        time.sleep(0.5)
    raise SystemExit(f"{path}: {key} not in {values} after {timeout:g} s")


def bench_console(cfg) -> None:
    from support.console import Console, new_token

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        config = hidden_config_file(tmp / "hidden.toml", cfg, SEED)
        console = Console(tmp / "data", new_token(), ["--plant", "realistic", "--config", str(config), "--no-viewer"],
                          tmp / "console.log", lenient_stall=False)
        try:
            with console.client(timeout=30) as c:
                before = c.get("/api/timing").json()
                cal = c.post("/api/calibrations", json={"excitation": "standard"}).json()["id"]
                _wait(c, f"/api/calibrations/{cal}", "status", ("identifying", "failed"), 400)
                traj = c.post("/api/trajectories", json={"preset": "experiment1"}).json()["id"]
                run = c.post("/api/runs", json={"trajectory_id": traj, "controller": "constant"}).json()["id"]
                record = _wait(c, f"/api/calibrations/{cal}", "status", ("done", "refused", "failed"), 400)
                run_record = _wait(c, f"/api/runs/{run}", "status", ("done", "halted"), 120)
                after = c.get("/api/timing").json()
        finally:
            console.stop()
    print(f"console: calibration {record['status']} (identification {record.get('seconds')} s in the worker), "
          f"fit % {record.get('fit', {}).get('fit_pct')}")
    print(f"  loop over the excitation and the identification: overruns {after['overruns'] - before['overruns']}, "
          f"stalls {after['stalls'] - before['stalls']}, jitter p99 {after['jitter_ms_p99']:.2f} ms, "
          f"max {after['jitter_ms_max']:.2f} ms, largest gap {after['gap_ms_max']:.1f} ms")
    print(f"  Experiment 1 run during the identification: {run_record['status']}, "
          f"timing {run_record.get('metrics', {}).get('timing') or run_record.get('metrics')}")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per transport")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--transport", default="sim,udp,modbus", help=f"comma-separated of {TRANSPORTS}")
    parser.add_argument("--orientation", choices=("gyro", "fk"), default=None,
                        help="the estimator's orientation for every run (default: gyro on even seeds, fk on odd)")
    parser.add_argument("--no-console", action="store_true", help="only the recovery and its identification times")
    parser.add_argument("--console-only", action="store_true", help="only the console part (the loop's timing)")
    args = parser.parse_args()
    transports = [t.strip() for t in args.transport.split(",") if t.strip()]
    bad = [t for t in transports if t not in TRANSPORTS]
    if bad or args.seeds < 1:
        parser.error(f"--transport: {bad} not in {TRANSPORTS}" if bad else "--seeds must be >= 1")
    cfg = load_config()
    if not args.console_only:
        bench_recovery(cfg, list(range(args.first_seed, args.first_seed + args.seeds)), transports, args.orientation)
    if not args.no_console:
        bench_console(cfg)


if __name__ == "__main__":
    main()
