"""Unfinished request heads against the console's main port (slowloris): HEADS connections each send
part of a request head and never finish it (a process of its own opens them, and with --reopen
reopens each one the console closes, server/api/http_guard.py) while POST /api/halt is timed from the client, each on a new
connection.

Target: every halt answered (200), halt p99 <= 50 ms.

    python bench/bench_slowloris.py [--heads 300] [--halts 200] [--reopen] [-- serve options]
"""
from __future__ import annotations

import argparse
import os
import secrets
import socket
import sys
import tempfile
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _console import start_console, stop_console  # noqa: E402

PARTIAL_HEAD = b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: "


def _attacker(port: int, heads: int, reopen: bool, stop, counts) -> None:
    """Keep `heads` unfinished heads open; count the connections opened and those the console closed."""
    socks: list[socket.socket] = []
    while not stop.is_set():
        alive = []
        for s in socks:
            try:
                s.setblocking(False)
                gone = s.recv(1) == b""
            except BlockingIOError:
                gone = False
            except OSError:
                gone = True
            if gone:
                counts["closed_by_console"] += 1
                s.close()
            else:
                alive.append(s)
        socks = alive
        while len(socks) < heads and not stop.is_set() and (reopen or counts["opened"] < heads):
            try:
                s = socket.create_connection(("127.0.0.1", port), timeout=2)
                s.sendall(PARTIAL_HEAD)
            except OSError:
                counts["connect_failed"] += 1
                break
            socks.append(s)
            counts["opened"] += 1
        counts["open_now"] = len(socks)
        stop.wait(0.05)
    for s in socks:
        s.close()


def _halt(port: int) -> int | str:
    """POST /api/halt on a new connection (a raw socket: no client library's setup is timed);
    the answer's status."""
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(b"POST /api/halt HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 0\r\n"
                  b"Connection: close\r\n\r\n")
        answer = b""
        while b"\r\n" not in answer:
            chunk = s.recv(4096)
            if not chunk:
                return "closed"
            answer += chunk
    return int(answer.split(b" ", 2)[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--heads", type=int, default=300)
    ap.add_argument("--halts", type=int, default=200)
    ap.add_argument("--reopen", action="store_true",
                    help="reopen every connection the console closes (a churn of connections) instead of "
                         "opening HEADS once and holding them")
    ap.add_argument("serve_options", nargs="*")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        console = start_console(Path(tmp), secrets.token_urlsafe(24), "ideal", False, args.serve_options)
        manager = mp.Manager()
        stop, counts = manager.Event(), manager.dict(opened=0, closed_by_console=0, connect_failed=0, open_now=0)
        attacker = mp.Process(target=_attacker, args=(console.port, args.heads, args.reopen, stop, counts), daemon=True)
        try:
            attacker.start()
            deadline = time.monotonic() + 30
            while counts["opened"] < args.heads and time.monotonic() < deadline:
                time.sleep(0.05)
            times, failed, statuses = [], 0, {}
            for _ in range(args.halts):
                t0 = time.perf_counter()
                try:
                    status = _halt(console.port)
                except OSError as exc:
                    status = type(exc).__name__
                ok = status == 200
                statuses[status] = statuses.get(status, 0) + 1
                times.append(time.perf_counter() - t0)
                failed += not ok
                time.sleep(0.02)
        finally:
            stop.set()
            attacker.join(5)
            stop_console(console.proc)
        counts = dict(counts)
    ms = np.array(times) * 1000
    print(f"load average {os.getloadavg()[0]:.1f}; {args.heads} unfinished request heads from 127.0.0.1, "
          f"{'reopened when closed' if args.reopen else 'opened once'} "
          f"({counts['opened']} opened, {counts['closed_by_console']} closed by the console, "
          f"{counts['connect_failed']} connects failed)")
    print(f"halts: {len(times)}, answers {statuses}; p50 {np.percentile(ms, 50):.1f} ms, "
          f"p99 {np.percentile(ms, 99):.1f} ms, max {ms.max():.1f} ms")
    return 0 if failed == 0 and np.percentile(ms, 99) <= 50 else 1


if __name__ == "__main__":
    sys.exit(main())
