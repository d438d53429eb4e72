"""`stewart-console halt`: the emergency halt from a terminal, through the halt port first
(server/halt/port.py: it answers whatever the main server is doing), the main port's
POST /api/halt second. No token needed. Standard library only, so it starts fast."""
from __future__ import annotations

import argparse
import http.client
import json
import sys
import time


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "halt", help="emergency halt of a running console",
        description="Emergency halt: POST /api/halt on the console's halt port, else on its main port. "
                    "Exit status 0 when the console answered halted, 1 when neither port did.")
    p.add_argument("--host", default="127.0.0.1", help="the console's host (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="the console's main port (default 8000)")
    p.add_argument("--halt-port", type=int, default=None, metavar="PORT",
                   help="the console's halt port (default --port + 1; 0: main port only)")
    p.add_argument("--timeout", type=float, default=1.0, metavar="S",
                   help="seconds to wait for each answer (default 1)")
    p.set_defaults(func=run)


def post_halt(host: str, port: int, timeout: float) -> dict:
    """POST /api/halt on host:port; the JSON answer. OSError, ValueError or RuntimeError when
    there is no 200 halted answer."""
    conn = http.client.HTTPConnection(host, port, timeout=timeout)
    try:
        conn.request("POST", "/api/halt", headers={"Content-Length": "0"})
        resp = conn.getresponse()
        body = resp.read(65536)
    finally:
        conn.close()
    if resp.status != 200:
        raise RuntimeError(f"HTTP {resp.status}: {body[:200].decode('utf-8', 'replace')}")
    data = json.loads(body)
    if not isinstance(data, dict) or data.get("state") != "halted":
        raise RuntimeError(f"unexpected answer {body[:200]!r}")
    return data


def run(args: argparse.Namespace) -> int:
    if args.timeout <= 0:
        print(f"--timeout must be positive, got {args.timeout} s", file=sys.stderr)
        return 2
    halt_port = args.port + 1 if args.halt_port is None else args.halt_port
    tries = [("halt port", halt_port)] if halt_port else []
    tries.append(("main port", args.port))
    errors = []
    for name, port in tries:
        if not 0 < port < 65536:
            errors.append(f"{name} {port}: not a TCP port")
            continue
        t0 = time.perf_counter()
        try:
            post_halt(args.host, port, args.timeout)
        except (OSError, ValueError, RuntimeError, http.client.HTTPException) as exc:
            errors.append(f"{name} http://{args.host}:{port}/api/halt: {exc or type(exc).__name__}")
            continue
        print(f"halted: the console answered on its {name} http://{args.host}:{port}/api/halt in "
              f"{(time.perf_counter() - t0) * 1e3:.1f} ms")
        for line in errors:
            print(f"  (no answer first from the {line})", file=sys.stderr)
        return 0
    print("HALT NOT CONFIRMED: " + "; ".join(errors), file=sys.stderr)
    return 1
