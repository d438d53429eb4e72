"""Benchmark: the workspace map, 100 × 100 poses (target ≤ 200 ms at the endpoint).

Times control_core.safety.workspace.workspace_map directly for each plane, then
GET /api/workspace/map?resolution=100 of a real `stewart-console serve --plant ideal` on loopback
(the tests' launcher), end to end over HTTP (request to parsed JSON) and as the server reports it
(`elapsed_ms`, the worker's time), through the neutral pose, with the paper's unbalanced payload in force. While maps are
computed, GET /api/health is timed alongside: the map runs in a worker, so the event loop keeps
answering.

    python bench/bench_workspace.py [--runs 15] [--resolution 100]

Prints medians (and min/max), ms, the largest /api/health answer time during the maps, and the
load average before and after.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import httpx  # noqa: E402

from control_core.config import load_config  # noqa: E402
from control_core.model.kinematics import Geometry  # noqa: E402
from control_core.model.statics import unbalanced_payload  # noqa: E402
from control_core.safety.workspace import PLANES, workspace_map  # noqa: E402
from support.console import serve  # noqa: E402
from support.dashboard import TOKEN, auth  # noqa: E402
from support.runs import unbalanced_document  # noqa: E402

TARGET_MS = 200.0


def _line(label: str, ms: list[float]) -> float:
    med = statistics.median(ms)
    print(f"{label:<46} median {med:7.1f} ms  (min {min(ms):7.1f}, max {max(ms):7.1f}, n {len(ms)})")
    return med


def kernel(runs: int, resolution: int) -> None:
    cfg = load_config()
    geom = Geometry.from_config(cfg)
    payload = unbalanced_payload(geom)
    at = [float(v) for v in cfg.motion.neutral_pose]
    for plane in PLANES:
        workspace_map(cfg, geom, payload, at, plane, resolution)   # warm up
        ms = []
        for _ in range(runs):
            t0 = time.perf_counter()
            workspace_map(cfg, geom, payload, at, plane, resolution)
            ms.append((time.perf_counter() - t0) * 1e3)
        _line(f"kernel {plane} {resolution}x{resolution}", ms)


def endpoint(runs: int, resolution: int) -> float:
    with tempfile.TemporaryDirectory(prefix="bench-workspace-") as tmp, \
            serve(Path(tmp), "ideal", TOKEN, viewer=False) as (base, _), httpx.Client(base_url=base, timeout=30) as c:
        assert c.put("/api/payload", json=unbalanced_document(), headers=auth()).status_code == 200
        health: list[float] = []
        stop = threading.Event()

        def probe() -> None:
            with httpx.Client(base_url=base, timeout=30) as h:
                while not stop.is_set():
                    t0 = time.perf_counter()
                    h.get("/api/health")
                    health.append((time.perf_counter() - t0) * 1e3)
                    time.sleep(0.02)

        # Through the neutral pose (mid-stroke, most of the grid reachable: the costliest map); the
        # console rests retracted, where a plane through the current pose is mostly unreachable.
        at = ",".join(str(float(v)) for v in load_config().motion.neutral_pose)
        total, server = [], []
        c.get("/api/workspace/map", params={"resolution": resolution, "at": at})   # warm up
        thread = threading.Thread(target=probe, daemon=True)
        thread.start()
        try:
            for i in range(runs):
                plane = list(PLANES)[i % len(PLANES)]
                t0 = time.perf_counter()
                r = c.get("/api/workspace/map", params={"plane": plane, "resolution": resolution, "at": at})
                body = r.json()
                total.append((time.perf_counter() - t0) * 1e3)
                assert r.status_code == 200, r.text
                server.append(body["elapsed_ms"])
        finally:
            stop.set()
            thread.join(5)
        _line(f"GET /api/workspace/map {resolution}x{resolution}, HTTP", total)
        med = _line("  of which the worker (elapsed_ms)", server)
        print(f"{'GET /api/health during the maps':<46} median {statistics.median(health):7.1f} ms  "
              f"(max {max(health):7.1f}, n {len(health)})")
        return statistics.median(total) if total else med


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--resolution", type=int, default=100)
    args = ap.parse_args()
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())} ({os.cpu_count()} cores)")
    kernel(args.runs, args.resolution)
    med = endpoint(args.runs, args.resolution)
    print(f"load average after:  {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    verdict = "within" if med <= TARGET_MS else "OVER"
    print(f"endpoint median {med:.1f} ms: {verdict} the {TARGET_MS:.0f} ms target")
    return 0 if med <= TARGET_MS else 1


if __name__ == "__main__":
    sys.exit(main())
