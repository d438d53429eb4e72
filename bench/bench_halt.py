"""The emergency halt's round trip, POST /api/halt timed from the client, in five situations, on
both endpoints: the console's main port and its halt port (a listener process of its own,
server/halt/port.py and server/halt/listener.py; `serve --halt-port 0` leaves it off and only
the main port is timed).

Target: p99 <= 20 ms under load and with the loop stalled.

1. idle: the console alone;
2. load: N websocket clients reading every frame and R REST requests per second (the mix of
   bench/bench_server_load.py);
3. upload: 100k-sample CSV trajectories uploaded one after the other (each parsed, checked off-line
   and stored) while the halts are sent;
4. stalled: the control loop process stopped (SIGSTOP) for --stall seconds (the supervisor
   declares it stalled after 1 s, kills it, and the console stays halted until a reset);
5. body: each halt carries a 6 MB body (over the 5 MB limit that answers 413 elsewhere).

Each halt is followed by a check that the console reads halted and, except while the loop is
stalled, by a reset; the halts alternate between the two endpoints. The timing thread runs at
nice -10 where permitted (--timer fifo: SCHED_FIFO 5, below the console's loop and halt port), so
that on a busy machine it measures the console, not its own wait for a CPU.

    python bench/bench_halt.py [--halts 200] [--clients 20] [--rps 100] [--stall 2.5] [--timer fifo|nice|normal]
                               [-- serve options]
"""
from __future__ import annotations

import argparse
import asyncio
import math
import multiprocessing as mp
import os
import re
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_load import timer_priority  # noqa: E402
from bench_server_load import Load, percentile, start_server  # noqa: E402

BODY_BYTES = 6 * 1024 * 1024


def csv_trajectory(samples: int) -> bytes:
    lines = ["t,x,y,z,alpha,beta,gamma"]
    for k in range(samples):
        t = k * 0.01
        lines.append(f"{t:.2f},0,0,{80 + 4 * math.sin(2 * math.pi * t / 20):.4f},0,0,"
                     f"{1.5 * math.sin(2 * math.pi * t / 30):.4f}")
    return ("\n".join(lines) + "\n").encode()


class Halter:
    """Sends timed halts from its own connection."""

    def __init__(self, url: str, headers: dict):
        self.anon = httpx.Client(base_url=url, timeout=10)
        self.auth = httpx.Client(base_url=url, headers=headers, timeout=30)
        self.port = httpx.Client(timeout=10)  # its own connection to the halt port
        self.port_url = self.anon.get("/api/config").json().get("halt_url")

    def halt(self, via_port: bool = False, **kwargs) -> float:
        client, target = (self.port, self.port_url) if via_port else (self.anon, "/api/halt")
        t0 = time.perf_counter()
        r = client.post(target, **kwargs)
        dt = (time.perf_counter() - t0) * 1e3
        if r.status_code != 200 or r.json() != {"state": "halted"}:
            raise SystemExit(f"halt answered {r.status_code}: {r.text}")
        state = self.anon.get("/api/state").json()
        if state["state"] != "halted":
            raise SystemExit(f"the console reads {state} after a halt")
        return dt

    def reset(self) -> None:
        r = self.auth.post("/api/halt/reset")
        if r.status_code != 200:
            raise SystemExit(f"reset answered {r.status_code}: {r.text}")

    def series(self, n: int, interval: float, reset: bool = True, until=None, **kwargs) -> dict[str, list[float]]:
        """n halts on each endpoint in turn (or until ``until()``): {"main": ms, "port": ms}."""
        out: dict[str, list[float]] = {"main": [], "port": []}
        ways = ("main", "port") if self.port_url else ("main",)
        while len(out["main"]) < n if until is None else not until():
            for way in ways:
                out[way].append(self.halt(via_port=way == "port", **kwargs))
                if reset:
                    self.reset()
                time.sleep(interval)
        return out


def loop_pid(log_path: Path) -> int:
    pids = re.findall(r"control loop process (\d+) started", log_path.read_text(errors="replace"))
    return int(pids[-1])


def _run_load(url: str, headers: dict, clients: int, rps: float, stop, out) -> None:
    async def main() -> None:
        load = Load(url, headers, clients, rps)
        tasks = load.start()
        while not stop.is_set():
            await asyncio.sleep(0.1)
        load.stop.set()
        await asyncio.wait(tasks, timeout=10)
        out.put((load.rest_latency, load.rest_errors))
    asyncio.run(main())


class BackgroundLoad:
    """The load in a process of its own: its event loop does not share this process's GIL with
    the thread that times the halts."""

    def __init__(self, url: str, headers: dict, clients: int, rps: float):
        ctx = mp.get_context("spawn")
        self._stop = ctx.Event()
        self._out = ctx.Queue()
        self._proc = ctx.Process(target=_run_load, args=(url, headers, clients, rps, self._stop, self._out),
                                 daemon=True)
        self._proc.start()
        time.sleep(3.0)  # process and connections up

    def stop(self) -> tuple[list[float], int]:
        self._stop.set()
        result = self._out.get(timeout=60)
        self._proc.join(10)
        return result


def summary(name: str, values: list[float]) -> str:
    if not values:
        return f"  {name:46s} (not timed)"
    return (f"  {name:46s} n={len(values):4d}  p50 {percentile(values, 50):6.2f}  p99 {percentile(values, 99):6.2f}"
            f"  max {max(values):7.2f} ms   (target p99 <= 20 ms: ratio {percentile(values, 99) / 20.0:.2f})")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--halts", type=int, default=200, help="halts per situation (default 200)")
    p.add_argument("--interval", type=float, default=0.02, help="s between halts (default 0.02)")
    p.add_argument("--clients", type=int, default=20, help="websocket clients of the load (default 20)")
    p.add_argument("--rps", type=float, default=100.0, help="REST requests per second of the load (default 100)")
    p.add_argument("--stall", type=float, default=2.5, help="s the loop process is stopped (default 2.5)")
    p.add_argument("--plant", choices=("ideal", "realistic"), default="realistic")
    p.add_argument("--timer", choices=("fifo", "nice", "normal"), default="nice",
                   help="priority of the thread that times the halts: SCHED_FIFO 5, nice -10 (default) or normal")
    p.add_argument("serve_args", nargs="*", help="extra `stewart-console serve` options (after --)")
    args = p.parse_args(argv)

    token = secrets.token_urlsafe(24)
    headers = {"Authorization": f"Bearer {token}"}
    results: dict[str, dict[str, list[float]]] = {}
    prioritised = timer_priority(args.timer)
    with tempfile.TemporaryDirectory(prefix="bench-halt-") as tmp:
        proc, url, log_path = start_server(Path(tmp), token, args.plant, False, args.serve_args)
        try:
            h = Halter(url, headers)
            h.halt()
            h.reset()
            results["idle"] = h.series(args.halts, args.interval)

            load = BackgroundLoad(url, headers, args.clients, args.rps)
            results[f"load ({args.clients} ws, {args.rps:g} req/s)"] = h.series(args.halts, args.interval)
            rest_ms, rest_errors = load.stop()

            body = csv_trajectory(100_000)
            uploads: list[float] = []
            done = threading.Event()

            def upload() -> None:
                with httpx.Client(base_url=url, headers={**headers, "Content-Type": "text/csv"}, timeout=120) as c:
                    while not done.is_set():
                        t0 = time.perf_counter()
                        r = c.post("/api/trajectories", content=body)
                        if r.status_code != 201:
                            raise SystemExit(f"upload answered {r.status_code}: {r.text[:300]}")
                        uploads.append(time.perf_counter() - t0)

            uploader = threading.Thread(target=upload, daemon=True)
            uploader.start()
            time.sleep(0.2)
            results["100k-sample CSV uploads"] = h.series(args.halts, args.interval)
            done.set()
            uploader.join(120)

            results["6 MB body"] = h.series(max(20, args.halts // 5), args.interval, content=b"x" * BODY_BYTES)

            pid = loop_pid(log_path)
            os.kill(pid, signal.SIGSTOP)
            t_end = time.monotonic() + args.stall
            try:
                results[f"loop process stopped {args.stall:g} s"] = h.series(
                    0, args.interval, reset=False, until=lambda: time.monotonic() > t_end)
            finally:
                try:
                    os.kill(pid, signal.SIGCONT)
                except ProcessLookupError:
                    pass
            reason = h.anon.get("/api/state").json()["halt_reason"]
            t0 = time.perf_counter()
            h.reset()
            restart_s = time.perf_counter() - t0
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()

    print(f"POST /api/halt round trip, plant {args.plant}, serve {' '.join(args.serve_args) or '(defaults)'}; "
          f"load average {' / '.join(f'{v:.2f}' for v in os.getloadavg())}; timing thread at "
          f"{prioritised}; halt port {h.port_url or 'off'}")
    for name, by_way in results.items():
        print(summary(f"{name}, main port", by_way["main"]))
        print(summary(f"{name}, halt port", by_way["port"]))
    print(f"  load: REST latency p50 / p99 {percentile(rest_ms, 50):.2f} / {percentile(rest_ms, 99):.2f} ms, "
          f"errors {rest_errors}")
    print(f"  uploads during the halts: {len(uploads)}, median {percentile(uploads, 50):.2f} s each")
    print(f"  stopped loop: the console read {reason!r}; the reset started a new loop process in {restart_s:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
