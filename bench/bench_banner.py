"""The dashboard's HALT in Debian's Chromium: the click to the banner reading halted, measured in
the page (performance.now()), against the product's 200 ms target. The browser test keeps only
the functional claim (the banner turns halted at once, within a generous bound); the figure is
this bench's.

    python bench/bench_banner.py [--trials 20] [--plant ideal]

Starts a console on loopback (the tests' launcher, tests/support/console.py) and Chromium under
Playwright, clicks HALT `trials` times (reset through the API between), prints median, p99 and
max, ms, and how many clicks were over 200 ms."""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import httpx  # noqa: E402

from support.browser import chromium  # noqa: E402
from support.console import serve  # noqa: E402
from support.dashboard import TOKEN, Page, auth, halt_latency_ms, install_halt_probe  # noqa: E402
from support.timing import p99  # noqa: E402

TARGET_MS = 200.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--plant", default="ideal")
    args = ap.parse_args()
    latencies = []
    with tempfile.TemporaryDirectory(prefix="bench-banner-") as tmp, \
            serve(Path(tmp), args.plant, TOKEN, viewer=False) as (base, _), chromium() as browser:
        d = Page(browser, base, TOKEN)
        try:
            d.wait_state("idle", "done", "parked")
            for _ in range(args.trials):
                install_halt_probe(d.page)
                d.page.click("[data-testid=halt-btn]")
                latencies.append(halt_latency_ms(d.page))
                assert httpx.post(f"{base}/api/halt/reset", headers=auth()).status_code == 200
                d.wait_state("idle", "done", "parked")
        finally:
            d.close()
    print(f"load average {os.getloadavg()[0]:.2f} (1 min), {os.cpu_count()} CPUs")
    print(f"HALT click -> banner halted over {len(latencies)} clicks: median {statistics.median(latencies):.1f} ms, "
          f"p99 {p99(latencies):.1f} ms, max {max(latencies):.1f} ms; "
          f"{sum(v > TARGET_MS for v in latencies)} over the {TARGET_MS:.0f} ms target")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
