"""A longer schema-driven fuzzing run (schemathesis) of a real console on the simulator.

Starts `stewart-console serve --plant ideal --no-viewer --speed 5` on 127.0.0.1 (ephemeral port,
a temporary data directory), sends every operation of /openapi.json N positive and N negative
examples (hypothesis, not derandomized unless --derandomize) with the token, and prints the
counts: cases, status codes, per operation, failures (a 5xx, a response off its schema, an
undocumented status or content type, schema-invalid data accepted, a refused request that
changed something), the server's tracebacks and memory, then whether Experiment 1 still runs
to the ideal result on the same server.

    python bench/bench_fuzz.py [--examples 100] [--derandomize]
"""
from __future__ import annotations

import argparse
import os
import secrets
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO))

from support.console import Console  # noqa: E402
from support.fuzz import experiment1_is_ideal, fuzz  # noqa: E402


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=100, help="examples per operation and mode (default 100)")
    ap.add_argument("--derandomize", action="store_true", help="the same examples every run")
    args = ap.parse_args()
    base = Path(tempfile.mkdtemp(prefix="bench-fuzz-"))
    console = Console(base / "data", secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer", "--speed", "5"],
                      base / "console.log")
    try:
        rss0 = rss_mb(console.proc.pid)
        t0 = time.monotonic()
        result = fuzz(console, args.examples, seed_derandomize=args.derandomize)
        elapsed = time.monotonic() - t0
        rss1 = rss_mb(console.proc.pid)
        print(f"load average {os.getloadavg()[0]:.2f} (1 min), {os.cpu_count()} CPUs")
        print(f"fuzzing: {result.summary()} in {elapsed:.1f} s ({result.cases / elapsed:.1f} cases/s)")
        print(f"statuses >= 500: {sum(n for s, n in result.statuses.items() if s >= 500)}")
        for label, n in sorted(result.per_operation.items()):
            print(f"  {label:45s} {n:6d} cases")
        if result.unsatisfiable:
            print(f"no negative data possible: {', '.join(result.unsatisfiable)}")
        for failure in result.failures[:50]:
            print("FAILURE", failure)
        log = console.log()
        tracebacks = log.count("Traceback (most recent call last)")
        print(f"tracebacks in the server log: {tracebacks}")
        print(f"server RSS: {rss0:.0f} MB before, {rss1:.0f} MB after")
        metrics = experiment1_is_ideal(console)
        print(f"Experiment 1 afterwards: spread {metrics['spread_max_cm']:.2e} cm, tau {metrics['tau']:.4f} s")
        ok = not result.failures and tracebacks == 0 and metrics["spread_max_cm"] < 1e-3
        print("PASS" if ok else "FAIL")
        return 0 if ok else 1
    finally:
        console.stop()


if __name__ == "__main__":
    sys.exit(main())
