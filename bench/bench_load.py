"""The console under hostile load: many websocket clients, some of which never read, and a
steady REST load, during a run.

Targets: 50 websocket clients (5 of them never reading) + 200 REST requests/s for 60 s during a
run: 0 loop overruns, jitter p99 <= 1 ms, >= 20 frames/s to every reading client, POST /api/halt
answered <= 20 ms p99 and effective the next cycle, server memory growth bounded. The halt is
timed on both endpoints: POST /api/halt on the main port and on the halt port (server/halt/port.py).

What it does:
1. starts `stewart-console serve` (realistic plant, no 3D view unless --viewer) on 127.0.0.1 with
   a fresh data directory and starts a computed-force run of a slow trajectory that outlasts the
   measurement;
2. connects the reading clients (each counts its frames) and the never-reading ones (a websocket
   handshake by hand, then nothing: the console must drop them; each reconnects at once when
   dropped, so the pressure stays), and sends REST requests open-loop at --rps (GETs of
   state/runs/trajectories/threshold/timing/payload/events, one PUT threshold in ten);
3. after --seconds: the loop's overruns and jitter, beside those of a reference timer probe
   (a process that only wakes every 10 ms at the loop's priority: the machine's own lateness),
   the hypervisor's steal time and the loop process's page faults and context switches,
   frames/s per reading client, REST latency and
   errors, how long the console took to drop each never-reading client, the server's memory
   (RSS of the server process and of the loop process) and the console's sockets still held for
   dropped clients;
4. under the same load: a halt of the active run through the halt port (the main port's with
   --halt-port 0; its log must end with the halt cycle, the very next cycle, valves zero), then
   --halts timed halts on each endpoint in turn, each followed by a reset.

    python bench/bench_load.py [--seconds 60] [--clients 50] [--stuck 5] [--rps 200] [--halts 200]
                               [--plant realistic] [--viewer] [-- extra serve options]
"""
from __future__ import annotations

import argparse
import asyncio
import csv
import io
import math
import multiprocessing as mp
import os
import queue
import secrets
import socket
import statistics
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


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def steal_and_total_jiffies() -> tuple[int, int]:
    """(CPU time the hypervisor gave to others while this machine wanted it, all CPU time), jiffies."""
    fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    return int(fields[7]), sum(int(f) for f in fields[:8])


def process_counters(pid: int) -> dict:
    """Page faults (minor, major) and context switches (voluntary, involuntary) summed over the
    threads of a process."""
    out = {"minflt": 0, "majflt": 0, "voluntary": 0, "involuntary": 0}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            stat = (task / "stat").read_text().rsplit(")", 1)[1].split()
            status = (task / "status").read_text()
        except OSError:
            continue
        out["minflt"] += int(stat[7])
        out["majflt"] += int(stat[9])
        for line in status.splitlines():
            if line.startswith("voluntary_ctxt_switches:"):
                out["voluntary"] += int(line.split()[1])
            elif line.startswith("nonvoluntary_ctxt_switches:"):
                out["involuntary"] += int(line.split()[1])
    return out


def timer_probe(seconds: float, period: float, priority: int, results) -> None:
    """A reference for the loop's jitter: a process that does nothing but wake on absolute
    deadlines (half a period out of phase with the loop, at the loop's SCHED_FIFO priority) and
    measure its own lateness. What it sees is the machine's (scheduler, hypervisor), not the
    console's."""
    fifo = False
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            fifo = True
        except (AttributeError, OSError):
            pass
    late = []
    t0 = time.perf_counter() + period / 2
    n = 0
    while n * period < seconds:
        deadline = t0 + n * period
        now = time.perf_counter()
        if deadline > now:
            time.sleep(deadline - now)
        late.append((time.perf_counter() - deadline) * 1e3)
        n += 1
    results.put({"late_ms": late, "fifo": fifo})


def loop_process_pid(server_pid: int) -> int | None:
    """The console's control loop process: its child with a real-time thread, else its largest child."""
    kids = children(server_pid)
    for kid in kids:
        try:
            if any(int((task / "stat").read_text().rsplit(")", 1)[1].split()[38]) != 0
                   for task in Path(f"/proc/{kid}/task").iterdir()):
                return kid
        except (OSError, ValueError, IndexError):
            continue
    return max(kids, key=rss_kib, default=None)


def server_sockets(port: int) -> tuple[int, int]:
    """(connections held by the console's port, bytes queued on them for their peers)."""
    count = queued = 0
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        if int(fields[1].split(":")[1], 16) == port and fields[3] not in ("0A", "06"):  # not LISTEN, TIME_WAIT
            count += 1
            queued += int(fields[4].split(":")[0], 16)
    return count, queued


def start_server(data: Path, token: str, plant: str, viewer: bool, extra: list[str]):
    """(process, base URL, port) of a console started by `_console.start_console`."""
    console = start_console(data, token, plant, viewer, extra)
    return console.proc, console.url, console.port


def slow_trajectory(duration_s: float) -> dict:
    """z oscillating between 75 and 85 cm with a 10 s period, a little roll: a long, easy run."""
    samples = []
    for k in range(int(duration_s * 10) + 1):
        t = k * 0.1
        samples.append({"t": round(t, 6), "x": 0.0, "y": 0.0, "z": 80.0 - 5.0 * math.cos(2 * math.pi * t / 10.0),
                        "alpha": 0.0, "beta": 0.0, "gamma": 2.0 * math.sin(2 * math.pi * t / 10.0)})
    return {"name": "bench: slow oscillation", "samples": samples}


class Load:
    """Reading and never-reading websocket clients and R REST requests per second, each kind in a
    process of its own (one client process could not keep up with them all), until stopped."""

    def __init__(self, url: str, port: int, headers: dict, readers: int, stuck: int, rps: float):
        ctx = mp.get_context("fork")
        self.frames = ctx.Array("l", readers, lock=False)
        self.stop = ctx.Event()
        self.results = ctx.Queue()
        args = (url, port, headers, readers, stuck, rps, self.frames, self.stop, self.results)
        self.procs = [ctx.Process(target=_worker, args=(kind, *args), daemon=True)
                      for kind in ("readers", "stuck", "rest")]

    def start(self) -> None:
        for proc in self.procs:
            proc.start()

    def finish(self, timeout: float = 60.0) -> dict:
        self.stop.set()
        out: dict = {}
        deadline = time.monotonic() + timeout
        while len(out) < len(self.procs) and time.monotonic() < deadline:
            try:
                kind, result = self.results.get(timeout=1.0)
            except queue.Empty:
                continue
            out[kind] = result
        for proc in self.procs:
            proc.join(5)
            if proc.is_alive():
                proc.kill()
        return out


def _worker(kind, url, port, headers, readers, stuck, rps, frames, stop, results) -> None:
    ws_url = url.replace("http://", "ws://") + "/ws/telemetry"

    async def reader(i: int, drops: list) -> None:
        while not stop.is_set():
            try:
                async with websockets.connect(ws_url, max_size=2 ** 22, open_timeout=10) as ws:
                    while not stop.is_set():
                        try:
                            await asyncio.wait_for(ws.recv(), 1.0)
                        except asyncio.TimeoutError:
                            continue
                        frames[i] += 1
            except (websockets.WebSocketException, OSError, asyncio.TimeoutError):
                drops.append(i)
                await asyncio.sleep(0.1)

    async def never_reader(lifetimes: list, refused: list) -> None:
        """Handshake by hand, then never read; when the console drops it, connect again."""
        loop = asyncio.get_running_loop()
        while not stop.is_set():
            sock = socket.socket()
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            sock.setblocking(False)
            try:
                await loop.sock_connect(sock, ("127.0.0.1", port))
                await loop.sock_sendall(sock, (
                    f"GET /ws/telemetry HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                    "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                    "Sec-WebSocket-Version: 13\r\n\r\n").encode())
                head = b""
                while b"\r\n\r\n" not in head:
                    chunk = await asyncio.wait_for(loop.sock_recv(sock, 1), 10)
                    if not chunk:
                        break
                    head += chunk
                if not head.startswith(b"HTTP/1.1 101"):
                    refused.append(head[:40])
                    await asyncio.sleep(0.5)
                    continue
                mine = sock.getsockname()[1]
                t0 = time.monotonic()
                while not stop.is_set() and _held(port, mine):
                    await asyncio.sleep(0.25)
                if not stop.is_set():
                    lifetimes.append(time.monotonic() - t0)
            except (OSError, asyncio.TimeoutError) as exc:
                refused.append(type(exc).__name__)
                await asyncio.sleep(0.5)
            finally:
                sock.close()

    async def rest(latency: list, errors: dict) -> None:
        gets = ["/api/state", "/api/runs", "/api/trajectories", "/api/safety/threshold", "/api/timing",
                "/api/payload", "/api/health", "/api/config", "/api/events?limit=20"]
        limits = httpx.Limits(max_connections=64, max_keepalive_connections=32)

        async def timed(coro) -> None:
            t0 = time.perf_counter()
            try:
                r = await coro
            except httpx.HTTPError as exc:
                errors[type(exc).__name__] = errors.get(type(exc).__name__, 0) + 1
                return
            if r.status_code >= 400:
                errors[str(r.status_code)] = errors.get(str(r.status_code), 0) + 1
            latency.append((time.perf_counter() - t0) * 1e3)

        async with httpx.AsyncClient(base_url=url, headers=headers, timeout=10, limits=limits) as client:
            threshold = (await client.get("/api/safety/threshold")).json()
            period = 1.0 / rps
            start = time.perf_counter()
            pending: set[asyncio.Task] = set()
            k = 0
            while not stop.is_set():
                await asyncio.sleep(max(0.0, start + k * period - time.perf_counter()))
                if len(pending) >= 256:  # the client itself is behind: say so rather than pile up
                    errors["not sent (client behind)"] = errors.get("not sent (client behind)", 0) + 1
                    k += 1
                    continue
                coro = (client.put("/api/safety/threshold", json=threshold) if k % 10 == 9
                        else client.get(gets[k % len(gets)]))
                task = asyncio.create_task(timed(coro))
                pending.add(task)
                task.add_done_callback(pending.discard)
                k += 1
            seconds = time.perf_counter() - start
            if pending:
                await asyncio.wait(pending, timeout=5)
            # Reported before the client closes its connections (that can take long on a busy machine).
            results.put(("rest", {"latency": list(latency), "errors": dict(errors), "seconds": seconds}))

    async def main():
        if kind == "readers":
            drops: list = []
            await asyncio.gather(*(reader(i, drops) for i in range(readers)))
            return {"drops": len(drops)}
        if kind == "stuck":
            lifetimes: list = []
            refused: list = []
            await asyncio.gather(*(never_reader(lifetimes, refused) for _ in range(stuck)))
            return {"lifetimes": lifetimes, "refused": len(refused)}
        await rest([], {})
        return None

    try:
        result = asyncio.run(main())
        if result is not None:
            results.put((kind, result))
    except Exception as exc:  # say what failed instead of leaving the figures silently empty
        results.put((kind, {"error": f"{type(exc).__name__}: {exc}"}))


def _held(port: int, client_port: int) -> bool:
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        if (int(fields[1].split(":")[1], 16) == port and int(fields[2].split(":")[1], 16) == client_port
                and fields[3] != "06"):
            return True
    return False


def timer_priority(kind: str) -> str:
    """Put the calling thread at the halt timer's priority: "fifo" (SCHED_FIFO 5, below the
    console's loop and halt port; nice -10 where refused), "nice" (-10) or "normal". On a busy
    machine a timer at normal priority measures its own wait for a CPU, not the console."""
    if kind == "fifo":
        try:
            # Reset on fork: threads and processes started from here on run at normal priority.
            os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(5))
            return "SCHED_FIFO 5"
        except (AttributeError, OSError):
            kind = "nice"
    if kind == "nice":
        try:
            os.setpriority(os.PRIO_PROCESS, 0, -10)
            return "nice -10"
        except OSError:
            pass
    return "normal priority"


def halt_series(url: str, headers: dict, port_url: str | None, n: int, interval: float, priority: str,
                run_halt: bool = False) -> dict:
    """In a thread of its own at the timer's priority: one halt of the active run (through the
    halt port when there is one), or n halts on each endpoint in turn, each checked (the console
    reads halted) and followed by a reset. Round trips in ms."""
    out: dict = {"priority": timer_priority(priority), "main": [], "port": []}
    with (httpx.Client(base_url=url, timeout=30) as anon, httpx.Client(base_url=url, headers=headers, timeout=30) as auth,
          httpx.Client(timeout=30) as direct):
        ways = [("port", direct, port_url)] if port_url else []
        if run_halt:
            way, client, target = ways[0] if ways else ("main", anon, "/api/halt")
            t0 = time.perf_counter()
            r = client.post(target)
            out[way].append((time.perf_counter() - t0) * 1e3)
            assert r.status_code == 200 and r.json() == {"state": "halted"}, r.text
            out["via"] = "halt port" if way == "port" else "main port"
            return out
        ways.insert(0, ("main", anon, "/api/halt"))
        for _ in range(n):
            for way, client, target in ways:
                t0 = time.perf_counter()
                r = client.post(target)
                out[way].append((time.perf_counter() - t0) * 1e3)
                assert r.status_code == 200 and r.json() == {"state": "halted"}, r.text
                state = anon.get("/api/state").json()
                assert state["state"] == "halted", state
                r = auth.post("/api/halt/reset")
                assert r.status_code == 200, r.text
                time.sleep(interval)
    return out


def memory(pid: int) -> dict:
    kids = children(pid)
    return {"server_kib": rss_kib(pid), "loop_kib": sum(rss_kib(k) for k in kids)}


async def measure(args, url: str, port: int, pid: int, token: str) -> dict:
    headers = {"Authorization": f"Bearer {token}"}
    out: dict = {}
    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=30) as c:
        port_url = (await c.get("/api/config")).json().get("halt_url")
        out["halt_port_url"] = port_url
        traj = (await c.post("/api/trajectories", json=slow_trajectory(args.seconds + 60))).json()
        assert traj["check"]["ok"], traj["check"]["violations"][:3]
        run_id = (await c.post("/api/runs", json={"trajectory_id": traj["id"], "controller": "computed_force"})).json()["id"]
        while (await c.get("/api/state")).json()["state"] != "running":
            await asyncio.sleep(0.05)

        print("run started; connecting the clients", file=sys.stderr, flush=True)
        load = Load(url, port, headers, args.clients - args.stuck, args.stuck, args.rps)
        mem0 = memory(pid)
        load.start()
        await asyncio.sleep(3.0)  # connections up
        loop_pid = loop_process_pid(pid) or pid
        probe_results = mp.get_context("fork").Queue()
        probe = mp.get_context("fork").Process(target=timer_probe, args=(args.seconds, 0.01, args.probe_priority,
                                                                         probe_results), daemon=True)
        before = (await c.get("/api/timing")).json()
        frames_before = list(load.frames)
        mem_start = memory(pid)
        steal0, counters0 = steal_and_total_jiffies(), process_counters(loop_pid)
        t0 = time.monotonic()
        probe.start()
        print(f"load on for {args.seconds:g} s", file=sys.stderr, flush=True)
        await asyncio.sleep(args.seconds)
        after = (await c.get("/api/timing")).json()
        elapsed = time.monotonic() - t0
        steal1, counters1 = steal_and_total_jiffies(), process_counters(loop_pid)
        out["probe"] = await asyncio.to_thread(probe_results.get, True, 30)
        probe.join(5)
        out["steal_pct"] = 100.0 * (steal1[0] - steal0[0]) / max(1, steal1[1] - steal0[1])
        out["loop_counters"] = {k: counters1[k] - counters0[k] for k in counters0}
        frames = [b - a for a, b in zip(frames_before, load.frames)]
        mem_end = memory(pid)
        state = (await c.get("/api/state")).json()
        out.update(state_at_end=state["state"], halt_reason=state["halt_reason"], timing=after,
                   overruns=after["overruns"] - before["overruns"], cycles=after["cycles"] - before["cycles"],
                   seconds=elapsed, fps_min=min(frames) / elapsed, fps_median=statistics.median(frames) / elapsed,
                   fps_below_20=sum(1 for f in frames if f / elapsed < 20.0), mem0=mem0, mem_start=mem_start,
                   mem_end=mem_end, sockets=server_sockets(port))

        print("halting under the load", file=sys.stderr, flush=True)
        first = await asyncio.to_thread(halt_series, url, headers, port_url, 1, 0.0, args.timer, True)
        out["run_halt"] = {"via": first["via"], "ms": (first["port"] or first["main"])[0]}
        while (await c.get(f"/api/runs/{run_id}")).json()["status"] != "halted":
            await asyncio.sleep(0.02)
        rows = list(csv.DictReader(io.StringIO((await c.get(f"/api/runs/{run_id}/log.csv")).text)))
        last, before_last = rows[-1], rows[-2]
        out["halt_row"] = {"state": last["state"],
                           "valves_zero": all(float(last[f"u{i}_V"]) == 0.0 for i in range(1, 7)),
                           "cycles_after": round((float(last["t_s"]) - float(before_last["t_s"])) / 0.01),
                           "previous_state": before_last["state"]}
        await c.post("/api/halt/reset")
        timed = await asyncio.to_thread(halt_series, url, headers, port_url, args.halts, args.halt_interval,
                                        args.timer)
        out["halt_ms"], out["port_halt_ms"], out["timer"] = timed["main"], timed["port"], timed["priority"]
        results = await asyncio.to_thread(load.finish)
        rest = {"latency": [], "errors": {}, "seconds": math.nan, **results.get("rest", {"error": "no result"})}
        if "error" in rest:
            rest["errors"] = {**rest["errors"], rest["error"]: 1}
        out["rest_ms"], out["rest_errors"] = rest["latency"], rest["errors"]
        out["rest_rps"] = len(rest["latency"]) / rest["seconds"]
        out["stuck_lifetimes"] = results.get("stuck", {}).get("lifetimes", [])
        out["stuck_refused"] = results.get("stuck", {}).get("refused")
        out["reader_drops"] = results.get("readers", {}).get("drops")
        await asyncio.sleep(6.0)  # the last never-readers dropped
        out["sockets_after"] = server_sockets(port)
        out["mem_after"] = memory(pid)
        out["journal_events"] = len((await c.get("/api/events", params={"limit": 1000})).json())
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=60.0, help="load duration, s (default 60)")
    p.add_argument("--clients", type=int, default=50, help="websocket clients in all (default 50)")
    p.add_argument("--stuck", type=int, default=5, help="of which never read (default 5)")
    p.add_argument("--rps", type=float, default=200.0, help="REST requests per second (default 200)")
    p.add_argument("--halts", type=int, default=200, help="timed POST /api/halt under the load (default 200)")
    p.add_argument("--halt-interval", type=float, default=0.05, help="s between those halts (default 0.05)")
    p.add_argument("--timer", choices=("fifo", "nice", "normal"), default="nice",
                   help="priority of the thread that times the halts: SCHED_FIFO 5, nice -10 (default) or normal")
    p.add_argument("--plant", choices=("ideal", "realistic"), default="realistic")
    p.add_argument("--viewer", action="store_true", help="with the viser 3D view running (default: --no-viewer)")
    p.add_argument("--probe-priority", type=int, default=10,
                   help="SCHED_FIFO priority of the reference timer probe (default 10, the loop's; 0: normal)")
    p.add_argument("--server-log", type=Path, default=None, metavar="FILE",
                   help="keep a copy of the console's log (its stdout and stderr) in FILE")
    p.add_argument("serve_args", nargs="*", help="extra `stewart-console serve` options (after --)")
    args = p.parse_args(argv)

    token = secrets.token_urlsafe(24)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-load-") as tmp:
        proc, url, port = start_server(Path(tmp), token, args.plant, args.viewer, args.serve_args)
        try:
            out = asyncio.run(measure(args, url, port, proc.pid, token))
        except BaseException:
            print((Path(tmp) / "server.log").read_text(errors="replace")[-4000:], file=sys.stderr)
            raise
        finally:
            stop_console(proc)
            if args.server_log is not None:
                args.server_log.write_bytes((Path(tmp) / "server.log").read_bytes())

    t, halt, rest = out["timing"], out["halt_ms"], out["rest_ms"]
    m0, ms, me, ma = out["mem0"], out["mem_start"], out["mem_end"], out["mem_after"]
    life = out["stuck_lifetimes"]
    print(f"console under load: {args.clients} websocket clients ({args.stuck} never reading), {args.rps:g} REST "
          f"requests/s, {out['seconds']:.1f} s, plant {args.plant}, viewer {'on' if args.viewer else 'off'}, "
          f"serve {' '.join(args.serve_args) or '(defaults)'}; load average before {load_before[0]:.1f}, "
          f"after {os.getloadavg()[0]:.1f}")
    print(f"  state at the end of the load: {out['state_at_end']}"
          + (f" ({out['halt_reason']})" if out["halt_reason"] else ""))
    print(f"  loop jitter p50 / p99 / max   {t['jitter_ms_p50']:.3f} / {t['jitter_ms_p99']:.3f} / "
          f"{t['jitter_ms_max']:.3f} ms   (target p99 <= 1 ms)")
    print(f"  overruns during the load      {out['overruns']} in {out['cycles']} cycles (target 0)")
    late = out["probe"]["late_ms"]
    print(f"  reference timer probe (SCHED_FIFO {args.probe_priority if out['probe']['fifo'] else 'refused'}, "
          f"wakes only): lateness p50 / p99 / max {percentile(late, 50):.3f} / {percentile(late, 99):.3f} / "
          f"{max(late):.3f} ms; {sum(1 for v in late if v > 1.0)} wake-ups > 1 ms, "
          f"{sum(1 for v in late if v > 10.0)} > 10 ms in {len(late)}")
    lc = out["loop_counters"]
    print(f"  machine: hypervisor steal {out['steal_pct']:.2f} % of CPU time during the load; loop process: "
          f"{lc['majflt']} major / {lc['minflt']} minor page faults, {lc['involuntary']} involuntary / "
          f"{lc['voluntary']} voluntary context switches")
    print(f"  frames/s per reading client   min {out['fps_min']:.1f} / median {out['fps_median']:.1f}; "
          f"{out['fps_below_20']} client(s) below 20; reader reconnects {out['reader_drops']}")
    print(f"  never-reading clients: {len(life)} dropped, after median {percentile(life, 50):.1f} s / max "
          f"{max(life) if life else math.nan:.1f} s; {out['stuck_refused']} refused or failed connects")
    print(f"  REST: {out['rest_rps']:.1f} requests/s answered, latency p50 / p99 {percentile(rest, 50):.2f} / "
          f"{percentile(rest, 99):.2f} ms, errors {out['rest_errors'] or 0}")
    print(f"  POST /api/halt, main port ({len(halt)} halts under load) p50 / p99 / max   "
          f"{percentile(halt, 50):.2f} / {percentile(halt, 99):.2f} / {max(halt):.2f} ms   (target p99 <= 20 ms)")
    ph = out["port_halt_ms"]
    if ph:
        print(f"  POST /api/halt, halt port ({len(ph)} halts under load) p50 / p99 / max   "
              f"{percentile(ph, 50):.2f} / {percentile(ph, 99):.2f} / {max(ph):.2f} ms   (target p99 <= 20 ms)")
    else:
        print("  halt port: off")
    print(f"  (halts timed from a thread at {out['timer']})")
    h, rh = out["halt_row"], out["run_halt"]
    print(f"  halt of the active run ({rh['via']}, answered in {rh['ms']:.2f} ms): logged {h['cycles_after']} "
          f"cycle(s) after the last {h['previous_state']} row, state {h['state']}, valves zero: {h['valves_zero']}")
    print(f"  server RSS: before the clients {m0['server_kib'] / 1024:.1f} MiB, load start "
          f"{ms['server_kib'] / 1024:.1f}, load end {me['server_kib'] / 1024:.1f} (growth during the load "
          f"{(me['server_kib'] - ms['server_kib']) / 1024:+.1f} MiB), after {ma['server_kib'] / 1024:.1f}; "
          f"child processes (loop, halt port) {ms['loop_kib'] / 1024:.1f} → {me['loop_kib'] / 1024:.1f} MiB")
    print(f"  console sockets at the end of the load {out['sockets'][0]} ({out['sockets'][1]} bytes queued); "
          f"after the clients left {out['sockets_after'][0]} ({out['sockets_after'][1]} bytes queued)")
    print(f"  journal: {out['journal_events']} most recent events readable (GET /api/events?limit=1000)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
