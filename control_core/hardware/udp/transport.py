"""The controller's UDP socket: one unconnected, non-blocking socket towards the I/O unit, with
kernel receive timestamps where the platform has them."""
from __future__ import annotations

import logging
import select
import socket
import struct
import sys
import time
from urllib.parse import urlsplit

log = logging.getLogger("control_core.hardware.udp")

__all__ = ["parse_udp_url", "UdpTransport"]

# Kernel receive timestamps (struct timespec, CLOCK_REALTIME) tell when a datagram reached the
# socket, not when the loop got round to reading it; without them a frame that waited in the
# queue while the loop was computing would look late. Linux's SO_TIMESTAMPNS is 35 on the
# generic ABI; Python's socket module does not export it.
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_TIMESPEC = struct.Struct("@ll")


def parse_udp_url(url: str) -> tuple[str, int]:
    """("host", port) from "udp://host:port"; ValueError naming what is wrong."""
    parts = urlsplit(url)
    if parts.scheme != "udp":
        raise ValueError(f"hardware URL {url!r}: scheme must be udp:// (got {parts.scheme or 'none'!r})")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"hardware URL {url!r}: port must be an integer in 1..65535") from None
    if not parts.hostname or port is None or not 1 <= port <= 65535:
        raise ValueError(f"hardware URL {url!r}: expected udp://HOST:PORT with PORT in 1..65535")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError(f"hardware URL {url!r}: no path, query or fragment allowed")
    return parts.hostname, port


class UdpTransport:
    """The socket to the I/O unit at ``address`` (host, port): ``send`` (a datagram the socket
    does not take is counted in ``send_errors`` and lost, as on a wire), ``recv`` without
    blocking, ``wait`` for the next datagram, ``close``.

    Not connect()ed: a datagram from any other source reaches it, so the driver can count it
    (foreign) before dropping it.
    """

    def __init__(self, address: tuple[str, int], bind: tuple[str, int] | None = None):
        family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        infos = socket.getaddrinfo(address[0], address[1], family, socket.SOCK_DGRAM)
        self.peer = infos[0][4][:2]
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.send_errors = 0
        try:
            self.sock.bind(bind if bind is not None else ("::" if family == socket.AF_INET6 else "0.0.0.0", 0))
            self.sock.setblocking(False)
            self.kernel_ts = False
            if _SO_TIMESTAMPNS is not None:
                try:
                    self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                    self.kernel_ts = True
                except OSError:
                    log.info("no kernel receive timestamps; late detection uses the read time")
        except OSError:
            self.sock.close()
            raise
        self._poll = select.poll()
        self._poll.register(self.sock, select.POLLIN)
        self._buf = bytearray(2048)
        self._anc = socket.CMSG_SPACE(_TIMESPEC.size)

    def send(self, data: bytes) -> bool:
        """Send one datagram to the unit; False (counted) when the socket did not take it."""
        try:
            self.sock.sendto(data, self.peer)
            return True
        except (BlockingIOError, ConnectionRefusedError, InterruptedError, OSError):
            # A full send buffer or a pending ICMP error: this datagram is lost, as on a wire.
            self.send_errors += 1
            return False

    def recv(self):
        """One datagram without blocking → (memoryview, source address, arrival clock s) or None."""
        while True:
            try:
                if self.kernel_ts:
                    n, anc, _flags, addr = self.sock.recvmsg_into([self._buf], self._anc)
                    arrival = None
                    for level, kind, data in anc:
                        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                            sec, nsec = _TIMESPEC.unpack_from(data)
                            arrival = sec + nsec * 1e-9
                    if arrival is None:
                        arrival = time.time()
                else:
                    n, addr = self.sock.recvfrom_into(self._buf)
                    arrival = time.time()
            except (BlockingIOError, InterruptedError):
                return None
            except ConnectionRefusedError:
                continue
            return memoryview(self._buf)[:n], addr, arrival

    def wait(self, timeout_s: float) -> None:
        """Block until a datagram is queued or `timeout_s` (s) has passed."""
        self._poll.poll(timeout_s * 1000.0)

    def close(self) -> None:
        try:
            self._poll.unregister(self.sock)
        except (KeyError, ValueError):
            pass
        self.sock.close()
