"""The console under load: loop jitter and overruns, and the emergency-halt latency.

Speed target: "With 20 websocket clients connected and REST requests arriving at 100/s on
loopback, the loop keeps jitter p99 <= 1 ms and zero overruns over 60 s; POST /api/halt answers
in <= 20 ms p99 and the valves are zero within one cycle."

What it does:
1. starts `stewart-console serve` (realistic plant unless told otherwise) on 127.0.0.1 with a
   fresh data directory, and a computed-force run of a slow trajectory that lasts the whole
   measurement (so the loop does its full work: statics, gains, valves);
2. connects N websocket clients that read every frame, and sends REST requests open-loop at R
   per second (a mix of GET state/runs/trajectories/threshold/timing and PUT threshold);
3. after --seconds, reads GET /api/timing (the loop's own window of its last 6000 cycles = 60 s
   at 100 Hz; with --seconds below 60 the window also holds cycles from before the load) and the
   overruns counted during the load;
4. POST /api/halt during the run (the log must end with the halt cycle, the very next cycle,
   valves zero), then --halts more halts (each followed by a reset) under the same load, timed
   from the client.

    python bench/bench_server_load.py [--seconds 60] [--clients 20] [--rps 100] [--halts 200]
                                      [--plant realistic] [--viewer] [-- extra serve options]
"""
from __future__ import annotations

import argparse
import asyncio
import csv
import io
import json
import math
import secrets
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import websockets

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _console import start_console, stop_console  # noqa: E402



def percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    ordered = sorted(values)
    k = (len(ordered) - 1) * q / 100.0
    lo, hi = math.floor(k), math.ceil(k)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


def start_server(data: Path, token: str, plant: str, viewer: bool, extra: list[str]) -> tuple[subprocess.Popen, str, Path]:
    """(process, base URL, log path) of a console started by `_console.start_console`."""
    console = start_console(data, token, plant, viewer, extra, startup_s=60.0)
    return console.proc, console.url, console.log_path


def slow_trajectory(duration_s: float) -> dict:
    """z oscillating between 75 and 85 cm with a 10 s period, a little roll: a long, easy run."""
    samples = []
    n = int(duration_s * 10) + 1
    for k in range(n):
        t = k * 0.1
        samples.append({"t": round(t, 6), "x": 0.0, "y": 0.0, "z": 80.0 - 5.0 * math.cos(2 * math.pi * t / 10.0),
                        "alpha": 0.0, "beta": 0.0, "gamma": 2.0 * math.sin(2 * math.pi * t / 10.0)})
    return {"name": "bench: slow oscillation", "samples": samples}


class Load:
    """N websocket readers and R REST requests per second, until stopped."""

    def __init__(self, url: str, headers: dict, clients: int, rps: float):
        self.url, self.headers, self.clients, self.rps = url, headers, clients, rps
        self.ws_url = url.replace("http://", "ws://") + "/ws/telemetry"
        self.frames = [0] * clients
        self.rest_latency: list[float] = []
        self.rest_errors = 0
        self.stop = asyncio.Event()
        self.latest: dict = {}

    async def reader(self, i: int) -> None:
        async with websockets.connect(self.ws_url, max_size=2 ** 22) as ws:
            while not self.stop.is_set():
                try:
                    text = await asyncio.wait_for(ws.recv(), 1.0)
                except asyncio.TimeoutError:
                    continue
                self.frames[i] += 1
                if i == 0:
                    self.latest = json.loads(text)

    async def rest(self) -> None:
        gets = ["/api/state", "/api/runs", "/api/trajectories", "/api/safety/threshold", "/api/timing",
                "/api/payload", "/api/health", "/api/config", "/api/viewer"]
        async with httpx.AsyncClient(base_url=self.url, headers=self.headers, timeout=10) as client:
            threshold = (await client.get("/api/safety/threshold")).json()
            period = 1.0 / self.rps
            start = time.perf_counter()
            pending: set[asyncio.Task] = set()
            k = 0
            while not self.stop.is_set():
                due = start + k * period
                delay = due - time.perf_counter()
                if delay > 0:
                    await asyncio.sleep(delay)
                if k % 10 == 9:
                    coro = client.put("/api/safety/threshold", json=threshold)
                else:
                    coro = client.get(gets[k % len(gets)])
                task = asyncio.create_task(self._timed(coro))
                pending.add(task)
                task.add_done_callback(pending.discard)
                k += 1
            if pending:
                await asyncio.wait(pending, timeout=10)

    async def _timed(self, coro) -> None:
        t0 = time.perf_counter()
        try:
            r = await coro
            if r.status_code >= 400:
                self.rest_errors += 1
        except httpx.HTTPError:
            self.rest_errors += 1
            return
        self.rest_latency.append((time.perf_counter() - t0) * 1e3)

    def start(self) -> list[asyncio.Task]:
        return [asyncio.create_task(self.reader(i)) for i in range(self.clients)] + [asyncio.create_task(self.rest())]


async def timed_halt(client: httpx.AsyncClient) -> float:
    t0 = time.perf_counter()
    r = await client.post("/api/halt")
    dt = (time.perf_counter() - t0) * 1e3
    assert r.status_code == 200 and r.json() == {"state": "halted"}, r.text
    return dt


async def measure(args, url: str, token: str) -> dict:
    headers = {"Authorization": f"Bearer {token}"}
    out: dict = {}
    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=30) as c:
        traj = (await c.post("/api/trajectories", json=slow_trajectory(args.seconds + 30))).json()
        assert traj["check"]["ok"], traj["check"]["violations"][:3]
        run_id = (await c.post("/api/runs", json={"trajectory_id": traj["id"], "controller": "computed_force"})).json()["id"]
        while (await c.get("/api/state")).json()["state"] != "running":
            await asyncio.sleep(0.05)

        load = Load(url, headers, args.clients, args.rps)
        tasks = load.start()
        await asyncio.sleep(2.0)  # connections up
        before = (await c.get("/api/timing")).json()
        frames_before = list(load.frames)
        t0 = time.monotonic()
        await asyncio.sleep(args.seconds)
        after = (await c.get("/api/timing")).json()
        elapsed = time.monotonic() - t0
        frames = [b - a for a, b in zip(frames_before, load.frames)]
        state = (await c.get("/api/state")).json()
        out["during_load"] = {"state_at_end": state["state"], "halt_reason": state["halt_reason"]}
        out["timing"] = after
        out["overruns_during_load"] = after["overruns"] - before["overruns"]
        out["cycles_during_load"] = after["cycles"] - before["cycles"]
        out["seconds"] = elapsed
        out["ws_fps_min"] = min(frames) / elapsed
        out["ws_fps_median"] = statistics.median(frames) / elapsed

        # The halt of the active run: the log's last row is the very next cycle, valves zero.
        halts = [await timed_halt(c)]
        while (await c.get(f"/api/runs/{run_id}")).json()["status"] != "halted":
            await asyncio.sleep(0.02)
        rows = list(csv.DictReader(io.StringIO((await c.get(f"/api/runs/{run_id}/log.csv")).text)))
        last, before_last = rows[-1], rows[-2]
        out["halt_row"] = {
            "state": last["state"], "valves_zero": all(float(last[f"u{i}_V"]) == 0.0 for i in range(1, 7)),
            "cycles_after_last_running_row": round((float(last["t_s"]) - float(before_last["t_s"])) / 0.01),
            "previous_state": before_last["state"]}
        await c.post("/api/halt/reset")

        for _ in range(args.halts):
            halts.append(await timed_halt(c))
            r = await c.post("/api/halt/reset")
            assert r.status_code == 200, r.text
            await asyncio.sleep(args.halt_interval)
        out["halt_ms"] = halts
        out["rest_ms"] = list(load.rest_latency)
        out["rest_errors"] = load.rest_errors
        out["rest_rps"] = len(load.rest_latency) / (time.monotonic() - t0)
        load.stop.set()
        await asyncio.wait(tasks, timeout=10)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=60.0, help="load duration, s (default 60)")
    p.add_argument("--clients", type=int, default=20, help="websocket clients (default 20)")
    p.add_argument("--rps", type=float, default=100.0, help="REST requests per second (default 100)")
    p.add_argument("--halts", type=int, default=200, help="timed POST /api/halt after the run (default 200)")
    p.add_argument("--halt-interval", type=float, default=0.05, help="s between those halts (default 0.05)")
    p.add_argument("--plant", choices=("ideal", "realistic"), default="realistic")
    p.add_argument("--viewer", action="store_true", help="with the viser 3D view running (default: --no-viewer)")
    p.add_argument("serve_args", nargs="*", help="extra `stewart-console serve` options (after --)")
    args = p.parse_args(argv)

    token = secrets.token_urlsafe(24)
    with tempfile.TemporaryDirectory(prefix="bench-server-") as tmp:
        proc, url, log_path = start_server(Path(tmp), token, args.plant, args.viewer, args.serve_args)
        try:
            out = asyncio.run(measure(args, url, token))
        finally:
            stop_console(proc)

    t = out["timing"]
    halt, rest = out["halt_ms"], out["rest_ms"]
    print(f"console under load: {args.clients} websocket clients, {args.rps:g} REST requests/s, "
          f"{out['seconds']:.1f} s, plant {args.plant}, viewer {'on' if args.viewer else 'off'}, "
          f"serve {' '.join(args.serve_args) or '(defaults)'}")
    print(f"  state at the end of the load: {out['during_load']['state_at_end']}"
          + (f" ({out['during_load']['halt_reason']})" if out['during_load']['halt_reason'] else ""))
    print(f"  loop period median      {t['period_ms']:.3f} ms over its last {min(t['cycles'], 6000)} cycles")
    print(f"  loop jitter p50 / p99 / max   {t['jitter_ms_p50']:.3f} / {t['jitter_ms_p99']:.3f} / "
          f"{t['jitter_ms_max']:.3f} ms   (target p99 <= 1 ms: ratio {t['jitter_ms_p99'] / 1.0:.2f})")
    print(f"  overruns during the load      {out['overruns_during_load']} in {out['cycles_during_load']} cycles "
          f"(target 0)")
    print(f"  websocket frames/s per client min / median   {out['ws_fps_min']:.1f} / {out['ws_fps_median']:.1f}")
    print(f"  REST: {out['rest_rps']:.1f} requests/s answered, latency p50 / p99 {percentile(rest, 50):.2f} / "
          f"{percentile(rest, 99):.2f} ms, errors {out['rest_errors']}")
    print(f"  POST /api/halt ({len(halt)} halts) latency p50 / p99 / max   {percentile(halt, 50):.2f} / "
          f"{percentile(halt, 99):.2f} / {max(halt):.2f} ms   (target p99 <= 20 ms: ratio "
          f"{percentile(halt, 99) / 20.0:.2f})")
    h = out["halt_row"]
    print(f"  halt of the active run: logged {h['cycles_after_last_running_row']} cycle(s) after the last "
          f"{h['previous_state']} row, state {h['state']}, valves zero: {h['valves_zero']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
