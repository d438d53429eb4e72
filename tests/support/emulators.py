"""The one way tests and benches start the I/O unit's emulator as a process of its own
(`stewart-console emulator`, as a real unit is a device of its own): the UDP unit or the Modbus
TCP unit, on an ephemeral port of 127.0.0.1, its log in a file; its address as the console's
--hardware URL."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

from support import REPO
from support.wait import wait_until

_URL = {"udp": re.compile(r"udp://127\.0\.0\.1:(\d+)"),
        "modbus": re.compile(r"modbus-tcp://127\.0\.0\.1:(\d+)\?unit=1")}


def realtime_priority(pid: int = 0) -> None:
    """SCHED_FIFO (priority 5) for `pid` (0: the calling process) where the machine allows it,
    as `stewart-console emulator` asks for a real unit; nothing otherwise."""
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(5))
    except (AttributeError, OSError):
        pass


def realtime_threads(pid: int | None = None, priority: int = 10) -> None:
    """SCHED_FIFO for every thread of process `pid` (None: the calling thread) where the machine
    allows it: a real unit is a device of its own; on a shared machine its stand-in and the loop
    should not wait behind other work. Without the permission they run at normal priority."""
    tids = [0] if pid is None else [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except (AttributeError, OSError):
            return


class EmulatorProcess:
    """`stewart-console emulator --protocol <protocol> --port 0 --plant <plant> <args>`, started
    and awaited until it logs its address: ``url`` (the --hardware URL), ``port``, ``proc``,
    ``log_path``. `realtime`: the emulator process at SCHED_FIFO where allowed. ``stop()``
    terminates it and returns the statistics it prints last (a JSON line), or None."""

    def __init__(self, directory: Path, *args: str, protocol: str = "udp", plant: str = "ideal",
                 realtime: bool = False, startup_s: float = 30.0, log_name: str = "emulator.log"):
        directory.mkdir(parents=True, exist_ok=True)
        self.log_path = directory / log_name
        self._log = open(self.log_path, "wb")
        cmd = [sys.executable, "-m", "server.cli", "emulator", *(["--protocol", protocol] if protocol != "udp" else []),
               "--port", "0", "--plant", plant, *args]
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=self._log, stderr=subprocess.STDOUT,
                                     preexec_fn=realtime_priority if realtime else None)
        try:
            m = wait_until(lambda: _URL[protocol].search(self.log()) or self.proc.poll() is not None,
                           startup_s, what=f"the {protocol} emulator's address in its log", interval=0.05,
                           detail=self.log)
            assert self.proc.poll() is None, f"the emulator exited with {self.proc.returncode}:\n{self.log()}"
        except BaseException:
            self.stop()
            raise
        self.url = m.group(0)
        self.port = int(m.group(1))

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout: float = 10.0) -> dict | None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if not self._log.closed:
            self._log.close()
        stats = [line for line in self.log().splitlines() if line.startswith("{")]
        return json.loads(stats[-1]) if stats else None

    def __enter__(self) -> "EmulatorProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
