"""Round-trip latency of the hardware path on loopback: UdpHardwareDriver ↔ I/O unit emulator.

    python bench/bench_udp.py [--cycles N] [--plant null|ideal|realistic] [--free-running S]

Measures
1. encode/decode cost of the frames including their HMAC-SHA256 (µs, median), next to the
   HMAC alone, i.e. what authentication costs per frame;
2. the command→sensor cycle: driver.write(u) then driver.read() returning the SENSOR frame that
   answers that COMMAND, with the emulator in lockstep (it advances the plant one period per
   command, then replies), the emulator in another process (as a real I/O unit would be) and
   in-process (a thread of this process: shares the GIL with the loop);
3. optionally (--free-running S), the emulator in real time at 100 Hz with a loop-like client
   (read → write every cycle): the transport delay of the SENSOR frames from kernel receive
   timestamps, and lost / late counts;
4. optionally (--idle S), an idle console (ControlLoop.run_realtime, SCHED_FIFO when permitted)
   on the free-running emulator in another process (SCHED_FIFO too, as `stewart-console
   emulator` asks) for S seconds: how often it halts, and why (reset after each halt).

The ``null`` plant (default here) returns a constant sample and does no work, so figure 2 is
the transport + protocol + emulator handling alone; ``ideal``/``realistic`` add one period of
the simulator (control_core/hardware/sim/driver.py).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import timeit

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from control_core.config import Config, load_config  # noqa: E402
from control_core.hardware.udp import protocol  # noqa: E402
from control_core.hardware.interface import Driver, SensorFrame  # noqa: E402
from control_core.hardware.udp.emulator import Emulator  # noqa: E402
from control_core.hardware.udp import UdpHardwareDriver  # noqa: E402


class NullPlant(Driver):
    """A platform that never moves: a constant sample, no computation (transport-only figure)."""

    def __init__(self):
        self.n = 0

    def read(self) -> SensorFrame:
        self.n += 1
        return SensorFrame(self.n, self.n * 0.01, np.full(6, 1.0), np.zeros(3))

    def write(self, u) -> None:
        pass

    def safe(self) -> None:
        pass


def make_plant(kind: str, cfg: Config) -> Driver:
    if kind == "null":
        return NullPlant()
    from control_core.hardware.sim.driver import SimulatorDriver
    return SimulatorDriver(cfg, plant=kind, seed=1)


def pct(values, q) -> float:
    return float(np.percentile(np.asarray(values), q))


KEY = b"benchmark key of the I/O link, 32"


def bench_codec() -> None:
    keys = protocol.derive_session(KEY, b"c" * 16, b"u" * 16, 3)
    msg = protocol.SensorMsg(1, 2, 3, 4, 6, 0, 0, (0.5,) * 6, (0.1,) * 3)
    sensor = protocol.encode_sensor(keys.sensor, msg)
    command = protocol.encode_command(keys.command, 1, 2, True, [1.0] * 6)
    n = 20000
    kind = protocol.FrameType.SENSOR
    for name, fn in [("encode SENSOR", lambda: protocol.encode_sensor(keys.sensor, msg)),
                     ("decode SENSOR", lambda: protocol.decode(sensor, keys.sensor)),
                     ("encode COMMAND", lambda: protocol.encode_command(keys.command, 1, 2, True, [1.0] * 6)),
                     ("decode COMMAND", lambda: protocol.decode(command, keys.command)),
                     ("  of which MAC", lambda: protocol.verify(sensor, keys.sensor)),
                     ("decode, no MAC", lambda: protocol.decode_fields(sensor, kind))]:
        runs = [timeit.timeit(fn, number=n) / n * 1e6 for _ in range(5)]
        print(f"  {name:15s} median {np.median(runs):6.2f} µs")


def round_trips(url: str, cycles: int) -> np.ndarray:
    """Seconds from write(u) to the read() that returns the frame answering it (lockstep)."""
    rtt = []
    with UdpHardwareDriver(url, timeout=1.0, key=KEY) as d:
        f = d.read()
        if not f.valid:
            raise SystemExit(f"no SENSOR frame from {url}")
        u = np.zeros(6)
        for i in range(cycles + 200):
            u[:] = 0.001 * (i % 7)
            t0 = time.perf_counter()
            d.write(u)
            f = d.read()
            t1 = time.perf_counter()
            if not f.valid or f.fault or f.extra["cmd_ack"] != d._tx_seq:
                raise SystemExit(f"cycle {i}: no answer to command {d._tx_seq} ({f.fault})")
            if i >= 200:          # warm-up excluded
                rtt.append(t1 - t0)
        stats = d.stats()
    if stats["lost"] or stats["timeouts"]:
        print(f"  warning: lost {stats['lost']}, timeouts {stats['timeouts']}")
    return np.array(rtt)


def report(name: str, rtt: np.ndarray, period: float) -> None:
    us = rtt * 1e6
    print(f"  {name:28s} p50 {pct(us, 50):7.1f} µs  p99 {pct(us, 99):7.1f} µs  max {us.max():8.1f} µs"
          f"  (p99 = {pct(rtt, 99) / period:.3f} of the {period * 1e3:g} ms period, n = {len(rtt)})")


def serve(args) -> int:
    """Child process: a lockstep (or free-running) emulator; prints its port, runs until stdin closes."""
    import logging
    logging.basicConfig(level=logging.ERROR)   # the watchdog trips when the client leaves: expected
    cfg = load_config()

    def realtime():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
            return True
        except (AttributeError, OSError):
            return False

    emu = Emulator(cfg, make_plant(args.plant, cfg), port=0, lockstep=not args.serve_free, key=KEY,
                   thread_init=realtime if args.serve_free else None).start()
    print(emu.port, flush=True)
    sys.stdin.read()
    emu.stop()
    return 0


def spawn(args, free: bool = False):
    cmd = [sys.executable, os.path.abspath(__file__), "--serve", "--plant", args.plant]
    if free:
        cmd.append("--serve-free")
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    port = int(proc.stdout.readline())
    return proc, f"udp://127.0.0.1:{port}"


def free_running(args, seconds: float, period: float) -> None:
    proc, url = spawn(args, free=True)
    try:
        delays, waits = [], []
        with UdpHardwareDriver(url, rate_hz=1.0 / period, key=KEY) as d:
            next_t = time.monotonic()
            end = next_t + seconds
            while next_t < end:
                t0 = time.monotonic()
                f = d.read()
                waits.append(time.monotonic() - t0)
                if f.valid:
                    delays.append(f.extra["delay_s"])
                d.write(np.zeros(6))
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
            s = d.stats()
    finally:
        proc.stdin.close()
        proc.wait(5)
    d_us = np.array(delays) * 1e6
    w_ms = np.array(waits) * 1e3
    print(f"  transport delay above the smallest: p50 {pct(d_us, 50):.1f} µs, p99 {pct(d_us, 99):.1f} µs, "
          f"max {d_us.max():.1f} µs (kernel timestamps: {s['kernel_timestamps']})")
    print(f"  read() wait: p50 {pct(w_ms, 50):.2f} ms, p99 {pct(w_ms, 99):.2f} ms; frames {s['frames_returned']}, "
          f"lost {s['lost']}, late {s['late']}, superseded {s['superseded']}, timeouts {s['timeouts']}")


def idle_console(args, seconds: float) -> None:
    import threading

    from control_core.runtime.loop import ControlLoop
    from control_core.model.statics import Payload

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        rt = "SCHED_FIFO 10"
    except (AttributeError, OSError):
        rt = "normal priority"
    proc, url = spawn(args, free=True)
    cfg = load_config()
    halts: dict[str, int] = {}
    try:
        with UdpHardwareDriver.from_config(cfg, url, key=KEY) as d:
            loop = ControlLoop(cfg, d, Payload())
            stop = threading.Event()
            th = threading.Thread(target=loop.run_realtime, args=(stop,), daemon=True)
            th.start()
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                time.sleep(0.05)
                if loop.state == "halted":
                    reason = loop.halt_reason or "?"
                    halts[reason] = halts.get(reason, 0) + 1
                    loop.reset()
            stop.set()
            th.join(5)
            timing = loop.timing()
            ls = d.link_stats()
    finally:
        proc.stdin.close()
        proc.wait(5)
    print(f"  loop thread at {rt}; {timing.get('cycles')} cycles, halts {sum(halts.values())}: {halts or 'none'}")
    print(f"  link: lost {ls['lost']}, timeouts {ls['timeouts']}, late {ls['late']}, sessions {ls['sessions']}, "
          f"faults {ls['faults'] or 'none'}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--plant", choices=("null", "ideal", "realistic"), default="null")
    ap.add_argument("--free-running", type=float, default=0.0, metavar="S",
                    help="also run S seconds against a real-time emulator")
    ap.add_argument("--idle", type=float, default=0.0, metavar="S",
                    help="also run an idle console S seconds on a free-running emulator; count its halts")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--serve-free", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        return serve(args)

    cfg = load_config()
    period = 1.0 / cfg.control.rate_hz
    print(f"load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("frame codec (pure Python struct + hmac.digest SHA-256, 128-bit tag):")
    bench_codec()

    print(f"command→sensor round trip, lockstep, {args.plant} plant, {args.cycles} cycles:")
    proc, url = spawn(args)
    try:
        rtt_proc = round_trips(url, args.cycles)
    finally:
        proc.stdin.close()
        proc.wait(5)
    report("emulator in another process", rtt_proc, period)

    emu = Emulator(cfg, make_plant(args.plant, cfg), port=0, lockstep=True, key=KEY).start()
    try:
        rtt_thread = round_trips(emu.url, args.cycles)
    finally:
        emu.stop()
    report("emulator in-process (thread)", rtt_thread, period)
    print(f"  ratio in-process / other process: p50 {np.median(rtt_thread) / np.median(rtt_proc):.2f}, "
          f"p99 {pct(rtt_thread, 99) / pct(rtt_proc, 99):.2f}")
    print(f"  lockstep cycles per second (other process): {1.0 / np.median(rtt_proc):,.0f} "
          f"= {1.0 / np.median(rtt_proc) / cfg.control.rate_hz:,.0f}× real time")

    if args.free_running > 0:
        print(f"free-running emulator at {cfg.control.rate_hz:g} Hz, {args.free_running:g} s, loop-like client:")
        free_running(args, args.free_running, period)
    if args.idle > 0:
        print(f"idle console on a free-running emulator (another process), {args.idle:g} s:")
        idle_console(args, args.idle)
    return 0


if __name__ == "__main__":
    sys.exit(main())
