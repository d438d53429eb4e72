"""The real-time loop alone on the simulator, at 100 Hz and at 1 kHz: jitter p99 <= 1 ms, zero
overruns, and no stall of its own (every stall coincides with a host pause a reference probe saw).
For each rate: Experiment 1 runs back to back (computed-force gain, unbalanced payload), with the
loop thread under SCHED_FIFO when allowed, and between two runs an engage, a stream started, fed
targets for --stream-seconds and stopped (--no-streams: runs only). As in the loop process, the
heap built at start-up is frozen out of the garbage collector's scans (gc.freeze) before the loop
starts, and the thread that commands the loop runs under SCHED_FIFO one level below it.

The reference: one timer probe per CPU (a process pinned to it that only wakes every --probe-ms,
one SCHED_FIFO level above the loop so the loop never delays it), which sees what the machine
does to that CPU (the hypervisor, the kernel, another real-time task), not the console. Every
gap of more than two control periods between two cycle starts is listed: when it was, what the
loop was doing and what it was commanded, how the loop's thread spent the gap (on a CPU, waiting
for one, blocked: from its schedstat), its CPU share over the second before, and whether a probe
was late at the same time by about as much as the gap's excess over one period ("seen"). A gap
the probes did not see is the loop's own unless its thread spent most of it waiting for a CPU
while using less than 90 % of one (another real-time task at its priority had the CPU: the
console's loop processes of other users, counted; the probes above the loop never wait for them).

    python bench/bench_loop.py [--seconds 60] [--rate-hz 100 1000] [--plant realistic|ideal]
                               [--rt-priority 10] [--switch-interval 0.0005] [--no-streams]
                               [--stream-seconds 1] [--probe-ms 1] [--list 40] [--driver sim|udp]
                               [--unit-priority N]

--driver udp puts the plant where hardware has it, off the loop's CPU time: the UDP I/O unit
emulator in a process of its own, free-running at the rate, over an authenticated link on
loopback (the loop's thread then waits for each SENSOR frame as it does on hardware).

--rate-hz sets control.rate_hz, one 60 s measurement per rate given; the rules configured in
seconds keep their meaning at each rate. Prints, per rate, the period, the jitter, the overruns
per 10,000 cycles, the loop's stalls (cycles started more than safety.stall_s late), the gaps of
more than two periods (seen by a probe or not: the target is none unseen), the largest CPU time of
one cycle, the probes' lateness and the load average. A stall during a stream or a run halts it
(as in the console): the halt is counted, reset and the sequence goes on.
"""
from __future__ import annotations

import argparse
import gc
import math
import multiprocessing as mp
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from control_core.config import config_from_dict, load_config  # noqa: E402
from control_core.hardware.sim.driver import SimulatorDriver  # noqa: E402
from control_core.hardware.udp import UdpHardwareDriver  # noqa: E402
from control_core.hardware.udp.emulator import Emulator  # noqa: E402
from control_core.model.kinematics import Geometry  # noqa: E402
from control_core.runtime.loop import ControlLoop, RunSpec, StateError  # noqa: E402
from control_core.runtime.modes import pose_from_config  # noqa: E402
from control_core.model.statics import unbalanced_payload  # noqa: E402
from control_core.planning.trajectory import preset  # noqa: E402

#: A probe's wake-ups later than this (ms) are returned with their time (the rest only counted).
PROBE_KEEP_MS = 0.3
#: A loop busier than this share of a CPU over a second may be near the kernel's real-time budget
#: (95 %): a wait for a CPU then may be its own throttling, never counted as another task's.
RT_SHARE_OWN = 0.9


class Sequence:
    """The work of the bench's main thread: runs back to back and, with streams, between two runs
    an engage, a stream started, fed targets and stopped (the loop's state decides what is next)."""

    def __init__(self, loop: ControlLoop, traj, streams: bool, stream_s: float, period_s: float):
        self.loop, self.traj, self.streams, self.stream_s = loop, traj, streams, stream_s
        self.period_s = period_s
        self.neutral = pose_from_config(loop.cfg.motion.neutral_pose)
        self.runs = self.stream_count = self.halts = 0
        self.last = "stream"
        self.events: list[tuple[float, float, str]] = []   # (start, end perf_counter s, command)

    def command(self, name: str, call, *args):
        t0 = time.perf_counter()
        try:
            return call(*args)
        finally:
            self.events.append((t0, time.perf_counter(), name))

    def tick(self) -> None:
        loop, state = self.loop, self.loop.state
        if state == "halted":
            self.halts += 1
            print(f"  halted: {loop.halt_reason}; reset")
            self.command("reset", loop.reset)
        elif state in ("idle", "done") and self.streams and self.last == "run":
            self.command("engage", loop.engage)
        elif state == "holding" and self.last == "run":
            self.stream()
        elif state in ("idle", "done", "holding"):
            self.command("start_run", loop.start_run, RunSpec(f"r{self.runs}", self.traj, "computed_force"))
            self.runs += 1
            self.last = "run"

    def stream(self) -> None:
        """One stream: started from holding, fed a slow 0.5 cm heave about the neutral pose, stopped."""
        loop = self.loop
        self.command("stream_start", loop.stream_start)
        self.stream_count += 1
        self.last = "stream"
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.stream_s and loop.state == "streaming":
            target = self.neutral.copy()
            target[2] += 0.5 * math.sin(2 * math.pi * 0.5 * (time.monotonic() - t0))
            try:
                self.command("stream_target", loop.stream_target, target, "bench")
            except StateError:   # halted (a stall) since the state was read: the next tick resets
                return
            time.sleep(self.period_s)
        if loop.state == "streaming":
            self.command("stream_stop", loop.stream_stop)


def commands_fifo(rt_priority: int) -> None:
    """This (the commanding) thread under SCHED_FIFO one level below the loop, as the loop process's
    command thread runs: at normal priority, preempted by another process while it holds the GIL
    (building a run's reference table), it would stall the loop behind it (a priority inversion)."""
    if rt_priority > 1:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority - 1))
        except (AttributeError, OSError):
            pass


class Trace:
    """Every cycle of the loop's thread: its start and end (perf_counter s), its CPU time and the
    state it ran in, and the thread's schedstat at its start (ns on a CPU, ns waiting for one), in
    arrays allocated before the loop starts (the trace allocates nothing per cycle)."""

    def __init__(self, loop: ControlLoop, seconds: float):
        n = int(seconds * loop.cfg.control.rate_hz * 1.05) + 1000
        self.start, self.end, self.cpu = np.zeros(n), np.zeros(n), np.zeros(n)
        self.run_ns, self.wait_ns = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
        self.state: list = [None] * n
        self.n = 0
        self.fd: int | None = None
        self.loop, self.step = loop, loop.step
        loop.step = self.timed_step

    def open_schedstat(self) -> None:
        """In the loop's thread: its own schedstat (none when the kernel has no schedstats)."""
        try:
            self.fd = os.open(f"/proc/self/task/{threading.get_native_id()}/schedstat", os.O_RDONLY)
        except OSError:
            self.fd = None

    def timed_step(self):
        i = self.n
        if i >= self.start.shape[0]:
            return self.step()
        if self.fd is not None:
            run, wait = os.pread(self.fd, 64, 0).split()[:2]
            self.run_ns[i], self.wait_ns[i] = int(run), int(wait)
        c = time.thread_time()
        self.start[i] = time.perf_counter()
        rec = self.step()
        self.end[i] = time.perf_counter()
        self.cpu[i] = time.thread_time() - c
        self.state[i] = self.loop.state
        self.n = i + 1
        return rec


def cpu_probe(cpu: int, seconds: float, period: float, priority: int, results) -> None:
    """A reference for the loop's stalls on one CPU: pinned to it, one SCHED_FIFO level above the
    loop (the loop never delays it), it only wakes on absolute deadlines and notes its lateness.
    What delays it is the machine's (hypervisor, kernel, other real-time tasks), not the console's."""
    fifo = False
    try:
        os.sched_setaffinity(0, {cpu})
        if priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            fifo = True
    except (AttributeError, OSError):
        pass
    late_ms = np.zeros(int(seconds / period) + 2)
    kept: list[tuple[float, float]] = []
    t0 = time.perf_counter() + period / 2
    n = 0
    while n * period < seconds:
        deadline = t0 + n * period
        now = time.perf_counter()
        if deadline > now:
            time.sleep(deadline - now)
        late = (time.perf_counter() - deadline) * 1e3
        late_ms[n] = late
        if late > PROBE_KEEP_MS:
            kept.append((deadline, late))
        n += 1
    late_ms = late_ms[:n]
    results.put({"cpu": cpu, "fifo": fifo, "n": n, "p50": float(np.percentile(late_ms, 50)),
                 "p99": float(np.percentile(late_ms, 99)), "max": float(late_ms.max()),
                 "over_1ms": int((late_ms > 1.0).sum()), "kept": kept})


def config_at(rate_hz: float | None):
    """The configuration in force with control.rate_hz = `rate_hz` (None: as configured)."""
    cfg = load_config()
    if rate_hz is None:
        return cfg
    doc = cfg.model_dump()
    doc["control"]["rate_hz"] = rate_hz
    return config_from_dict(doc)


def measure(args, rate_hz: float | None) -> None:
    cfg = config_at(rate_hz)
    payload = unbalanced_payload(Geometry.from_config(cfg))
    traj = preset("experiment1")
    unit = None
    if args.driver == "udp":
        unit, url = spawn_unit(args, cfg.control.rate_hz)
        driver = UdpHardwareDriver.from_config(cfg, url, key=UNIT_KEY)
    else:
        driver = SimulatorDriver(cfg, plant=args.plant, payload=payload, initial_pose=traj.pose_at(0.0))
    try:
        _measure(args, cfg, driver, payload, traj, unit)
    finally:
        if unit is not None:
            driver.close()
            unit.stdin.close()
            unit.wait(10)


def _measure(args, cfg, driver, payload, traj, unit) -> None:
    loop = ControlLoop(cfg, driver, payload, record_sink=lambda rec: None)
    stop = threading.Event()
    fifo = False
    trace = Trace(loop, args.seconds)

    def body() -> None:
        nonlocal fifo
        if args.rt_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
                fifo = True
            except (AttributeError, OSError):
                pass
        trace.open_schedstat()
        loop.run_realtime(stop)

    gc.collect()   # as the loop process does after start-up
    gc.freeze()
    ctx = mp.get_context("fork")
    probe_results = ctx.Queue()
    probes = [ctx.Process(target=cpu_probe, daemon=True,
                          args=(cpu, args.seconds, args.probe_ms * 1e-3,
                                args.rt_priority + 1 if args.rt_priority > 0 else 0, probe_results))
              for cpu in sorted(os.sched_getaffinity(0))]
    for probe in probes:   # started before the commanding thread is real-time (a fork inherits it)
        probe.start()
    ours = {unit.pid} if unit is not None else set()
    foreign = foreign_realtime(args.rt_priority, ours) if args.rt_priority > 0 else 0
    commands_fifo(args.rt_priority)
    th = threading.Thread(target=body, name="loop")
    th.start()
    seq = Sequence(loop, traj, args.streams, args.stream_seconds, 0.02)
    t_end = time.monotonic() + args.seconds
    while time.monotonic() < t_end:
        seq.tick()
        time.sleep(0.05)
    stop.set()
    th.join(5)
    normal_priority()
    foreign = max(foreign, foreign_realtime(args.rt_priority, ours) if args.rt_priority > 0 else 0)
    refs = sorted((probe_results.get(timeout=30) for _ in probes), key=lambda r: r["cpu"])
    for probe in probes:
        probe.join(5)
    report(args, cfg, loop, seq, fifo, refs, trace, foreign)
    if unit is not None:
        st, ls = driver.stats(), driver.link_stats()
        print(f"  link: cycles paced by the unit's frames: {bool(driver.paces_cycle)}; frames returned "
              f"{st.get('frames_returned')}, lost {ls.get('lost')}, late {ls.get('late')}, superseded "
              f"{st.get('superseded')}, timeouts {ls.get('timeouts')}, faults {ls.get('faults') or 'none'}")


def foreign_realtime(priority: int, ours: set[int] = frozenset()) -> int:
    """Threads of other processes under SCHED_FIFO or SCHED_RR at `priority` or above (kernel
    threads aside, and the processes in `ours`): they take a CPU from the loop as the probes above
    it never see."""
    own = {os.getpid()} | {c.pid for c in mp.active_children()} | set(ours)
    count = 0
    for stat in Path("/proc").glob("[0-9]*/task/[0-9]*/stat"):
        try:
            pid = int(stat.parts[2])
            fields = stat.read_text().rsplit(")", 1)[1].split()
            policy, rt = int(fields[38]), int(fields[37])
            mm = int(fields[20])   # vsize: 0 for kernel threads
        except (OSError, ValueError, IndexError):
            continue
        if pid not in own and policy in (1, 2) and rt >= priority and mm > 0:
            count += 1
    return count


def normal_priority() -> None:
    """The commanding thread back to normal scheduling between two measurements."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


#: The key of the I/O link between the bench and its emulated unit (both ends are the bench's).
UNIT_KEY = b"bench_loop: the emulated I/O unit"


def spawn_unit(args, rate_hz: float):
    """The I/O unit emulator in a process of its own (as a real unit is a machine of its own),
    free-running at `rate_hz` with the bench's plant, payload and start pose: (process, url)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--serve-unit", "--plant", args.plant,
           "--rate-hz", str(rate_hz), "--rt-priority", str(args.unit_priority)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    port = int(proc.stdout.readline())
    return proc, f"udp://127.0.0.1:{port}"


def serve_unit(args) -> None:
    """The child of :func:`spawn_unit`: prints its port, runs until its stdin closes. Its thread
    runs under SCHED_FIFO at ``--unit-priority`` (``--rt-priority`` here)."""
    import logging
    logging.basicConfig(level=logging.ERROR)   # its watchdog trips when the bench leaves: expected
    cfg = config_at(args.rate_hz[0])
    payload = unbalanced_payload(Geometry.from_config(cfg))
    plant = SimulatorDriver(cfg, plant=args.plant, payload=payload, initial_pose=preset("experiment1").pose_at(0.0))

    def realtime() -> bool:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
            return True
        except (AttributeError, OSError):
            return False

    emu = Emulator(cfg, plant, port=0, lockstep=False, key=UNIT_KEY,
                   thread_init=realtime if args.rt_priority > 0 else None).start()
    print(emu.port, flush=True)
    sys.stdin.read()
    emu.stop()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="duration of each rate's measurement, s (default 60)")
    p.add_argument("--plant", choices=("ideal", "realistic"), default="realistic")
    p.add_argument("--rate-hz", type=float, nargs="+", default=[100.0, 1000.0],
                   help="control.rate_hz, one measurement each (default: 100 1000)")
    p.add_argument("--rt-priority", type=int, default=10, help="SCHED_FIFO priority (0: normal scheduling)")
    p.add_argument("--switch-interval", type=float, default=0.0005,
                   help="sys.setswitchinterval, s (default 0.0005, as the console and its loop process set it)")
    p.add_argument("--streams", action=argparse.BooleanOptionalAction, default=True,
                   help="between two runs: engage, a stream started, fed and stopped (default on)")
    p.add_argument("--stream-seconds", type=float, default=1.0, help="how long each stream is fed, s (default 1)")
    p.add_argument("--probe-ms", type=float, default=1.0, help="the probes' wake-up period, ms (default 1)")
    p.add_argument("--list", type=int, default=40, help="gaps listed one per line, the largest first (default 40)")
    p.add_argument("--driver", choices=("sim", "udp"), default="sim",
                   help="sim: the simulator in the loop's thread (default); udp: the UDP I/O unit emulator "
                        "in a process of its own, free-running (the plant off the loop's CPU time, as on hardware)")
    p.add_argument("--unit-priority", type=int, default=None,
                   help="with --driver udp: the unit emulator's SCHED_FIFO priority (default: one above the loop, "
                        "as a unit with a CPU of its own: its frames never wait for the loop's cycle)")
    p.add_argument("--serve-unit", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.unit_priority is None:
        args.unit_priority = args.rt_priority + 1 if args.rt_priority > 0 else 0
    if args.serve_unit:
        serve_unit(args)
        return
    sys.setswitchinterval(args.switch_interval)   # the loop thread gets the GIL back quickly
    for rate in args.rate_hz:
        measure(args, rate)


def gaps(trace: Trace, period: float, refs: list[dict], events: list, probe_s: float,
         paced: bool = False) -> list[dict]:
    """Every gap of more than two periods between two cycle starts, with how it was spent. A probe
    saw it when one was late meanwhile by at least half the gap's excess over one period, and by
    at least that excess less one probe period (a pause of the machine as long as the excess).
    With cycles `paced` by the I/O unit's frames, an unseen gap the loop's thread spent blocked
    for at least half its excess was a wait in its read for the unit's next frame: the unit's."""
    n = trace.n
    start = trace.start[:n]
    late = [(d, d + ms * 1e-3, ms, r["cpu"]) for r in refs for d, ms in r["kept"]]
    have_sched = trace.fd is not None
    out = []
    for i in np.nonzero(np.diff(start) > 2 * period)[0]:
        a, b = start[i], start[i + 1]
        gap = b - a
        seen = max(((ms, cpu) for d0, d1, ms, cpu in late if d1 >= a and d0 <= b), default=(0.0, None))
        g = {"t": a - start[0], "gap": gap, "state": trace.state[i], "cycle_wall": trace.end[i] - a,
             "cycle_cpu": trace.cpu[i], "probe_ms": seen[0], "probe_cpu": seen[1],
             "seen": seen[0] * 1e-3 >= max(0.5 * (gap - period), gap - period - probe_s),
             "commands": sorted({name for t0, t1, name in events if t1 >= a and t0 <= b})}
        if have_sched:
            ran = (trace.run_ns[i + 1] - trace.run_ns[i]) * 1e-9
            waited = (trace.wait_ns[i + 1] - trace.wait_ns[i]) * 1e-9
            j = int(np.searchsorted(start, a - 1.0))
            share = (trace.run_ns[i] - trace.run_ns[j]) * 1e-9 / max(1e-9, a - start[j])
            blocked = max(0.0, gap - ran - waited)
            behind = not g["seen"] and waited >= 0.5 * (gap - period) and share < RT_SHARE_OWN
            g.update(ran=ran, waited=waited, blocked=blocked, share=share, behind=behind,
                     unit=paced and not g["seen"] and not behind and blocked >= 0.5 * (gap - period))
        out.append(g)
    return out


def report(args, cfg, loop: ControlLoop, seq: Sequence, fifo: bool, refs: list[dict], trace: Trace,
           foreign: int) -> None:
    t = loop.timing()
    halted = f"; halted: {loop.halt_reason}" if loop.state == "halted" else ""
    streams = f", {seq.stream_count} streams started and stopped" if args.streams else ""
    where = ("simulated in its thread" if args.driver == "sim"
             else "over UDP to the unit emulator in its own process")
    print(f"loop alone, {args.plant} plant {where}, {args.seconds:.0f} s at {cfg.control.rate_hz:.0f} Hz, "
          f"SCHED_FIFO {'on' if fifo else 'off'}, {seq.runs} runs of Experiment 1 started{streams}, "
          f"{seq.halts} halts, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores{halted}")
    per_10k = t["overruns"] / max(1, t["cycles"]) * 1e4
    cpu = trace.cpu[:trace.n]
    print(f"  period median {t['period_ms']:.3f} ms; jitter p50 / p99 / max {t['jitter_ms_p50']:.3f} / "
          f"{t['jitter_ms_p99']:.3f} / {t['jitter_ms_max']:.3f} ms (target p99 <= 1 ms: ratio "
          f"{t['jitter_ms_p99'] / 1.0:.2f}); overruns {t['overruns']} in {t['cycles']} cycles "
          f"({per_10k:.1f} per 10,000; target 0); stalls {t['stalls']}; CPU time of one cycle median / "
          f"p99 / max {np.median(cpu) * 1e3:.3f} / {np.percentile(cpu, 99) * 1e3:.3f} / {cpu.max() * 1e3:.2f} ms")
    for r in refs:
        print(f"  probe on CPU {r['cpu']} (every {args.probe_ms:g} ms, SCHED_FIFO {'on' if r['fifo'] else 'off'}): "
              f"lateness p50 / p99 / max {r['p50']:.3f} / {r['p99']:.3f} / {r['max']:.3f} ms, "
              f"{r['over_1ms']} wake-ups > 1 ms in {r['n']}")
    period = loop.dt
    paced = bool(getattr(loop.driver, "paces_cycle", False))
    found = gaps(trace, period, refs, seq.events, args.probe_ms * 1e-3, paced)
    unseen = [g for g in found if not g["seen"]]
    behind = [g for g in unseen if g.get("behind")]
    unit = [g for g in unseen if g.get("unit")]
    own = [g for g in unseen if not g.get("behind") and not g.get("unit")]
    long_cycles = sum(1 for g in own if g["cycle_cpu"] > period)
    print(f"  gaps > 2 periods ({2 * period * 1e3:g} ms) between cycle starts: {len(found)}, "
          f"{len(found) - len(unseen)} seen by a probe, {len(unseen)} not seen (target 0)"
          + (f", the largest {max(g['gap'] for g in unseen) * 1e3:.1f} ms" if unseen else "")
          + (f": {len(behind)} waiting for a CPU behind another real-time task (the loop under "
             f"{RT_SHARE_OWN:.0%} of a CPU; {foreign} threads of other processes at SCHED_FIFO "
             f">= {args.rt_priority} on the machine), "
             + (f"{len(unit)} waiting in the read for the unit's next frame (cycles paced by its frames), " if paced else "")
             + f"{len(own)} the loop's own"
             + (f" (the largest {max(g['gap'] for g in own) * 1e3:.1f} ms; in {long_cycles} of them the "
                f"cycle itself took more than a period of CPU time)" if own else "") if unseen else ""))
    shown = sorted(found, key=lambda g: (g["seen"], -g["gap"]))[:args.list]
    for g in sorted(shown, key=lambda g: g["t"]):
        how = (f"; thread: on a CPU {g['ran'] * 1e3:.1f}, waiting for one {g['waited'] * 1e3:.1f}, blocked "
               f"{g['blocked'] * 1e3:.1f} ms; CPU share over the second before {g['share'] * 100:.0f} %"
               if "ran" in g else "")
        probe = (f"seen (CPU {g['probe_cpu']} late {g['probe_ms']:.1f} ms)" if g["seen"] else
                 f"NOT seen (largest probe lateness then {g['probe_ms']:.2f} ms)"
                 + ("; behind another real-time task" if g.get("behind") else
                    "; waiting for the unit's frame" if g.get("unit") else "; the loop's own"))
        commands = ", ".join(g["commands"]) or "none"
        print(f"    at {g['t']:7.3f} s: {g['gap'] * 1e3:6.1f} ms in {g['state']}, cycle {g['cycle_wall'] * 1e3:.2f} ms "
              f"({g['cycle_cpu'] * 1e3:.2f} ms CPU){how}; commands meanwhile: {commands}; {probe}")
    if len(found) > len(shown):
        print(f"    ... {len(found) - len(shown)} more, all seen by a probe" if not unseen or len(unseen) <= args.list
              else f"    ... {len(found) - len(shown)} more")


if __name__ == "__main__":
    main()
