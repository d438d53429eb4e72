"""uvicorn's HTTP protocol, with a bounded cost per client on the main port.

uvicorn holds a connection open as long as its request head is unfinished (no timeout before the
first request, and none once a keep-alive connection has received a byte), and counts every such
connection against ``limit_concurrency``: a few hundred connections that send part of a head and
never finish it (slowloris) make the port answer 503 to everything, ``POST /api/halt`` included.
This protocol (passed to uvicorn as ``http=``) adds three rules:

- **request-head timeout**: a connection whose request head is not complete within
  ``head_timeout_s`` of its connection (or of the first byte after a response) is closed;
- **connections per client**: a client address holds at most ``max_per_client`` connections; a new
  one beyond them closes that client's oldest *idle* connection (waiting for a request head, or
  kept alive between requests), or, when all of them have a request in progress, is closed itself;
- **room for a new connection**: when the port holds ``limit`` connections (beyond them uvicorn
  answers 503), a new one closes the oldest idle connection of any client first.

A connection with a request in progress is never closed by these rules, so the newest request (a
halt) is served whatever a client holds open. Websocket connections leave the count once upgraded
(they have their own limit, ``max_ws_clients``).
"""
from __future__ import annotations

import asyncio
import logging
from collections import OrderedDict

log = logging.getLogger(__name__)

#: Default request-head timeout, s, and connections per client address.
HEAD_TIMEOUT_S = 5.0
MAX_PER_CLIENT = 32


class _Registry:
    """The open HTTP connections of one server, oldest first, and their count per client address."""

    def __init__(self) -> None:
        self.connections: OrderedDict[object, str] = OrderedDict()
        self.per_client: dict[str, int] = {}
        self.closed_idle = 0       # connections closed to make room (per client, or for the port)
        self.closed_head = 0       # connections closed by the request-head timeout
        self.refused = 0           # new connections closed: every connection of the client busy

    def add(self, proto, client: str) -> None:
        self.connections[proto] = client
        self.per_client[client] = self.per_client.get(client, 0) + 1

    def remove(self, proto) -> None:
        client = self.connections.pop(proto, None)
        if client is None:
            return
        n = self.per_client.get(client, 0) - 1
        if n > 0:
            self.per_client[client] = n
        else:
            self.per_client.pop(client, None)

    def oldest_idle(self, client: str | None, besides) -> object | None:
        """The idle connection to close first (of `client`, or of anyone): the oldest with part of a
        request head, else the oldest kept alive after a response, else the oldest that has sent
        nothing yet (a new connection whose head is on its way is the last one closed)."""
        best, best_rank = None, 3
        for proto, c in self.connections.items():
            if proto is besides or (client is not None and c != client) or not proto._console_idle():
                continue
            rank = 0 if proto._console_partial else (1 if proto._console_served else 2)
            if rank < best_rank:
                best, best_rank = proto, rank
                if rank == 0:
                    break
        return best


def _registry(server_state) -> _Registry:
    reg = getattr(server_state, "_console_http_registry", None)
    if reg is None:
        reg = _Registry()
        server_state._console_http_registry = reg
    return reg


def guard_stats(server_state) -> dict:
    """What the guard has closed so far (GET /api/health does not need it; the bench prints it)."""
    reg = _registry(server_state)
    return {"open": len(reg.connections), "closed_idle": reg.closed_idle, "closed_head": reg.closed_head,
            "refused": reg.refused}


class _GuardMixin:
    """The three rules above, over uvicorn's HttpToolsProtocol or H11Protocol."""

    head_timeout_s = HEAD_TIMEOUT_S
    max_per_client = MAX_PER_CLIENT

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._console_head_timer: asyncio.TimerHandle | None = None
        self._console_registered = False
        self._console_partial = False   # part of a request head received, the head not complete
        self._console_served = False    # a response sent on this connection
        reg = _registry(self.server_state)
        client = self.client[0] if self.client else "?"
        self._console_client = client
        limit = self.limit_concurrency
        if reg.per_client.get(client, 0) >= self.max_per_client:
            victim = reg.oldest_idle(client, self)
            if victim is None:
                reg.refused += 1
                transport.close()
                return
            reg.closed_idle += 1
            victim._console_close()
        # uvicorn answers 503 when its connections, this one included, reach the limit: room for
        # this one below it
        while limit is not None and len(reg.connections) > limit - 2:
            victim = reg.oldest_idle(None, self)
            if victim is None:
                break
            reg.closed_idle += 1
            victim._console_close()
        reg.add(self, client)
        self._console_registered = True
        self._console_arm()

    def connection_lost(self, exc) -> None:
        self._console_forget()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        idle = self._console_idle()
        if self._console_head_timer is None and idle and self._console_registered:
            self._console_arm()      # the first byte of a head after a response: its clock starts
        super().data_received(data)
        # a head in progress while still idle afterwards; a request being served otherwise
        self._console_partial = idle and self._console_idle() and bool(data)

    def on_response_complete(self) -> None:
        self._console_disarm()       # that head was complete; the next one is timed from its first byte
        self._console_served, self._console_partial = True, False
        super().on_response_complete()

    def handle_websocket_upgrade(self, *args) -> None:
        self._console_forget()       # a websocket now: max_ws_clients bounds it
        super().handle_websocket_upgrade(*args)

    # --- the guard's own -------------------------------------------------------------------

    def _console_idle(self) -> bool:
        """No request of this connection is being served (a head is awaited, or nothing)."""
        cycle = getattr(self, "cycle", None)
        return (cycle is None or cycle.response_complete) and not getattr(self, "pipeline", None)

    def _console_arm(self) -> None:
        self._console_disarm()
        self._console_head_timer = self.loop.call_later(self.head_timeout_s, self._console_head_timeout)

    def _console_disarm(self) -> None:
        timer = getattr(self, "_console_head_timer", None)
        if timer is not None:
            timer.cancel()
            self._console_head_timer = None

    def _console_head_timeout(self) -> None:
        self._console_head_timer = None
        if self._console_idle() and self._console_registered:
            _registry(self.server_state).closed_head += 1
            self._console_close()

    def _console_close(self) -> None:
        self._console_forget()
        # uvicorn counts a connection against limit_concurrency until its connection_lost, which
        # comes a loop iteration or more later on a busy host: the room is made now, not then.
        self.server_state.connections.discard(self)
        if self.transport is not None and not self.transport.is_closing():
            self.transport.close()

    def _console_forget(self) -> None:
        self._console_disarm()
        if getattr(self, "_console_registered", False):
            self._console_registered = False
            _registry(self.server_state).remove(self)


def protocol_class(head_timeout_s: float = HEAD_TIMEOUT_S, max_per_client: int = MAX_PER_CLIENT) -> type:
    """The guarded protocol over the HTTP implementation uvicorn would choose (httptools, else h11)."""
    try:
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as base
    except ImportError:  # no httptools: uvicorn's pure-Python h11 protocol
        from uvicorn.protocols.http.h11_impl import H11Protocol as base
    return type("ConsoleHttpProtocol", (_GuardMixin, base),
                {"head_timeout_s": float(head_timeout_s), "max_per_client": int(max_per_client)})
