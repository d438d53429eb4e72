"""The real-time loop alone on the simulator (jitter p99 <= 1 ms and zero overruns over 60 s).
Runs Experiment 1 back to back (computed-force gain, unbalanced payload), with the loop thread
under SCHED_FIFO when allowed; with --streams, between two runs an engage, a stream started,
fed targets for --stream-seconds and stopped. Beside it, a reference timer probe (a process that
only wakes every 10 ms at the same priority, half a period out of phase) shows the machine's own
wake-up lateness over the same time. As in the loop process, the heap built at start-up is
frozen out of the garbage collector's scans (gc.freeze) before the loop starts, and the thread
that commands the loop runs under SCHED_FIFO one level below it.

    python bench/bench_loop.py [--seconds 60] [--plant realistic|ideal] [--rate-hz 100] [--rt-priority 10]
                               [--switch-interval 0.0005] [--streams] [--stream-seconds 1]

--rate-hz sets control.rate_hz (default: the configuration's, 100 Hz); the rules configured in
seconds keep their meaning at that rate. Prints the period, the jitter, the overruns per 10,000
cycles, the stalls (cycles started more than safety.stall_s late) beside the probe's wake-ups as
late, the largest CPU time of one cycle and the load average. A stall during a stream halts it
(as in the console): the halt is counted, reset and the sequence goes on.
"""
from __future__ import annotations

import argparse
import gc
import math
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
from control_core.runtime.loop import ControlLoop, RunSpec, StateError  # noqa: E402
from control_core.runtime.modes import pose_from_config  # noqa: E402
from control_core.model.statics import unbalanced_payload  # noqa: E402
from control_core.planning.trajectory import preset  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_load import percentile, timer_probe  # noqa: E402


class Sequence:
    """The work of the bench's main thread: runs back to back and, with streams, between two runs
    an engage, a stream started, fed targets and stopped (the loop's state decides what is next)."""

    def __init__(self, loop: ControlLoop, traj, streams: bool, stream_s: float, period_s: float):
        self.loop, self.traj, self.streams, self.stream_s = loop, traj, streams, stream_s
        self.period_s = period_s
        self.neutral = pose_from_config(loop.cfg.motion.neutral_pose)
        self.runs = self.stream_count = self.halts = 0
        self.last = "stream"

    def tick(self) -> None:
        loop, state = self.loop, self.loop.state
        if state == "halted":
            self.halts += 1
            print(f"  halted: {loop.halt_reason}; reset")
            loop.reset()
        elif state in ("idle", "done") and self.streams and self.last == "run":
            loop.engage()
        elif state == "holding" and self.last == "run":
            self.stream()
        elif state in ("idle", "done", "holding"):
            loop.start_run(RunSpec(f"r{self.runs}", self.traj, "computed_force"))
            self.runs += 1
            self.last = "run"

    def stream(self) -> None:
        """One stream: started from holding, fed a slow 0.5 cm heave about the neutral pose, stopped."""
        loop = self.loop
        loop.stream_start()
        self.stream_count += 1
        self.last = "stream"
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.stream_s and loop.state == "streaming":
            target = self.neutral.copy()
            target[2] += 0.5 * math.sin(2 * math.pi * 0.5 * (time.monotonic() - t0))
            try:
                loop.stream_target(target, "bench")
            except StateError:   # halted (a stall) since the state was read: the next tick resets
                return
            time.sleep(self.period_s)
        if loop.state == "streaming":
            loop.stream_stop()


def commands_fifo(rt_priority: int) -> None:
    """This (the commanding) thread under SCHED_FIFO one level below the loop, as the loop process's
    command thread runs: at normal priority, preempted by another process while it holds the GIL
    (building a run's reference table), it would stall the loop behind it (a priority inversion)."""
    if rt_priority > 1:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority - 1))
        except (AttributeError, OSError):
            pass


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="duration, s (default 60)")
    p.add_argument("--plant", choices=("ideal", "realistic"), default="realistic")
    p.add_argument("--rate-hz", type=float, default=None, help="control.rate_hz (default: the configuration's)")
    p.add_argument("--rt-priority", type=int, default=10, help="SCHED_FIFO priority (0: normal scheduling)")
    p.add_argument("--switch-interval", type=float, default=0.0005,
                   help="sys.setswitchinterval, s (default 0.0005, as the console and its loop process set it)")
    p.add_argument("--streams", action="store_true", help="between two runs: engage, a stream started and stopped")
    p.add_argument("--stream-seconds", type=float, default=1.0, help="how long each stream is fed, s (default 1)")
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
    worst_cpu = [0.0]
    step = loop.step

    def timed_step():
        c = time.thread_time()
        rec = step()
        worst_cpu[0] = max(worst_cpu[0], time.thread_time() - c)
        return rec

    loop.step = timed_step

    def body() -> None:
        nonlocal fifo
        if args.rt_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
                fifo = True
            except (AttributeError, OSError):
                pass
        loop.run_realtime(stop)

    gc.collect()   # as the loop process does after start-up
    gc.freeze()
    commands_fifo(args.rt_priority)
    th = threading.Thread(target=body, name="loop")
    th.start()
    probe_results = mp.get_context("fork").Queue()
    probe = mp.get_context("fork").Process(target=timer_probe, args=(args.seconds, 0.01, args.rt_priority,
                                                                     probe_results), daemon=True)
    probe.start()
    seq = Sequence(loop, traj, args.streams, args.stream_seconds, 0.02)
    t_end = time.monotonic() + args.seconds
    while time.monotonic() < t_end:
        seq.tick()
        time.sleep(0.05)
    stop.set()
    th.join(5)
    late = probe_results.get(timeout=30)["late_ms"]
    probe.join(5)
    report(args, cfg, loop, seq, fifo, late, worst_cpu[0])


def report(args, cfg, loop: ControlLoop, seq: Sequence, fifo: bool, late: list, worst_cpu_s: float) -> None:
    t = loop.timing()
    halted = f"; halted: {loop.halt_reason}" if loop.state == "halted" else ""
    streams = f", {seq.stream_count} streams started and stopped" if args.streams else ""
    print(f"loop alone, {args.plant} plant, {args.seconds:.0f} s at {cfg.control.rate_hz:.0f} Hz, "
          f"SCHED_FIFO {'on' if fifo else 'off'}, {seq.runs} runs of Experiment 1 started{streams}, "
          f"{seq.halts} halts, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores{halted}")
    per_10k = t["overruns"] / max(1, t["cycles"]) * 1e4
    print(f"  period median {t['period_ms']:.3f} ms; jitter p50 / p99 / max {t['jitter_ms_p50']:.3f} / "
          f"{t['jitter_ms_p99']:.3f} / {t['jitter_ms_max']:.3f} ms (target p99 <= 1 ms: ratio "
          f"{t['jitter_ms_p99'] / 1.0:.2f}); overruns {t['overruns']} in {t['cycles']} cycles "
          f"({per_10k:.1f} per 10,000; target 0); stalls {t['stalls']}; largest CPU time of one cycle "
          f"{worst_cpu_s * 1e3:.2f} ms")
    stall_ms = cfg.safety.stall_s * 1e3
    print(f"  reference timer probe: lateness p50 / p99 / max {percentile(late, 50):.3f} / {percentile(late, 99):.3f} / "
          f"{max(late):.3f} ms; {sum(1 for v in late if v > 1.0)} wake-ups > 1 ms, "
          f"{sum(1 for v in late if v > 10.0)} > 10 ms, {sum(1 for v in late if v > stall_ms)} > the stall "
          f"limit {stall_ms:.0f} ms in {len(late)}")


if __name__ == "__main__":
    main()
