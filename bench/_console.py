"""Start and stop a real `stewart-console serve` for a bench, through the tests' launcher
(tests/support/console.py): on 127.0.0.1, an ephemeral port, a data directory of the bench's, a
known token, the product's own configuration (no lenient stall limit of the tests), its log in
``<data>/server.log``. Shared by the load, halt and server-load benches."""
from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from support.console import LISTENING, REPO, Console  # noqa: E402,F401


def start_console(data: Path, token: str, plant: str, viewer: bool, extra: list[str],
                  startup_s: float = 90.0) -> Console:
    """A console on 127.0.0.1 (the 3D view on a free port, or none), answering /api/health.
    SystemExit with its log when it does not start within `startup_s`."""
    args = ["--plant", plant, *(["--viser-port", "0"] if viewer else ["--no-viewer"]), *extra]
    try:
        return Console(data, token, args, data / "server.log", startup_s, lenient_stall=False)
    except RuntimeError as exc:
        raise SystemExit(f"the console did not start: {exc}") from None


def stop_console(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """Graceful stop (SIGINT, as Ctrl-C: an active run is halted and its log closed), else kill."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
