"""The halt port's listener: a small HTTP/1.1 server (one thread, ``selectors``) in a process
of its own, answering ``POST /api/halt`` (or ``POST /halt``) and posting each halt straight into
the control loop process's shared halt channel (`server.loop_host.shared_state.HaltChannel`).
Started and supervised by `server.halt.port.HaltPort`, which documents what it answers and its
bounds. It imports only the standard library.
"""
from __future__ import annotations

import json
import os
import re
import selectors
import socket
import time

from ..loop_host.shared_state import HaltChannel, ListenerBoard, wake

HALT_PORT_REASON = "operator halt (halt port)"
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


class LoopTarget:
    """Where the listener posts a halt: the shared halt channel of one loop process and its
    wake-up pipe (`HaltChannel`), or nothing (``gen`` 0: the server passes the halt on)."""

    def __init__(self, gen: int = 0, channel: HaltChannel | None = None, wake_conn=None) -> None:
        self.gen = gen
        self.channel = channel
        self.wake = wake_conn

    @classmethod
    def of(cls, loop) -> "LoopTarget":
        h = loop.halt_handles()
        if not h:
            return cls()
        return cls(h["gen"], h["channel"], h["wake"])

    def post(self, reason: bytes) -> None:
        """The same write as the server's own halt: the reason, then the number, then a wake-up."""
        if self.channel is None:
            return
        self.channel.post(reason)
        wake(self.wake)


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

    def __init__(self, sock: socket.socket, board: ListenerBoard, target: LoopTarget, lifeline,
                 origins: tuple[str, ...], board_wake=None) -> None:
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
        self.board.record(self.target.gen, conn.peer)
        if self.board_wake is not None:
            wake(self.board_wake, b"p")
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


def listener_main(sock, board: ListenerBoard, target: LoopTarget, lifeline, board_wake, origins: tuple[str, ...],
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

