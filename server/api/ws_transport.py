"""uvicorn's websocket protocol, with what the console needs to drop a client that does not read.

uvicorn closes a connection gracefully: the socket stays open until everything queued for the
peer is delivered, and a peer that never reads keeps it (and the kernel's buffers) forever. This
protocol (passed to uvicorn as ``ws=``) differs in three points:

- the kernel's send buffer of each websocket is kept small (``SEND_BUFFER_BYTES``), so a stuck
  client pins little memory and its sender notices quickly;
- the app can drop a client at once through the scope extension ``console.abort``: the socket is
  reset (SO_LINGER 0) and released, queued data discarded;
- a client that misses its keepalive pong is dropped the same way;
- each websocket path has its own largest message (``MAX_MESSAGE_BYTES``: the telemetry's
  halt message and the stream's targets are small), enforced by the frame parser on a frame's
  header, before its payload is read or anything is parsed: a longer message closes the
  connection with 1009 (message too big). The uvicorn-wide ``ws_max_size`` (``WS_MAX_SIZE``)
  bounds any other path.
"""
from __future__ import annotations

import logging
import socket
import struct

from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

log = logging.getLogger(__name__)

ABORT_EXTENSION = "console.abort"
SEND_BUFFER_BYTES = 128 * 1024
#: Largest message a client may send on each websocket path, bytes. The telemetry takes
#: {"type": "halt"} (a few dozen bytes); the stream takes {"token"} then {"pose": Pose} messages
#: of at most server.api.routers.motion.MAX_STREAM_MESSAGE characters (4 bytes each at most in UTF-8).
MAX_MESSAGE_BYTES = {"/ws/telemetry": 4096, "/ws/stream": 4096}
#: Any other websocket path (uvicorn's ws_max_size), bytes.
WS_MAX_SIZE = 64 * 1024


def reset_socket(transport) -> None:
    """Close a transport now: RST to the peer, buffers released (no graceful flush)."""
    sock = transport.get_extra_info("socket")
    if sock is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        except OSError:
            pass
    transport.abort()


class ConsoleWebSocketProtocol(WebSocketsSansIOProtocol):
    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        sock = transport.get_extra_info("socket")
        if sock is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            except OSError:
                pass

    def handle_connect(self, event) -> None:
        # Before the handshake is answered: no frame of this connection is parsed before it.
        limit = MAX_MESSAGE_BYTES.get(event.path.partition("?")[0])
        if limit is not None:
            self.conn.max_message_size = limit
        super().handle_connect(event)
        scope = getattr(self, "scope", None)
        if scope is not None:  # the app's task has not run yet: it sees the extension
            scope.setdefault("extensions", {})[ABORT_EXTENSION] = self._console_abort

    def _console_abort(self) -> None:
        if self.transport is not None and not getattr(self, "_console_aborted", False):
            self._console_aborted = True
            reset_socket(self.transport)

    def keepalive_timeout(self) -> None:
        super().keepalive_timeout()
        self._console_abort()
