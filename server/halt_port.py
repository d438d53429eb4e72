"""The halt port: a listener of its own for the emergency halt, outside the console server's
event loop and outside its GIL.

``POST /api/halt`` on the console's main port is answered by uvicorn's one event loop, behind
whatever else that loop is doing (websocket frames, REST requests, uploads). The halt port is a
small process that does nothing else: it listens on its own TCP port (``serve --halt-port``,
by default the console's port + 1, on the console's host), answers a minimal HTTP/1.1
``POST /api/halt`` (or ``POST /halt``) with no token, from anywhere, and writes the halt request
straight into the control loop process's shared memory (the same halt sequence number, reason
slot and wake-up pipe as the server's own halt, server/loop_process.py), so the loop takes it
within the cycle whatever the server process is doing. It imports only the standard library.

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

The server side (`HaltPort`) starts the listener (a ``spawn`` process), supervises it (a
listener that exits or whose heartbeat stops for `STALE_AFTER_S` is journaled and started again;
the listening socket stays open in the server, so connections wait in its backlog meanwhile),
gives it the halt channel of each new loop process, and learns of every halt the listener
posted through a small shared board: each is journaled (source ``halt port``) and, when it
could not reach the loop directly (a loop in the server's own thread, a loop process being
replaced), passed on through ``loop.halt``, which never blocks.
"""
from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import re
import selectors
import socket
import sys
import threading
import time

log = logging.getLogger(__name__)

HALT_PORT_REASON = "operator halt (halt port)"
JOURNAL_SOURCE = "halt port"
HALT_PATHS = (b"/api/halt", b"/halt")
HALT_BODY = b'{"state":"halted"}'

#: Largest request head (request line and headers) read, bytes.
MAX_HEAD_BYTES = 8192
#: Connections served at once; one more evicts the oldest.
MAX_CONNECTIONS = 64
#: A connection must send its whole head within this, s.
HEAD_TIMEOUT_S = 2.0
#: A kept-alive connection may stay idle between requests this long, s.
IDLE_TIMEOUT_S = 5.0
#: After answering a request with a body: what the client still sends is discarded this long, s ...
DRAIN_TIMEOUT_S = 2.0
#: ... and up to this many bytes; then the connection is closed.
DRAIN_MAX_BYTES = 64 * 1024 * 1024
#: Unsent answer bytes a connection may pile up (a client pipelining requests it never reads).
MAX_PENDING_OUT = 64 * 1024
#: The listener beats its heartbeat at least this often, s.
BEAT_PERIOD_S = 0.1
#: A listener whose heartbeat is older than this is stuck: killed and started again, s.
STALE_AFTER_S = 2.0
#: How long the server waits for a new listener to be up, s.
START_TIMEOUT_S = 20.0
#: Halts the board remembers (client, loop) until the server has read them.
RING = 32
CLIENT_BYTES = 64
#: How often the server's supervisor looks at the listener and the board at least, s.
SUPERVISE_PERIOD_S = 0.05


# ---------------------------------------------------------------- shared memory
class Board:
    """What the listener tells the server, in shared memory (created by the server, kept across
    listener restarts): its pid, heartbeat and scheduling, and the halts it posted (a count and a
    ring of the last `RING`: the loop process each went to, the time and the client)."""

    def __init__(self, ctx) -> None:
        self.pid = ctx.RawValue("q", 0)
        self.beat = ctx.RawValue("d", 0.0)
        self.rt_priority = ctx.RawValue("i", -1)   # -1: not known yet; 0: normal scheduling
        self.posted = ctx.RawValue("Q", 0)
        self.ring_gen = ctx.RawArray("q", RING)
        self.ring_time = ctx.RawArray("d", RING)
        self.ring_client = ctx.RawArray("c", RING * CLIENT_BYTES)

    def client(self, i: int) -> str:
        start = (i % RING) * CLIENT_BYTES
        return bytes(self.ring_client[start:start + CLIENT_BYTES]).split(b"\0", 1)[0].decode("ascii", "replace")


class LoopTarget:
    """Where the listener posts a halt: the shared halt channel of one loop process (its
    ``halt_seq``, ``acked``, reason slots and wake-up pipe, server/loop_process.py), or nothing
    (``gen`` 0: the server passes the halt on)."""

    def __init__(self, gen: int = 0, halt_seq=None, acked=None, reasons=None, wake=None, slots: int = 0,
                 slot_bytes: int = 0) -> None:
        self.gen = gen
        self.halt_seq = halt_seq
        self.acked = acked
        self.reasons = reasons
        self.wake = wake
        self.slots = slots
        self.slot_bytes = slot_bytes

    @classmethod
    def of(cls, loop) -> "LoopTarget":
        h = loop.halt_handles()
        if not h:
            return cls()
        return cls(h["gen"], h["halt_seq"], h["acked"], h["reasons"], h["wake"], h["slots"], h["slot_bytes"])

    def post(self, reason: bytes) -> None:
        """The same write as the server's own halt: the reason, then the number, then a wake-up."""
        if self.halt_seq is None:
            return
        seq = self.halt_seq.value + 1
        if seq - self.acked.value <= self.slots:  # else the first pending request keeps its reason
            start = (seq % self.slots) * self.slot_bytes
            self.reasons[start:start + self.slot_bytes] = reason[: self.slot_bytes - 1].ljust(self.slot_bytes, b"\0")
        self.halt_seq.value = seq
        try:
            os.write(self.wake.fileno(), b"h")
        except OSError:  # full (wake-ups pending) or the loop process is gone
            pass


# ---------------------------------------------------------------- the listener process
def _head_end(buf: bytearray) -> tuple[int, int] | None:
    """(end of the head, start of what follows) of a request in ``buf``, or None."""
    ends = [(i, i + 4) for i in (buf.find(b"\r\n\r\n"),) if i >= 0]
    ends += [(i, i + 2) for i in (buf.find(b"\n\n"),) if i >= 0]
    return min(ends) if ends else None


_TOKEN_LIST = re.compile(rb"[A-Za-z0-9!#$%&'*+.^_`|~ ,-]{1,512}")


def _path(target: bytes) -> bytes:
    """The path of a request target (origin form, or absolute form as a proxy sends it)."""
    if target.startswith((b"http://", b"https://")):
        rest = target.split(b"://", 1)[1]
        target = b"/" + rest.split(b"/", 1)[1] if b"/" in rest else b"/"
    return target.split(b"?", 1)[0]


def _error_body(message: str) -> bytes:
    item = {"message": message, "field": None, "index": None, "value": None, "limit": None, "unit": None}
    return json.dumps({"detail": message, "message": message, "errors": [item]}).encode()


_REASONS = {200: b"OK", 204: b"No Content", 400: b"Bad Request", 404: b"Not Found", 405: b"Method Not Allowed",
            431: b"Request Header Fields Too Large", 505: b"HTTP Version Not Supported"}


class _Conn:
    __slots__ = ("sock", "peer", "buf", "out", "since", "deadline", "halted", "close_after", "draining",
                 "drained", "origin")

    def __init__(self, sock: socket.socket, peer: str, now: float) -> None:
        self.sock = sock
        self.peer = peer
        self.buf = bytearray()
        self.out = bytearray()
        self.since = now
        self.deadline = now + HEAD_TIMEOUT_S
        self.halted = False        # this request's halt is posted
        self.close_after = False   # close (after draining) once the answer is out
        self.draining = False
        self.drained = 0
        self.origin = None


class Listener:
    """The halt port's event loop (one thread, ``selectors``), in the listener process."""

    def __init__(self, sock: socket.socket, board: Board, target: LoopTarget, lifeline, origins: tuple[str, ...],
                 board_wake=None) -> None:
        self.sock = sock
        self.board = board
        self.target = target
        self.lifeline = lifeline
        self.origins = frozenset(o.encode("latin-1").lower() for o in origins)
        self.board_wake = board_wake
        self.reason = HALT_PORT_REASON.encode()
        self.sel = selectors.DefaultSelector()
        self.conns: dict[int, _Conn] = {}
        self.stopping = False

    # -- halting ----------------------------------------------------------------------------
    def post_halt(self, conn: _Conn) -> None:
        self.target.post(self.reason)  # first: the loop has it before anything else is done
        board = self.board
        i = board.posted.value
        k = i % RING
        board.ring_gen[k] = self.target.gen
        board.ring_time[k] = time.time()
        start = k * CLIENT_BYTES
        peer = conn.peer.encode("ascii", "replace")[: CLIENT_BYTES - 1]
        board.ring_client[start:start + CLIENT_BYTES] = peer.ljust(CLIENT_BYTES, b"\0")
        board.posted.value = i + 1
        if self.board_wake is not None:
            try:
                os.write(self.board_wake.fileno(), b"p")
            except OSError:
                pass
        conn.halted = True

    # -- the loop ---------------------------------------------------------------------------
    def serve(self) -> None:
        self.sock.setblocking(False)
        self.sel.register(self.sock, selectors.EVENT_READ, None)
        self.sel.register(self.lifeline.fileno(), selectors.EVENT_READ, "lifeline")
        self.board.beat.value = time.monotonic()
        self.board.pid.value = os.getpid()  # serving from here on
        stop_by = None
        while True:
            now = time.monotonic()
            self.board.beat.value = now
            if self.stopping:
                if stop_by is None:  # no new connections; those under way are answered
                    stop_by = now + 1.0
                    self.sel.unregister(self.sock)
                if now > stop_by or not any((c.buf or c.out) and not c.draining for c in self.conns.values()):
                    break
            timeout = BEAT_PERIOD_S
            if self.conns:
                timeout = max(0.0, min(timeout, min(c.deadline for c in self.conns.values()) - now))
            for key, events in self.sel.select(timeout):
                if key.data is None:
                    self._accept()
                elif key.data == "lifeline":
                    try:
                        os.read(self.lifeline.fileno(), 64)
                    except OSError:
                        pass
                    self.stopping = True  # the server closed it (a replacement is up, or it is gone)
                    try:
                        self.sel.unregister(self.lifeline.fileno())
                    except (KeyError, ValueError):
                        pass
                else:
                    conn = key.data
                    if events & selectors.EVENT_WRITE:
                        self._flush(conn)
                    if events & selectors.EVENT_READ and conn.sock.fileno() in self.conns:
                        self._read(conn)
            now = time.monotonic()
            for conn in [c for c in self.conns.values() if now > c.deadline]:
                if not conn.halted or conn.out or conn.draining:
                    self._close(conn)
                else:  # a halt whose head never completed: it is posted; say so and close
                    self._answer_halt(conn, keep_alive=False)
                    self._close_after(conn)
        for conn in list(self.conns.values()):
            self._close(conn)

    def _accept(self) -> None:
        for _ in range(MAX_CONNECTIONS):
            try:
                sock, addr = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. out of file descriptors: drop the oldest and go on
                if self.conns:
                    self._close(min(self.conns.values(), key=lambda c: c.since))
                return
            if len(self.conns) >= MAX_CONNECTIONS:
                self._close(min(self.conns.values(), key=lambda c: c.since))
            sock.setblocking(False)
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                pass
            peer = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) and len(addr) >= 2 else str(addr)
            conn = _Conn(sock, peer, time.monotonic())
            self.conns[sock.fileno()] = conn
            self.sel.register(sock, selectors.EVENT_READ, conn)

    def _close(self, conn: _Conn) -> None:
        fd = conn.sock.fileno()
        if fd >= 0 and self.conns.get(fd) is conn:
            del self.conns[fd]
            try:
                self.sel.unregister(conn.sock)
            except (KeyError, ValueError):
                pass
        try:
            conn.sock.close()
        except OSError:
            pass

    def _read(self, conn: _Conn) -> None:
        try:
            data = conn.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._close(conn)
            return
        if not data:
            self._close(conn)
            return
        if conn.draining:
            conn.drained += len(data)
            if conn.drained > DRAIN_MAX_BYTES:
                self._close(conn)
            return
        if conn.close_after:
            return  # an answer on its way to a connection that ends: what follows is not read
        conn.buf += data
        self._process(conn)

    def _process(self, conn: _Conn) -> None:
        while not conn.close_after and self.conns.get(conn.sock.fileno()) is conn:
            buf = conn.buf
            if not conn.halted:
                eol = buf.find(b"\n")
                if eol < 0:
                    if len(buf) > MAX_HEAD_BYTES:
                        self._answer(conn, 400, _error_body(f"request line longer than {MAX_HEAD_BYTES} bytes"),
                                     keep_alive=False)
                    return
                if self._is_halt(bytes(buf[:eol]).rstrip(b"\r")):
                    self.post_halt(conn)
            end = _head_end(buf)
            if end is None or end[0] > MAX_HEAD_BYTES:
                if len(buf) > MAX_HEAD_BYTES:
                    if conn.halted:
                        self._answer_halt(conn, keep_alive=False)
                    else:
                        self._answer(conn, 431, _error_body(f"request head larger than {MAX_HEAD_BYTES} bytes"),
                                     keep_alive=False)
                    self._close_after(conn)
                return
            head = bytes(buf[:end[0]])
            rest = len(buf) - end[1]
            del buf[:end[1]]
            keep_alive = self._handle(conn, head)
            if not keep_alive:
                conn.drained = rest
                self._close_after(conn)
                return
            # The next request of a kept-alive connection (pipelined, or later).
            conn.halted = False
            conn.since = time.monotonic()
            conn.deadline = conn.since + (HEAD_TIMEOUT_S if buf else IDLE_TIMEOUT_S)
            if not buf:
                return

    @staticmethod
    def _is_halt(line: bytes) -> bool:
        parts = line.split(b" ")
        if len(parts) != 3 or parts[0] != b"POST" or not parts[2].startswith(b"HTTP/1."):
            return False
        return _path(parts[1]) in HALT_PATHS

    def _handle(self, conn: _Conn, head: bytes) -> bool:
        """Answer one complete request head; whether the connection stays open for another."""
        lines = head.replace(b"\r\n", b"\n").split(b"\n")
        parts = lines[0].split(b" ")
        headers: dict[bytes, bytes] = {}
        for line in lines[1:]:
            name, sep, value = line.partition(b":")
            if sep:
                headers[name.strip().lower()] = value.strip()
        conn.origin = headers.get(b"origin")
        length = headers.get(b"content-length", b"0")
        has_body = b"transfer-encoding" in headers or length.strip() not in (b"", b"0")
        if len(parts) != 3 or not parts[2].startswith(b"HTTP/"):
            self._answer(conn, 400, _error_body("malformed request line"), keep_alive=False)
            return False
        method, target, version = parts
        if not version.startswith(b"HTTP/1."):
            self._answer(conn, 505, _error_body("the halt port speaks HTTP/1.x only"), keep_alive=False)
            return False
        keep_alive = (version == b"HTTP/1.1" and not has_body
                      and headers.get(b"connection", b"").lower() != b"close")
        path = _path(target)
        if path not in HALT_PATHS:
            self._answer(conn, 404, _error_body("the halt port answers POST /api/halt (and POST /halt) only"),
                         keep_alive=keep_alive)
            return keep_alive
        if method == b"POST":
            if not conn.halted:  # (posted on the request line already)
                self.post_halt(conn)
            self._answer_halt(conn, keep_alive)
            return keep_alive
        if method == b"OPTIONS":  # a CORS preflight of a page that wants to halt
            extra = [(b"Access-Control-Allow-Methods", b"POST, OPTIONS"), (b"Access-Control-Max-Age", b"600")]
            asked = headers.get(b"access-control-request-headers")
            if asked and _TOKEN_LIST.fullmatch(asked):  # header names only: nothing else is echoed
                extra.append((b"Access-Control-Allow-Headers", asked))
            if b"access-control-request-private-network" in headers:
                extra.append((b"Access-Control-Allow-Private-Network", b"true"))
            self._answer(conn, 204, b"", keep_alive=keep_alive, extra=extra, content_type=None)
            return keep_alive
        self._answer(conn, 405, _error_body(f"{method.decode('latin-1')[:20]} {path.decode('latin-1')[:40]}: "
                                            "the halt is POST"),
                     keep_alive=keep_alive, extra=[(b"Allow", b"POST, OPTIONS")])
        return keep_alive

    def _answer_halt(self, conn: _Conn, keep_alive: bool) -> None:
        self._answer(conn, 200, HALT_BODY, keep_alive=keep_alive)

    def _answer(self, conn: _Conn, status: int, body: bytes, *, keep_alive: bool, extra=(),
                content_type: bytes | None = b"application/json") -> None:
        origin = conn.origin
        allow = origin if origin is not None and origin.lower() in self.origins else b"*"
        lines = [b"HTTP/1.1 %d %s" % (status, _REASONS.get(status, b"")),
                 b"Access-Control-Allow-Origin: " + allow, b"Vary: Origin", b"Cache-Control: no-store",
                 b"Content-Length: %d" % len(body), b"Connection: " + (b"keep-alive" if keep_alive else b"close")]
        if content_type is not None:
            lines.append(b"Content-Type: " + content_type)
        lines += [name + b": " + value for name, value in extra]
        conn.out += b"\r\n".join(lines) + b"\r\n\r\n" + body
        if len(conn.out) > MAX_PENDING_OUT:
            self._close(conn)
            return
        if not keep_alive:
            conn.close_after = True
        self._flush(conn)

    def _close_after(self, conn: _Conn) -> None:
        conn.close_after = True
        if not conn.out and not conn.draining:
            self._start_drain(conn)

    def _flush(self, conn: _Conn) -> None:
        if self.conns.get(conn.sock.fileno()) is not conn:
            return
        try:
            sent = conn.sock.send(conn.out) if conn.out else 0
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._close(conn)
            return
        del conn.out[:sent]
        try:
            self.sel.modify(conn.sock, selectors.EVENT_READ | (selectors.EVENT_WRITE if conn.out else 0), conn)
        except (KeyError, ValueError):
            return
        if not conn.out and conn.close_after and not conn.draining:
            self._start_drain(conn)

    def _start_drain(self, conn: _Conn) -> None:
        """The answer is out: tell the client (FIN) and discard what it still sends for a while,
        so that a client still sending its body reads the answer instead of a reset."""
        conn.draining = True
        conn.deadline = time.monotonic() + DRAIN_TIMEOUT_S
        conn.buf = bytearray()
        try:
            conn.sock.shutdown(socket.SHUT_WR)
        except OSError:
            self._close(conn)


def _set_realtime(priority: int) -> int:
    """SCHED_FIFO at ``priority`` for this process; the priority obtained (0: normal scheduling)."""
    if priority <= 0:
        return 0
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError):
        return 0
    return priority


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket for the halt port on host:port (0: a free one)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(128)
    except OSError:
        sock.close()
        raise
    return sock


def listener_main(sock, board: Board, target: LoopTarget, lifeline, board_wake, origins: tuple[str, ...],
                  rt_priority: int) -> None:
    """Entry point of the listener process."""
    import signal

    # Ctrl-C on the console's terminal reaches its whole process group: the listener ends with
    # the server (its lifeline closes), not before it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    board.rt_priority.value = _set_realtime(rt_priority)
    try:
        Listener(sock, board, target, lifeline, origins, board_wake).serve()
    except KeyboardInterrupt:
        pass


# ---------------------------------------------------------------- the server side
class HaltPort:
    """Starts, supervises and replaces the halt port's listener process; journals its halts.

    sock : the bound, listening TCP socket of the halt port (it stays open here: connections
        wait in its backlog while a listener is replaced).
    loop : the console's `server.loop_handle.LoopHandle` (``halt``, ``halt_handles``, ``pid``,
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
        self._lifeline = None
        self._gen = None
        self._seen = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.restarts = 0
        self.last_failure: str | None = None
        self.state = "starting"
        self._failures: list[float] = []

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
        proc = self._ctx.Process(target=listener_main, name="stewart-halt-port",
                                 args=(self.sock, self.board, target, life_r, self._wake_w, self.origins,
                                       self.rt_priority), daemon=True)
        proc.start()
        life_r.close()
        deadline = time.monotonic() + START_TIMEOUT_S
        while self.board.pid.value != proc.pid or self.board.beat.value == 0.0:
            if not proc.is_alive():
                life_w.close()
                raise RuntimeError(f"the listener exited at start (exit {proc.exitcode})")
            if time.monotonic() > deadline:
                proc.kill()
                proc.join(5)
                life_w.close()
                raise RuntimeError(f"the listener did not start within {START_TIMEOUT_S:g} s")
            time.sleep(0.005)
        old, old_life = self._proc, self._lifeline
        self._proc, self._lifeline, self._gen = proc, life_w, target.gen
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
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)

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
            proc = self._proc
            watched = [self._wake_r] + ([proc.sentinel] if proc is not None else [])
            try:
                ready = wait(watched, timeout=SUPERVISE_PERIOD_S)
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
                self._check(proc)
            except Exception:
                log.exception("halt port supervision failed")
                time.sleep(0.5)

    def _check(self, proc) -> None:
        if proc is None:
            self._restart(None)
            return
        if not proc.is_alive():
            proc.join(1.0)
            self._restart(f"the halt port listener process {proc.pid} died (exit {proc.exitcode})")
            return
        gap = time.monotonic() - self.board.beat.value
        if gap > STALE_AFTER_S:
            proc.kill()
            proc.join(5.0)
            self._restart(f"the halt port listener process {proc.pid} stopped answering for {gap:.1f} s")
            return
        gen = LoopTarget.of(self.loop).gen
        if gen != 0 and gen != self._gen:  # a new loop process: a listener on its channel
            try:
                self._spawn()
            except Exception as exc:
                log.warning("halt port: no listener on the new loop process yet (%s); the current one's halts "
                            "are passed on by the server", exc)

    def _restart(self, reason: str | None) -> None:
        now = time.monotonic()
        self._failures = [t for t in self._failures if now - t < 10.0] + [now]
        if reason is not None:
            self._proc = None
            if self._lifeline is not None:
                self._lifeline.close()
                self._lifeline = None
            self._failed(reason + "; starting a new one")
        # Past a few failures in a row, wait a little between attempts (a listener that cannot
        # start must not take the machine's CPU); the REST and websocket halts still work.
        if len(self._failures) > 3:
            self._stop.wait(min(1.0, 0.05 * 2 ** (len(self._failures) - 3)))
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
