"""The halt port: a listener of its own for the emergency halt, outside the console server's
event loop and outside its GIL.

``POST /api/halt`` on the console's main port is answered by uvicorn's one event loop, behind
whatever else that loop is doing (websocket frames, REST requests, uploads). The halt port is a
small process that does nothing else: it listens on its own TCP port (``serve --halt-port``,
by default the console's port + 1, on the console's host), answers a minimal HTTP/1.1
``POST /api/halt`` (or ``POST /halt``) with no token, from anywhere, and writes the halt request
straight into the control loop process's shared memory (the same halt sequence number, reason
slot and wake-up pipe as the server's own halt, server/loop_host/shared_state.py), so the loop
takes it within the cycle whatever the server process is doing. It imports only the standard
library.

What the listener reads: the request line, then the request head (the headers, up to
`MAX_HEAD_BYTES`); never a body. The halt is posted as soon as the request line names it
(before the rest of the head arrives), and answered when the head is complete: 200
``{"state": "halted"}``, as the main endpoint. A request with a body is answered and the
connection closed; what the client still sends is discarded (up to `DRAIN_MAX_BYTES` for
`DRAIN_TIMEOUT_S`) so that it can read the answer. Bounded: at most `MAX_CONNECTIONS`
connections (beyond, the oldest is dropped for the new one: a crowd of slow clients cannot keep
the next halt out), `HEAD_TIMEOUT_S` to send a head, `IDLE_TIMEOUT_S` idle between requests
of a kept-alive connection. CORS: the answer names the console's own origin (any other, ``*``),
so the dashboard (and any page) can read it; nothing is refused.

The listener itself (its HTTP, its bounds) is `server.halt.listener`. This module is the
server side: `HaltPort` starts the listener (a ``spawn`` process), supervises it (with
`server.loop_host.supervisor`, as the loop process is supervised: a listener that exits or
whose heartbeat stops for `STALE_AFTER_S` is journaled and started again, with a backoff after
failures in a row; the listening socket stays open in the server, so connections wait in its
backlog meanwhile), gives it the halt channel of each new loop process, and learns of every halt the listener
posted through a small shared board: each is journaled (source ``halt port``) and, when it
could not reach the loop directly (a loop in the server's own thread, a loop process being
replaced), passed on through ``loop.halt``, which never blocks.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import socket
import sys
import threading
import time

from .listener import (BEAT_PERIOD_S, DRAIN_MAX_BYTES, DRAIN_TIMEOUT_S, HALT_BODY, HALT_PATHS,  # re-exported
                            HALT_PORT_REASON, HEAD_TIMEOUT_S, IDLE_TIMEOUT_S, MAX_CONNECTIONS, MAX_HEAD_BYTES,
                            MAX_PENDING_OUT, Listener, LoopTarget, bind, listener_main)
from ..loop_host.shared_state import ListenerBoard
from ..loop_host.supervisor import Backoff, ProcessWatch, StartFailed, kill, start_process

__all__ = ["HaltPort", "HALT_PORT_REASON", "JOURNAL_SOURCE", "bind", "Board", "LoopTarget", "Listener", "listener_main",
           "HALT_PATHS", "HALT_BODY", "MAX_HEAD_BYTES", "MAX_CONNECTIONS", "HEAD_TIMEOUT_S", "IDLE_TIMEOUT_S",
           "DRAIN_TIMEOUT_S", "DRAIN_MAX_BYTES", "MAX_PENDING_OUT", "BEAT_PERIOD_S", "STALE_AFTER_S", "START_TIMEOUT_S"]

log = logging.getLogger(__name__)

JOURNAL_SOURCE = "halt port"
#: The listener's shared board (`ListenerBoard`) and the halts its ring remembers until the
#: server has read them.
Board = ListenerBoard
RING = ListenerBoard.RING
#: A listener whose heartbeat is older than this is stuck: killed and started again, s.
STALE_AFTER_S = 2.0
#: How long the server waits for a new listener to be up, s.
START_TIMEOUT_S = 20.0
#: How often the server's supervisor looks at the listener and the board at least, s.
SUPERVISE_PERIOD_S = 0.05


class HaltPort:
    """Starts, supervises and replaces the halt port's listener process; journals its halts.

    sock : the bound, listening TCP socket of the halt port (it stays open here: connections
        wait in its backlog while a listener is replaced).
    loop : the console's `server.loop_host.handle.LoopHandle` (``halt``, ``halt_handles``, ``pid``,
        ``failure``).
    journal : the console's journal (``record``), or None.
    rt_priority : SCHED_FIFO priority of the listener (0: normal scheduling).
    origins : the console's own web origins (named in the CORS answer).
    """

    def __init__(self, sock: socket.socket, loop, journal=None, rt_priority: int = 0,
                 origins: tuple[str, ...] = ()) -> None:
        self.sock = sock
        self.loop = loop
        self.journal = journal
        self.rt_priority = rt_priority
        self.origins = tuple(origins)
        self._ctx = mp.get_context("spawn")
        self.board = Board(self._ctx)
        self._wake_r, self._wake_w = self._ctx.Pipe(duplex=False)
        os.set_blocking(self._wake_w.fileno(), False)
        self._proc = None
        self._watch: ProcessWatch | None = None
        self._lifeline = None
        self._gen = None
        self._seen = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.restarts = 0
        self.last_failure: str | None = None
        self.state = "starting"
        self._backoff = Backoff()

    # -- what the console shows -------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    @property
    def url(self) -> str:
        """http://host:port/api/halt of the halt port (a wildcard bind shown as 127.0.0.1)."""
        host = self.sock.getsockname()[0]
        if host in ("0.0.0.0", "::", ""):
            host = "127.0.0.1"
        shown = f"[{host}]" if ":" in host else host
        return f"http://{shown}:{self.port}/api/halt"

    def status(self) -> dict:
        proc = self._proc
        rt = self.board.rt_priority.value
        return {"url": self.url, "state": self.state, "pid": proc.pid if proc is not None and proc.is_alive() else None,
                "realtime": rt > 0, "restarts": self.restarts, "last_failure": self.last_failure,
                "halts": int(self.board.posted.value)}

    # -- life cycle -------------------------------------------------------------------------
    def start(self) -> None:
        """Start the listener (waits until it serves) and its supervisor."""
        try:
            self._spawn()
        except Exception as exc:  # the console keeps its REST and websocket halts; the supervisor retries
            self._failed(f"the halt port listener did not start: {exc}")
        self._thread = threading.Thread(target=self._supervise, name="halt-port-supervisor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._retire(self._proc, self._lifeline)
        self._proc = None
        self.state = "stopped"
        for conn in (self._wake_r, self._wake_w):
            conn.close()
        self.sock.close()

    def _spawn(self) -> None:
        """A new listener on the loop's current halt channel; the previous one (if any) retires
        once the new one serves (both accept meanwhile: no moment without a listener)."""
        target = LoopTarget.of(self.loop)
        life_r, life_w = self._ctx.Pipe(duplex=False)
        before = self.board.pid.value
        board = self.board

        def ready(proc, budget: float) -> str | None:
            """Up once the board shows the new listener's pid (it serves from then on)."""
            if board.pid.value == proc.pid and board.beat.value != 0.0:
                return "ok"
            time.sleep(budget)
            return None

        args = (self.sock, self.board, target, life_r, self._wake_w, self.origins, self.rt_priority)
        try:
            proc = start_process(self._ctx, listener_main, args, "stewart-halt-port", ready, START_TIMEOUT_S)
        except StartFailed as exc:
            life_w.close()
            raise RuntimeError(f"the listener {exc}") from None
        finally:
            life_r.close()
        old, old_life = self._proc, self._lifeline
        self._proc, self._lifeline, self._gen = proc, life_w, target.gen
        self._watch = ProcessWatch(proc, self.board.beat, STALE_AFTER_S)
        self.state = "listening"
        rt = self.board.rt_priority.value
        if before == 0:
            log.info("halt port listening on %s (listener process %d, %s)", self.url, proc.pid,
                     f"real-time priority SCHED_FIFO {rt}" if rt > 0 else "normal priority")
            if rt <= 0 < self.rt_priority:
                log.warning("halt port listener at normal priority (SCHED_FIFO %d refused): its answers may wait "
                            "for a CPU on a busy machine", self.rt_priority)
        else:
            log.info("halt port listener process %d replaces %s", proc.pid, old.pid if old is not None else before)
        if old is not None or old_life is not None:
            threading.Thread(target=self._retire, args=(old, old_life), name="halt-port-retire", daemon=True).start()

    @staticmethod
    def _retire(proc, lifeline) -> None:
        """Let a listener finish what it is answering and end (it sees its lifeline closed)."""
        if lifeline is not None:
            lifeline.close()
        if proc is None:
            return
        proc.join(1.0)
        kill(proc)

    def _failed(self, reason: str) -> None:
        self.last_failure = reason
        self.state = "restarting"
        log.error("%s", reason)
        if self.journal is not None:
            self.journal.record("warning", JOURNAL_SOURCE, reason, {"restarts": self.restarts})

    # -- supervision ------------------------------------------------------------------------
    def _supervise(self) -> None:
        from multiprocessing.connection import wait

        while not self._stop.is_set():
            watch = self._watch
            if watch is not None:
                ready = watch.wait(SUPERVISE_PERIOD_S, also=(self._wake_r,))
            else:
                try:
                    ready = wait([self._wake_r], timeout=SUPERVISE_PERIOD_S)
                except OSError:
                    ready = []
            if self._wake_r in ready:
                try:
                    os.read(self._wake_r.fileno(), 4096)
                except OSError:
                    pass
            try:
                self._take_halts()
            except Exception:
                log.exception("halt port: could not pass a halt on")
            if self._stop.is_set():
                return
            try:
                self._check(watch)
            except Exception:
                log.exception("halt port supervision failed")
                time.sleep(0.5)

    def _check(self, watch: ProcessWatch | None) -> None:
        if watch is None:
            self._restart(None)
            return
        failure = watch.check()
        if failure is not None:
            if failure.kind == "died":
                reason = f"the halt port listener process {failure.pid} died (exit {failure.exitcode})"
            else:
                watch.kill()
                reason = f"the halt port listener process {failure.pid} stopped answering for {failure.gap:.1f} s"
            self._restart(reason)
            return
        gen = LoopTarget.of(self.loop).gen
        if gen != 0 and gen != self._gen:  # a new loop process: a listener on its channel
            try:
                self._spawn()
            except Exception as exc:
                log.warning("halt port: no listener on the new loop process yet (%s); the current one's halts "
                            "are passed on by the server", exc)

    def _restart(self, reason: str | None) -> None:
        delay = self._backoff.failed()
        if reason is not None:
            self._proc = None
            self._watch = None
            if self._lifeline is not None:
                self._lifeline.close()
                self._lifeline = None
            self._failed(reason + "; starting a new one")
        # Past a few failures in a row, wait a little between attempts (a listener that cannot
        # start must not take the machine's CPU); the REST and websocket halts still work.
        if delay > 0:
            self._stop.wait(delay)
            if self._stop.is_set():
                return
        try:
            self._spawn()
        except Exception as exc:
            self._failed(f"the halt port listener did not start: {exc}")
            return
        self.restarts += 1
        if self.journal is not None and reason is not None:
            self.journal.record("state", JOURNAL_SOURCE, f"halt port listener restarted (process {self._proc.pid})",
                                {"pid": self._proc.pid, "restarts": self.restarts, "after": reason})

    def _take_halts(self) -> None:
        """Journal the halts the listener posted; pass on those that did not reach the loop
        process in force (a loop in this process, or one replaced meanwhile)."""
        board = self.board
        posted = board.posted.value
        if posted == self._seen:
            return
        loop = self.loop
        current = loop.pid
        failed = loop.failure is not None
        if posted - self._seen > RING:  # more than the ring holds since the last look: count them
            missed = posted - RING - self._seen
            loop.halt(HALT_PORT_REASON)
            if self.journal is not None:
                self.journal.record("command", JOURNAL_SOURCE, f"{missed} halts (halt port)", {"count": missed})
            self._seen = posted - RING
        passed = False
        while self._seen < posted:
            k = self._seen % RING
            gen = board.ring_gen[k]
            direct = gen != 0 and gen == current and not failed
            if not direct and not passed:
                loop.halt(HALT_PORT_REASON)  # posts only: never blocks
                passed = True
            if self.journal is not None:
                self.journal.record("command", JOURNAL_SOURCE, "halt (halt port)",
                                    {"client": board.client(k), "time": board.ring_time[k],
                                     "to_loop": "direct" if direct else "through the server"},
                                    key="halt-port", every_s=1.0, burst=20)
            self._seen += 1


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - not a command of its own
    print("the halt port is started by `stewart-console serve` (--halt-port)", file=sys.stderr)
    return 2

