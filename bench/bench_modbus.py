"""One control cycle's Modbus TCP round trip on loopback: ModbusTcpDriver ↔ Modbus emulator.

    python bench/bench_modbus.py [--cycles N] [--plant ideal|realistic] [--async-client]

Measures, against the 10 ms control period, one cycle's I/O as the loop does it: ``read()`` (one
request for input registers 0-10, function 4) then ``write(u)`` (one request for holding
registers 0-7, function 16), the emulator in lockstep (it advances the plant one period per
write) in another process, as a real I/O unit would be, and in-process (a thread of this
process, sharing the GIL). With --async-client, the same two requests through pymodbus'
asyncio client, for the choice of the synchronous one. Prints median, p99 and max, and the
machine's load average (the machine may be shared).
"""
from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from control_core.config import load_config  # noqa: E402
from control_core.hardware.modbus.driver import ModbusTcpDriver  # noqa: E402
from control_core.hardware.modbus.emulator import ModbusEmulator  # noqa: E402
from control_core.hardware.sim.driver import SimulatorDriver  # noqa: E402


def realtime(pid: int = 0) -> bool:
    """SCHED_FIFO 10 for every thread of `pid` (0: this thread) when the machine allows it, as the
    console's loop runs (``serve --rt-priority``) and as a real unit is a device of its own."""
    tids = [0] if pid == 0 else [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(10))
    except (AttributeError, OSError):
        return False
    return True


def pct(a, q: float) -> float:
    return float(np.percentile(a, q))


def serve(args) -> int:
    """Child process: a lockstep emulator; prints its port, runs until stdin closes."""
    cfg = load_config()
    emu = ModbusEmulator(cfg, SimulatorDriver(cfg, plant=args.plant, seed=1), port=0, lockstep=True,
                         watchdog_s=5.0).start()
    print(emu.port, flush=True)
    sys.stdin.read()
    emu.stop()
    return 0


CPU: dict[str, float] = {}   # the client's own CPU time per cycle, s (thread time: no waiting)


def cycles(port: int, n: int, cfg, name: str = "sync") -> np.ndarray:
    """n cycles of read() + write(u) through the driver, s each."""
    out = np.empty(n)
    u = np.full(6, 0.5)   # the sign alternates each cycle: the platform stays where it is
    with ModbusTcpDriver.from_config(cfg, "127.0.0.1", port) as d:
        for i in range(50):   # warm-up
            d.read()
            d.write(u if i % 2 else -u)
        cpu0 = time.thread_time()
        for i in range(n):
            t0 = time.perf_counter()
            f = d.read()
            d.write(u if i % 2 else -u)
            out[i] = time.perf_counter() - t0
            if f.fault is not None:
                raise RuntimeError(f"fault during the bench: {f.fault}")
        CPU[name] = (time.thread_time() - cpu0) / n
    return out


def sync_raw_cycles(port: int, n: int) -> np.ndarray:
    """The same two requests through pymodbus' synchronous client alone (no driver)."""
    from pymodbus.client import ModbusTcpClient

    client = ModbusTcpClient("127.0.0.1", port=port, timeout=1.0, retries=0)
    client.connect()
    out = np.empty(n)
    try:
        for i in range(n + 50):
            if i == 50:
                cpu0 = time.thread_time()
            t0 = time.perf_counter()
            client.read_input_registers(0, count=11, device_id=1)
            client.write_registers(0, [0] * 6 + [0, i % 65536], device_id=1)
            if i >= 50:
                out[i - 50] = time.perf_counter() - t0
    finally:
        CPU["sync_raw"] = (time.thread_time() - cpu0) / n
        client.close()
    return out


def async_cycles(port: int, n: int) -> np.ndarray:
    from pymodbus.client import AsyncModbusTcpClient

    async def run() -> np.ndarray:
        client = AsyncModbusTcpClient("127.0.0.1", port=port, timeout=1.0, retries=0)
        await client.connect()
        out = np.empty(n)
        try:
            for i in range(n + 50):
                if i == 50:
                    cpu0 = time.thread_time()
                t0 = time.perf_counter()
                await client.read_input_registers(0, count=11, device_id=1)
                await client.write_registers(0, [0] * 6 + [0, i % 65536], device_id=1)
                if i >= 50:
                    out[i - 50] = time.perf_counter() - t0
        finally:
            CPU["async"] = (time.thread_time() - cpu0) / n
            client.close()
        return out
    return asyncio.run(run())


def report(name: str, rtt: np.ndarray, period: float) -> None:
    ms = rtt * 1e3
    print(f"  {name}: median {np.median(ms):.3f} ms, p99 {pct(ms, 99):.3f} ms, max {ms.max():.3f} ms "
          f"(p99 = {pct(rtt, 99) / period * 100:.1f} % of the {period * 1e3:g} ms period)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--plant", choices=("ideal", "realistic"), default="ideal")
    ap.add_argument("--async-client", action="store_true", help="also time pymodbus' asyncio client")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        return serve(args)
    base = load_config()
    data = base.model_dump()
    data["hardware"]["modbus"]["timeout_ms"] = 1000.0   # measure, never fault
    from control_core.config import config_from_dict
    cfg = config_from_dict(data)
    period = 1.0 / cfg.control.rate_hz
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} on {os.cpu_count()} CPUs; "
          f"{args.cycles} cycles, {args.plant} plant, lockstep")
    print("one cycle = read(input registers 0-10) + write(holding registers 0-7), synchronous client:")
    proc = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--serve", "--plant", args.plant],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        port = int(proc.stdout.readline())
        rt = realtime() and realtime(proc.pid)
        print(f"  SCHED_FIFO for the client and the emulator process: {'yes' if rt else 'refused (normal priority)'}")
        rtt = cycles(port, args.cycles, cfg)
        report("emulator in another process", rtt, period)
        if args.async_client:
            report("the two requests alone, pymodbus synchronous client", sync_raw_cycles(port, args.cycles), period)
            report("the two requests alone, pymodbus asyncio client", async_cycles(port, args.cycles), period)
            print(f"  the client's own CPU time per cycle: the driver {CPU['sync'] * 1e6:.0f} µs; the two "
                  f"requests alone: synchronous {CPU['sync_raw'] * 1e6:.0f} µs, asyncio {CPU['async'] * 1e6:.0f} µs")
    finally:
        proc.stdin.close()
        proc.wait(10)
    emu = ModbusEmulator(cfg, SimulatorDriver(cfg, plant=args.plant, seed=1), port=0, lockstep=True,
                         watchdog_s=5.0).start()
    try:
        report("emulator in-process (thread)", cycles(emu.port, args.cycles, cfg), period)
    finally:
        emu.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
