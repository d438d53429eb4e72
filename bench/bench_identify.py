"""Benchmark: the identification of a standard excitation (target <= 60 s) and the control loop's
timing while a console identifies (it must not delay the loop).

1. Identification alone: the standard excitation run in simulated time on a plant with hidden
   values (tests/support/hidden_plant.py, seed 0), then
   control_core.calibration.identify.identify timed N times on its log (median, min, max).
2. On a console (`stewart-console serve`, realistic plant with the same hidden values, real
   time): POST /api/calibrations {"excitation": "standard"}; once it is identifying, Experiment 1
   is run on the live loop while the worker computes. GET /api/timing before the excitation and
   after the identification (overruns, stalls, jitter p99, largest gap), the Experiment 1 run's
   own timing metrics, and the identification's seconds in the console are printed.

    python bench/bench_identify.py [--runs N] [--no-console]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

from control_core.calibration.excitation import standard_excitation  # noqa: E402
from control_core.calibration.identify import identify, read_log  # noqa: E402
from control_core.config import load_config  # noqa: E402
from control_core.model.kinematics import Geometry  # noqa: E402
from control_core.model.statics import Payload  # noqa: E402
from control_core.runtime.loop import LOG_COLUMNS, ControlLoop, RunSpec  # noqa: E402
from support.hidden_plant import hidden_config_file, hidden_sim_driver  # noqa: E402

TARGET_S = 60.0
SEED = 0


def excitation_log(cfg, path: Path) -> float:
    """The standard excitation on the hidden plant in simulated time, logged to `path`; its duration."""
    geom = Geometry.from_config(cfg)
    traj = standard_excitation(cfg, geom, Payload()).trajectory
    rows = []
    loop = ControlLoop(cfg, hidden_sim_driver(cfg, SEED), Payload(), record_sink=lambda r: rows.append(r.row))
    loop.step()
    loop.start_run(RunSpec(run_id="bench", trajectory=traj, controller="constant", gain=cfg.control.k_star, tau=None))
    while loop.state not in ("done", "halted"):
        loop.step()
    assert loop.state == "done", loop.halt_reason
    path.write_text(",".join(LOG_COLUMNS) + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return traj.duration


def bench_identify(cfg, runs: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "excitation.csv"
        duration = excitation_log(cfg, path)
        log = read_log(path, "bench")
        seconds, fit = [], None
        for _ in range(runs):
            result = identify([log], cfg.actuator, "cal-bench")
            seconds.append(result.seconds)
            fit = result.fit_pct
    med = statistics.median(seconds)
    print(f"identification of a standard excitation ({duration:.1f} s, {len(log.t)} cycles): median {med:.1f} s "
          f"(min {min(seconds):.1f}, max {max(seconds):.1f}, {runs} runs; target <= {TARGET_S:g} s: "
          f"{'met' if med <= TARGET_S else 'NOT met'}); fit % {', '.join(f'{v:.1f}' for v in fit)}")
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
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--no-console", action="store_true", help="only the identification alone")
    args = parser.parse_args()
    cfg = load_config()
    bench_identify(cfg, args.runs)
    if not args.no_console:
        bench_console(cfg)


if __name__ == "__main__":
    main()
