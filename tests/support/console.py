"""The one way tests and benches start a console: a real `stewart-console serve` process on
127.0.0.1 (ephemeral port, a data directory of the caller's, a known token, its log in a file),
with the options the caller needs (serve: the browser tests' console, with the 3D view)."""
from __future__ import annotations

import contextlib
import os
import re
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from support import REPO
from support.wait import wait_until

LISTENING = re.compile(r"console listening on http://127\.0\.0\.1:(\d+)")
LOOPBACK = "127.0.0.1"

#: `safety.stall_s` of the consoles the tests start without a --config of their own. The shared
#: test machine's host pauses its CPUs for up to about 50 ms now and then (bench_loop.py's
#: reference timer probe sees it with nothing else running), which the product's 20 ms limit
#: rightly calls a stall; a test of something else must not halt on it. The stall rule itself is
#: tested at its own limits (tests/test_stall.py, tests/test_halt_path.py: 200 ms stalls).
TEST_STALL_S = 0.1


def lenient_stall_config(directory: Path) -> Path:
    """config/platform.toml with ``safety.stall_s = TEST_STALL_S``, written into `directory`."""
    text, n = re.subn(r"(?m)^stall_s = [0-9.]+", f"stall_s = {TEST_STALL_S}", (REPO / "config/platform.toml").read_text())
    assert n == 1, "config/platform.toml has no safety.stall_s line"
    path = directory / "platform-test.toml"
    path.write_text(text)
    return path


def free_port() -> int:
    """A port free on 127.0.0.1 now (for a server that must be told its port in advance)."""
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def new_token() -> str:
    return secrets.token_urlsafe(24)


class Console:
    """One console server process. ``url``: http://127.0.0.1:<port>; ``ws_url``: ws://...;
    ``headers``: the Authorization header of its token.

    `args` are `serve`'s options after --host/--port/--data. Without a --config among them the
    console runs on config/platform.toml with the lenient stall limit (TEST_STALL_S) unless
    `lenient_stall` is false (a bench measures the product as configured). `new_session`: the
    process leads a session of its own (a test may kill its whole group)."""

    def __init__(self, data_dir: Path, token: str, args: list[str], log_path: Path, startup_s: float = 60.0,
                 *, lenient_stall: bool = True, new_session: bool = False, env: dict[str, str] | None = None):
        self.data_dir = data_dir
        self.token = token
        self.log_path = log_path
        env = dict(os.environ, **(env or {}), STEWART_TOKEN=token, PYTHONUNBUFFERED="1")
        if lenient_stall and "--config" not in args:
            args = ["--config", str(lenient_stall_config(log_path.parent)), *args]
        cmd = [sys.executable, "-m", "server.cli", "serve", "--host", LOOPBACK, "--port", "0",
               "--data", str(data_dir), *args]
        self._log = open(log_path, "ab")
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=new_session)
        deadline = time.monotonic() + startup_s
        port = None
        while port is None:
            if self.proc.poll() is not None:
                raise RuntimeError(f"console exited with {self.proc.returncode}:\n{self.log()}")
            if time.monotonic() > deadline:
                self.kill()
                raise RuntimeError(f"console did not start within {startup_s} s:\n{self.log()}")
            m = LISTENING.search(self.log())
            if m:
                port = int(m.group(1))
            else:
                time.sleep(0.05)
        self.port = port
        self.url = f"http://{LOOPBACK}:{port}"
        self.ws_url = f"ws://{LOOPBACK}:{port}/ws/telemetry"
        self.headers = {"Authorization": f"Bearer {token}"}
        self._wait_healthy(deadline)

    def _wait_healthy(self, deadline: float) -> None:
        while True:
            try:
                if httpx.get(self.url + "/api/health", timeout=2.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.kill()
                raise RuntimeError(f"console never answered /api/health:\n{self.log()}")
            time.sleep(0.05)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_log(self, pattern: str, timeout: float = 20.0) -> re.Match:
        """Wait until the console's log matches `pattern` (a regular expression); the match."""
        return wait_until(lambda: re.search(pattern, self.log()), timeout, what=f"/{pattern}/ in the console's log",
                          interval=0.05, detail=lambda: self.log()[-2000:])

    def client(self, auth: bool = True, timeout: float = 10.0) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=self.headers if auth else {}, timeout=timeout)

    def wait_state(self, states: tuple[str, ...], timeout: float) -> dict:
        """Poll GET /api/state until the console is in one of `states`."""
        deadline = time.monotonic() + timeout
        with self.client(auth=False) as c:
            while True:
                state = c.get("/api/state").json()
                if state["state"] in states:
                    return state
                assert time.monotonic() < deadline, (f"console still {state['state']} after {timeout} s"
                                                     f" (halt reason: {state.get('halt_reason')!r})")
                time.sleep(0.02)

    def wait_run(self, run_id: str, statuses: tuple[str, ...], timeout: float) -> dict:
        """Poll GET /api/runs/{id} until its status is one of `statuses`."""
        deadline = time.monotonic() + timeout
        with self.client(auth=False) as c:
            while True:
                run = c.get(f"/api/runs/{run_id}").json()
                if run["status"] in statuses:
                    return run
                assert time.monotonic() < deadline, f"run {run_id} still {run['status']} after {timeout} s"
                time.sleep(0.05)

    def stop(self, timeout: float = 20.0) -> int:
        """Graceful stop (SIGINT, as Ctrl-C): halts an active run, flushes, closes."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL: the process dies mid-cycle, as in a crash or a power cut of the PC."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        if not self._log.closed:
            self._log.close()


def start(base: Path, *args: str, token: str | None = None, **options) -> Console:
    """A console with its data in ``base/data`` and its log in ``base/console.log``."""
    base.mkdir(parents=True, exist_ok=True)
    return Console(base / "data", token or new_token(), list(args), base / "console.log", **options)


@contextlib.contextmanager
def running(base: Path, *args: str, token: str | None = None, **options):
    """``start`` as a context: the console, stopped (gracefully) at the end."""
    console = start(base, *args, token=token, **options)
    try:
        yield console
    finally:
        console.stop()


@contextlib.contextmanager
def serve(data: Path, plant: str, token: str, *, new_session: bool = False, viewer: bool = True):
    """A console for the browser: `plant`, the 3D view on a free port (or none), its data and its
    log (``server.log``) in `data`: (base URL, process), stopped at the end if still running."""
    args = ["--plant", plant, *(["--viser-port", str(free_port())] if viewer else ["--no-viewer"])]
    console = Console(data, token, args, data / "server.log", new_session=new_session)
    try:
        yield console.url, console.proc
    finally:
        console.stop(timeout=15)

