"""Shared fixtures: a real `stewart-console serve` process on 127.0.0.1 (ephemeral port, data
directory in tmp_path, a known token), and HTTP clients for it."""
from __future__ import annotations

import os
import re
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parent.parent
_LISTENING = re.compile(r"console listening on http://127\.0\.0\.1:(\d+)")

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


class Console:
    """One console server process. ``url``: http://127.0.0.1:<port>; ``ws_url``: ws://...;
    ``headers``: the Authorization header of its token."""

    def __init__(self, data_dir: Path, token: str, args: list[str], log_path: Path, startup_s: float = 60.0):
        self.data_dir = data_dir
        self.token = token
        self.log_path = log_path
        env = dict(os.environ, STEWART_TOKEN=token, PYTHONUNBUFFERED="1")
        if "--config" not in args:
            args = ["--config", str(lenient_stall_config(log_path.parent)), *args]
        cmd = [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1", "--port", "0",
               "--data", str(data_dir), *args]
        self._log = open(log_path, "ab")
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + startup_s
        port = None
        while port is None:
            if self.proc.poll() is not None:
                raise RuntimeError(f"console exited with {self.proc.returncode}:\n{self.log()}")
            if time.monotonic() > deadline:
                self.kill()
                raise RuntimeError(f"console did not start within {startup_s} s:\n{self.log()}")
            m = _LISTENING.search(self.log())
            if m:
                port = int(m.group(1))
            else:
                time.sleep(0.05)
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self.ws_url = f"ws://127.0.0.1:{port}/ws/telemetry"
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
                assert time.monotonic() < deadline, f"console still {state['state']} after {timeout} s"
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
        self._log.close()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL: the process dies mid-cycle, as in a crash or a power cut of the PC."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        if not self._log.closed:
            self._log.close()


@pytest.fixture
def token() -> str:
    return secrets.token_urlsafe(24)


@pytest.fixture
def start_console(tmp_path, token):
    """Factory: start_console(*args, data_dir=None) -> Console; every console is stopped at the end."""
    consoles: list[Console] = []

    def start(*args: str, data_dir: Path | None = None) -> Console:
        data = data_dir if data_dir is not None else tmp_path / "data"
        console = Console(data, token, list(args), tmp_path / f"console-{len(consoles)}.log")
        consoles.append(console)
        return console

    yield start
    for console in consoles:
        console.stop()


@pytest.fixture(scope="module")
def shared_console(tmp_path_factory):
    """One ideal-plant console for a module of tests that leave no state behind (bad inputs)."""
    base = tmp_path_factory.mktemp("shared-console")
    console = Console(base / "data", secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer"],
                      base / "console.log")
    yield console
    console.stop()


@pytest.fixture(scope="module")
def browser(request):
    """Debian's Chromium (Playwright), one per test module, with the module's ``CHROMIUM_ARGS``
    if it sets them (else tests/browser_support.py's)."""
    import browser_support

    with browser_support.chromium(getattr(request.module, "CHROMIUM_ARGS", browser_support.CHROMIUM_ARGS)) as b:
        yield b
