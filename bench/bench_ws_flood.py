"""Oversized websocket messages against the console: POST /api/halt on the main port timed from
the client while clients with no token send MESSAGE-byte messages to /ws/telemetry and to the
3D view's websocket, reconnecting after each (every one is refused on its frame header: the
console's websockets bound their messages, server/api/ws_transport.py and server/viewer/viser_compat.py).
Also: the telemetry rate an honest client keeps, and the server's resident memory.

Target: halt p99 <= 50 ms; telemetry >= 20 frames/s; memory bounded.

    python bench/bench_ws_flood.py [--halts 200] [--clients 2] [--message-mb 16] [-- serve options]
"""
from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import os
import secrets
import sys
import tempfile
import threading
import time
import urllib.parse
from pathlib import Path

import httpx
import numpy as np
import viser
import websockets.sync.client as ws_client

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _console import start_console, stop_console  # noqa: E402


def _client(url: str, connect: dict, size: int, stop, sent) -> None:
    payload = b"\0" * size
    while not stop.is_set():
        try:
            with ws_client.connect(url, open_timeout=5, max_size=None, **connect) as ws:
                try:
                    ws.send(payload)
                    ws.recv(timeout=5)
                except Exception:
                    pass
            with sent.get_lock():
                sent.value += 1
        except Exception:
            time.sleep(0.01)


def _flood(url: str, clients: int, connect: dict, size: int, stop, sent) -> None:
    logging.getLogger("websockets").setLevel(logging.CRITICAL)
    threads = [threading.Thread(target=_client, args=(url, connect, size, stop, sent), daemon=True)
               for _ in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def rss_mib(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def halts(url: str, n: int) -> list[float]:
    out = []
    with httpx.Client(base_url=url, timeout=10) as c:
        for _ in range(n):
            t0 = time.perf_counter()
            assert c.post("/api/halt").status_code == 200
            out.append(time.perf_counter() - t0)
            time.sleep(0.05)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--halts", type=int, default=200)
    ap.add_argument("--clients", type=int, default=2, help="flooding clients per websocket")
    ap.add_argument("--message-mb", type=float, default=16.0)
    ap.add_argument("serve", nargs="*")
    args = ap.parse_args()
    token = secrets.token_urlsafe(24)
    with tempfile.TemporaryDirectory() as tmp:
        console = start_console(Path(tmp), token, "ideal", True, args.serve)
        try:
            view = httpx.get(console.url + "/api/viewer").json()["url"]
            vport = urllib.parse.urlsplit(view).port
            quiet = halts(console.url, 50)
            mem0 = rss_mib(console.proc.pid)
            ctx = mp.get_context("spawn")
            stop = ctx.Event()
            sent_tel, sent_view = ctx.Value("i", 0), ctx.Value("i", 0)
            size = int(args.message_mb * 1024 * 1024)
            procs = [ctx.Process(target=_flood, args=(console.url.replace("http", "ws") + "/ws/telemetry",
                                                      args.clients, {}, size, stop, sent_tel), daemon=True),
                     ctx.Process(target=_flood, args=(f"ws://127.0.0.1:{vport}", args.clients,
                                                      {"subprotocols": [f"viser-v{viser.__version__}"],
                                                       "additional_headers": {"Origin": f"http://127.0.0.1:{vport}"}},
                                                      size, stop, sent_view), daemon=True)]
            for p in procs:
                p.start()
            while sent_tel.value < 2 or sent_view.value < 2:
                time.sleep(0.05)
            frames = []
            done = threading.Event()

            def watch():
                with ws_client.connect(console.url.replace("http", "ws") + "/ws/telemetry") as tel:
                    while not done.is_set():
                        frames.append(time.monotonic())
                        json.loads(tel.recv(timeout=5))

            w = threading.Thread(target=watch, daemon=True)
            w.start()
            t0, n0 = time.monotonic(), (sent_tel.value, sent_view.value)
            loaded = halts(console.url, args.halts)
            t1 = time.monotonic()
            mem1 = rss_mib(console.proc.pid)
            done.set()
            stop.set()
            for p in procs:
                p.join(15)
            rate = sum(1 for t in frames if t0 <= t <= t1) / (t1 - t0)
            q = lambda xs, p: float(np.percentile(xs, p)) * 1e3  # noqa: E731
            print(f"load average {os.getloadavg()[0]:.1f}")
            print(f"halt, main port, quiet: p50 {q(quiet, 50):.1f} ms, p99 {q(quiet, 99):.1f} ms")
            print(f"halt, main port, {args.message_mb:g} MB messages ({sent_tel.value - n0[0]} to /ws/telemetry, "
                  f"{sent_view.value - n0[1]} to the 3D view in {t1 - t0:.1f} s): p50 {q(loaded, 50):.1f} ms, "
                  f"p99 {q(loaded, 99):.1f} ms, max {max(loaded) * 1e3:.1f} ms")
            print(f"telemetry to an honest client: {rate:.1f} frames/s; server memory {mem0:.0f} → {mem1:.0f} MiB")
        finally:
            stop_console(console.proc)


if __name__ == "__main__":
    main()
