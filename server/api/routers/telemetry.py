"""WS /ws/telemetry: live frames (docs/API.md, Websocket) and the websocket halt message.

One `TelemetryHub` task samples ``loop.snapshot()`` at the configured rate, builds the
`TelemetryFrame` JSON once, and drops it into every client's one-slot mailbox, replacing a frame
the client has not taken yet. Each client has its own sender task that takes from its mailbox:
a slow or stuck client only ever misses frames; it never delays the hub, the other clients or
the control loop (which runs in its own thread and is only read through snapshot()).

A client may send ``{"type": "halt"}`` at any time: the halt is latched at once (no token).

Bounded cost: at most ``settings.max_ws_clients`` clients (one more is accepted only to be closed
with code 1013 and the reason); a client that has not taken a frame within
``settings.ws_send_timeout_s`` is dropped and its socket reset (server/api/ws_transport.py), as is
one that misses its keepalive pong. Foreign origins are refused before this handler
(server/api/security.py).
"""
from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from typing import Callable

from fastapi import APIRouter, WebSocket
from pydantic import ValidationError

from ...persistence.journal import UNAUTHENTICATED_BURST, UNAUTHENTICATED_INTERVAL_S
from ..models.telemetry import TelemetryFrame, WsHaltMessage
from ..ws_transport import ABORT_EXTENSION
from .deps import RuntimeDep, parse_json

log = logging.getLogger(__name__)

router = APIRouter(tags=["telemetry"])

WS_HALT_REASON = "operator halt (websocket)"


class Mailbox:
    """Holds only the latest frame: put() replaces what was not taken yet."""

    def __init__(self) -> None:
        self._item: str | None = None
        self._ready = asyncio.Event()
        self.skipped = 0

    def put(self, item: str) -> None:
        if self._item is not None:
            self.skipped += 1
        self._item = item
        self._ready.set()

    async def get(self) -> str:
        await self._ready.wait()
        self._ready.clear()
        item, self._item = self._item, None
        return item


class TelemetryHub:
    """Samples the loop's snapshot at ``hz`` (Hz) while at least one client is connected."""

    def __init__(self, snapshot: Callable[[], dict], hz: float):
        self.snapshot = snapshot
        self.period = 1.0 / hz
        self.clients: set[Mailbox] = set()
        self._has_clients = asyncio.Event()
        self.frames = 0

    def frame_json(self) -> str:
        """The current frame as JSON text (exactly the TelemetryFrame model)."""
        return TelemetryFrame.model_validate(self.snapshot()).model_dump_json()

    def subscribe(self) -> Mailbox:
        box = Mailbox()
        self.clients.add(box)
        self._has_clients.set()
        return box

    def unsubscribe(self, box: Mailbox) -> None:
        self.clients.discard(box)
        if not self.clients:
            self._has_clients.clear()

    async def run(self) -> None:
        next_tick = time.monotonic()
        while True:
            if not self.clients:
                await self._has_clients.wait()
                next_tick = time.monotonic()
            try:
                text = self.frame_json()
            except Exception:  # one malformed snapshot must not end the telemetry for everyone
                log.exception("telemetry: could not build a frame")
            else:
                self.frames += 1
                for box in tuple(self.clients):
                    box.put(text)
            next_tick += self.period
            delay = next_tick - time.monotonic()
            if delay < -self.period:  # the event loop was blocked: skip, do not burst
                next_tick = time.monotonic()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))


WS_BUSY_CODE = 1013  # "try again later"
WS_SLOW_CODE = 1008  # policy violation: the client does not read


async def _drop(ws: WebSocket) -> None:
    """End the connection now: reset and released where the server allows it, else a close."""
    abort = ws.scope.get("extensions", {}).get(ABORT_EXTENSION)
    if abort is not None:
        abort()
        return
    with contextlib.suppress(Exception):
        await asyncio.wait_for(ws.close(code=WS_SLOW_CODE, reason="the client does not read its frames"), 1.0)


async def _send_frames(ws: WebSocket, box: Mailbox, timeout: float, journal=None) -> None:
    while True:
        text = await box.get()
        try:
            await asyncio.wait_for(ws.send_text(text), timeout)
        except asyncio.TimeoutError:
            client = ws.client.host if ws.client else "?"
            log.info("telemetry: dropped client %s: it took no frame for %.1f s", client, timeout)
            if journal is not None:
                journal.record("warning", "ws", f"telemetry client {client} dropped: it took no frame for "
                               f"{timeout:g} s", {"client": client, "timeout_s": timeout}, key=f"ws-slow:{client}")
            await _drop(ws)
            return


def _is_halt(text: str) -> bool:
    """Whether a client message is {"type": "halt"}. Any other text (malformed, nested however
    deep, huge numbers) is simply not a halt: parse_json refuses deep nesting before parsing."""
    try:
        WsHaltMessage.model_validate(parse_json(text))
    except (ValueError, ValidationError, RecursionError):
        return False
    return True


@router.websocket("/ws/telemetry")
async def telemetry(ws: WebSocket, runtime: RuntimeDep) -> None:
    """Telemetry frames at the configured rate; accepts {"type": "halt"} messages."""
    hub: TelemetryHub = ws.app.state.hub
    settings = ws.app.state.settings
    journal = getattr(ws.app.state, "journal", None)
    if len(hub.clients) >= settings.max_ws_clients:
        reason = f"too many telemetry clients: {len(hub.clients)} connected, the limit is {settings.max_ws_clients}"
        if journal is not None:
            journal.record("refused", "ws", f"refused a telemetry client: {reason}",
                           {"client": ws.client.host if ws.client else None, "limit": settings.max_ws_clients},
                           key="ws-full")
        await ws.accept()
        await ws.close(code=WS_BUSY_CODE, reason=reason)
        return
    box = hub.subscribe()  # before the first await: the count above stays exact
    try:
        await ws.accept()
    except BaseException:
        hub.unsubscribe(box)
        raise
    try:
        box.put(hub.frame_json())  # the first frame at once, not one period later
    except Exception:
        log.exception("telemetry: could not build a frame")
    sender = asyncio.create_task(_send_frames(ws, box, settings.ws_send_timeout_s, journal))
    try:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                break
            text = message.get("text")
            if text is None and message.get("bytes") is not None:
                text = message["bytes"].decode("utf-8", "replace")
            if text is not None and _is_halt(text):
                runtime.loop.halt(WS_HALT_REASON)  # at once, as POST /api/halt
                runtime.control.disarm()
                if journal is not None:
                    client = ws.client.host if ws.client else None
                    journal.record("command", "ws", "halt (websocket)", {"client": client},
                                   key=f"ws-halt:{client}", every_s=UNAUTHENTICATED_INTERVAL_S,
                                   burst=UNAUTHENTICATED_BURST, label=f"halts (websocket) from {client}")
            elif text is not None:
                log.debug("telemetry: ignored a client message that is not {\"type\": \"halt\"}: %.80r", text)
    finally:
        hub.unsubscribe(box)
        sender.cancel()
        try:
            await sender
        except (asyncio.CancelledError, Exception):
            pass
