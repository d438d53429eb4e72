"""Start and stop a real `stewart-console serve` for a bench: on 127.0.0.1, an ephemeral port, a
data directory of the bench's, a known token, its log in ``<data>/server.log``. Shared by the
load, halt and server-load benches."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parent.parent
LISTENING = re.compile(r"console listening on http://127\.0\.0\.1:(\d+)")


@dataclass
class Console:
    proc: subprocess.Popen
    url: str
    port: int
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


def start_console(data: Path, token: str, plant: str, viewer: bool, extra: list[str],
                  startup_s: float = 90.0) -> Console:
    """A console on 127.0.0.1 (the 3D view on a free port, or none), answering /api/health.
    SystemExit with its log when it does not start within `startup_s`."""
    log_path = data / "server.log"
    log = open(log_path, "wb")
    cmd = [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1", "--port", "0", "--data", str(data),
           "--plant", plant, *(["--viser-port", "0"] if viewer else ["--no-viewer"]), *extra]
    proc = subprocess.Popen(cmd, cwd=REPO, env=dict(os.environ, STEWART_TOKEN=token, PYTHONUNBUFFERED="1"),
                            stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + startup_s
    while True:
        m = LISTENING.search(log_path.read_text(errors="replace"))
        if m:
            break
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise SystemExit(f"the console did not start:\n{log_path.read_text(errors='replace')}")
        time.sleep(0.05)
    console = Console(proc, f"http://127.0.0.1:{m.group(1)}", int(m.group(1)), log_path)
    while True:
        if time.monotonic() > deadline:
            stop_console(proc)
            raise SystemExit(f"the console never answered /api/health:\n{console.log()}")
        try:
            if httpx.get(console.url + "/api/health", timeout=2).status_code == 200:
                return console
        except httpx.TransportError:
            time.sleep(0.05)


def stop_console(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """Graceful stop (SIGINT, as Ctrl-C: an active run is halted and its log closed), else kill."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
