"""The real-time loop alone on the simulator (jitter p99 <= 1 ms and zero overruns over 60 s).
Runs Experiment 1 repeatedly (computed-force gain, unbalanced payload), with the loop thread
under SCHED_FIFO when allowed. Beside it, a reference timer probe (a process that only wakes
every 10 ms at the same priority, half a period out of phase) shows the machine's own wake-up
lateness over the same time.

    python bench/bench_loop.py [--seconds 60] [--plant realistic|ideal] [--rate-hz 100] [--rt-priority 10]
                               [--switch-interval 0.0005]

--rate-hz sets control.rate_hz (default: the configuration's, 100 Hz); the rules configured in
seconds keep their meaning at that rate. Prints the period, the jitter, the overruns per 10,000
cycles and the load average.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from control_core.config import config_from_dict, load_config  # noqa: E402
from control_core.hardware.sim.driver import SimulatorDriver  # noqa: E402
from control_core.model.kinematics import Geometry  # noqa: E402
from control_core.runtime.loop import ControlLoop, RunSpec  # noqa: E402
from control_core.model.statics import unbalanced_payload  # noqa: E402
from control_core.planning.trajectory import preset  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_load import percentile, timer_probe  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="duration, s (default 60)")
    p.add_argument("--plant", choices=("ideal", "realistic"), default="realistic")
    p.add_argument("--rate-hz", type=float, default=None, help="control.rate_hz (default: the configuration's)")
    p.add_argument("--rt-priority", type=int, default=10, help="SCHED_FIFO priority (0: normal scheduling)")
    p.add_argument("--switch-interval", type=float, default=0.0005,
                   help="sys.setswitchinterval, s (default 0.0005, as the console and its loop process set it)")
    args = p.parse_args()
    sys.setswitchinterval(args.switch_interval)   # the loop thread gets the GIL back quickly

    cfg = load_config()
    if args.rate_hz is not None:
        doc = cfg.model_dump()
        doc["control"]["rate_hz"] = args.rate_hz
        cfg = config_from_dict(doc)
    payload = unbalanced_payload(Geometry.from_config(cfg))
    traj = preset("experiment1")
    driver = SimulatorDriver(cfg, plant=args.plant, payload=payload, initial_pose=traj.pose_at(0.0))
    loop = ControlLoop(cfg, driver, payload, record_sink=lambda rec: None)
    stop = threading.Event()
    fifo = False

    def body() -> None:
        nonlocal fifo
        if args.rt_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
                fifo = True
            except (AttributeError, OSError):
                pass
        loop.run_realtime(stop)

    th = threading.Thread(target=body, name="loop")
    th.start()
    probe_results = mp.get_context("fork").Queue()
    probe = mp.get_context("fork").Process(target=timer_probe, args=(args.seconds, 0.01, args.rt_priority,
                                                                     probe_results), daemon=True)
    probe.start()
    t_end = time.monotonic() + args.seconds
    runs = 0
    while time.monotonic() < t_end:
        if loop.state in ("idle", "done"):
            loop.start_run(RunSpec(f"r{runs}", traj, "computed_force"))
            runs += 1
        time.sleep(0.05)
    stop.set()
    th.join(5)
    late = probe_results.get(timeout=30)["late_ms"]
    probe.join(5)
    t = loop.timing()
    halted = f"; halted: {loop.halt_reason}" if loop.state == "halted" else ""
    print(f"loop alone, {args.plant} plant, {args.seconds:.0f} s at {cfg.control.rate_hz:.0f} Hz, "
          f"SCHED_FIFO {'on' if fifo else 'off'}, {runs} runs of Experiment 1 started, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores{halted}")
    per_10k = t["overruns"] / max(1, t["cycles"]) * 1e4
    print(f"  period median {t['period_ms']:.3f} ms; jitter p50 / p99 / max {t['jitter_ms_p50']:.3f} / "
          f"{t['jitter_ms_p99']:.3f} / {t['jitter_ms_max']:.3f} ms (target p99 <= 1 ms: ratio "
          f"{t['jitter_ms_p99'] / 1.0:.2f}); overruns {t['overruns']} in {t['cycles']} cycles "
          f"({per_10k:.1f} per 10,000; target 0); stalls {t['stalls']}")
    print(f"  reference timer probe: lateness p50 / p99 / max {percentile(late, 50):.3f} / {percentile(late, 99):.3f} / "
          f"{max(late):.3f} ms; {sum(1 for v in late if v > 1.0)} wake-ups > 1 ms, "
          f"{sum(1 for v in late if v > 10.0)} > 10 ms in {len(late)}")


if __name__ == "__main__":
    main()
