"""What the 3D view needs from viser beyond its public API, in one place, for one viser version.

viser has no authentication, and its server applies any attribute a client names in a
``GuiUpdateMessage`` to the server-side state of that GUI element (``update_cb``, ``props``,
``removed``...): one message from any client could disable the view's HALT for every viewer.
Three guards close that, each built on viser internals checked here against
:data:`SUPPORTED_VISER_VERSION`:

- **Origin guard** (:func:`install_origin_guard`, :func:`allow_origins`): the websocket
  handshake of a viewer port is refused (HTTP 403) when the browser's ``Origin`` is not one of
  that port's allowed origins, so a foreign web page cannot open the view's websocket. A
  request without ``Origin`` is a program, not a browser page, and passes: a local program can
  forge any header, which is why the firewall below exists.
- **Client firewall** (:class:`ClientFirewall`): every message from a viser client goes through
  it first. Only the ``value`` of the one button it guards (HALT) is accepted, dispatched by
  the firewall itself (not through viser's per-element callbacks, which a client message once
  reached), a boolean ``value`` of the display toggles it guards (what the scene draws, such as
  the reachable volume: nothing that moves the platform), plus the client's own camera reports.
  Everything else is dropped and counted.
- **Re-assertion** (:meth:`ClientFirewall.reassert`): the guarded button's server-side state is
  compared with the state it was built with and restored, loudly, if anything changed it.

On another viser version :func:`check_viser` raises :class:`ViserCompatibilityError` and the
view does not start (the console runs without it): a view whose HALT any client could disable
is worse than no view, and the dashboard's HALT does not depend on viser.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import Counter
from typing import Any, Callable, Iterable
from urllib.parse import urlsplit

import viser
from viser import _messages as viser_messages

log = logging.getLogger(__name__)

__all__ = ["SUPPORTED_VISER_VERSION", "ViserCompatibilityError", "ClientFirewall", "allow_origins",
           "check_viser", "disable_sharing", "forget_origins", "install_origin_guard",
           "normalise_origin", "quiet_client"]

#: The notification viser's client raises by itself on a software WebGL renderer; in a box
#: embedded in the dashboard it would cover the platform (the dashboard says it in words instead).
SOFTWARE_RENDERING_NOTICE = "webgl-software-rendering"

#: Largest message a 3D view client may send, bytes (its camera reports and GUI updates are a
#: few hundred bytes); longer closes its connection with 1009 before the message is read.
VISER_MAX_MESSAGE_BYTES = 64 * 1024
#: The one viser version whose internals this module was written against and tested with.
SUPPORTED_VISER_VERSION = "1.1.1"

#: viser internals used here: (module, dotted attribute).
_REQUIRED = (
    ("viser.infra._infra", "websockets.asyncio.server.serve"),
    ("viser.infra._infra", "WebsockServer._handle_incoming_message"),
    ("viser.infra._infra", "WebsockServer.on_client_connect"),
    ("viser.infra._infra", "WebsockServer.disconnect_all_clients"),
    ("viser._messages", "GuiUpdateMessage"),
    ("viser._messages", "ViewerCameraMessage"),
    ("viser._messages", "ShareUrlRequest"),
    ("viser._messages", "ShareUrlDisconnect"),
    ("viser._messages", "RemoveNotificationMessage"),
)


class ViserCompatibilityError(RuntimeError):
    """The installed viser is not the version whose internals the 3D view's guards rely on."""


def check_viser(version: str | None = None) -> None:
    """Raise ViserCompatibilityError unless viser is SUPPORTED_VISER_VERSION and has every
    internal the guards use."""
    import importlib

    installed = viser.__version__ if version is None else version
    if installed != SUPPORTED_VISER_VERSION:
        raise ViserCompatibilityError(
            f"the 3D view's client guards are written for viser {SUPPORTED_VISER_VERSION}, "
            f"installed is viser {installed}: install viser=={SUPPORTED_VISER_VERSION} "
            f"(the 3D view stays off; the dashboard's HALT is unaffected)")
    missing = []
    for module_name, dotted in _REQUIRED:
        obj: Any = importlib.import_module(module_name)
        for part in dotted.split("."):
            obj = getattr(obj, part, None)
            if obj is None:
                missing.append(f"{module_name}.{dotted}")
                break
    if missing:
        raise ViserCompatibilityError(
            f"viser {installed} lacks what the 3D view's client guards use: {', '.join(missing)}")


# --------------------------------------------------------------------------- origin guard

def normalise_origin(origin: str) -> tuple[str, str, int] | None:
    """'http://Host:80' → ('http', 'host', 80); None for anything that is not an http(s) origin."""
    try:
        parts = urlsplit(origin.strip())
        port = parts.port
    except ValueError:
        return None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return None
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        return None
    return parts.scheme, parts.hostname.lower(), port or (443 if parts.scheme == "https" else 80)


_policies: dict[int, frozenset[tuple[str, str, int]]] = {}
_policies_lock = threading.Lock()
_guard_installed = False
#: Websocket handshakes refused by the origin guard, and when that was last logged.
refused_handshakes = 0
_last_refusal_log = 0.0


def allow_origins(port: int, origins: Iterable[str]) -> frozenset[tuple[str, str, int]]:
    """Set the browser origins allowed to open the websocket of the viewer listening on ``port``.
    An origin that is not an http(s) origin is a configuration error (ValueError)."""
    allowed = set()
    for origin in origins:
        norm = normalise_origin(origin)
        if norm is None:
            raise ValueError(f"allowed origin {origin!r} is not scheme://host[:port] (http or https)")
        allowed.add(norm)
    with _policies_lock:
        _policies[port] = frozenset(allowed)
    return frozenset(allowed)


def forget_origins(port: int) -> None:
    with _policies_lock:
        _policies.pop(port, None)


def origin_refusal(port: int, origin: str | None) -> str | None:
    """Why a websocket handshake on ``port`` with this Origin header is refused, or None."""
    if origin is None:
        return None
    with _policies_lock:
        allowed = _policies.get(port)
    if allowed is None:
        return "the 3D view is not accepting connections on this port"
    if normalise_origin(origin) not in allowed:
        return f"origin {origin[:200]!r} is not allowed to open the 3D view's websocket"
    return None


def _count_refusal(why: str) -> None:
    global refused_handshakes, _last_refusal_log
    with _policies_lock:
        refused_handshakes += 1
        now = time.monotonic()
        if now - _last_refusal_log < 5.0:
            return
        _last_refusal_log = now
        count = refused_handshakes
    log.warning("3D view: websocket refused (%d so far): %s", count, why)


class _Overlay:
    """A stand-in for a module: the given attributes replaced, every other one the module's."""

    def __init__(self, real: Any, **overrides: Any):
        self._real = real
        self.__dict__.update(overrides)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


def install_origin_guard() -> None:
    """Make every viser server started from now on check the Origin of its websocket handshakes.

    viser calls ``websockets.asyncio.server.serve`` through the ``websockets`` name of its
    ``viser.infra._infra`` module: that one name is replaced by an overlay whose ``serve`` wraps
    the request hook. The ``websockets`` package itself is not touched. Idempotent.
    """
    global _guard_installed
    check_viser()
    from http import HTTPStatus

    from viser.infra import _infra

    with _policies_lock:
        if _guard_installed:
            return
        real = _infra.websockets
        real_serve = real.asyncio.server.serve

        def serve(handler, host=None, port=None, *, process_request=None, **kwargs):
            def guarded(connection, request):
                if request.headers.get("Upgrade", "").lower() == "websocket":
                    why = origin_refusal(connection.local_address[1], request.headers.get("Origin"))
                    if why is not None:
                        _count_refusal(why)
                        return connection.respond(HTTPStatus.FORBIDDEN, why + "\n")
                return None if process_request is None else process_request(connection, request)

            # viser asks for 50 MB messages (for renders the console never requests): a client's
            # message is bounded here, checked on each frame's header before its payload is read.
            kwargs["max_size"] = VISER_MAX_MESSAGE_BYTES
            return real_serve(handler, host, port, process_request=guarded, **kwargs)

        _infra.websockets = _Overlay(real, asyncio=_Overlay(
            real.asyncio, server=_Overlay(real.asyncio.server, serve=serve)))
        _guard_installed = True


def disable_sharing(server: viser.ViserServer) -> None:
    """Hide the share button and drop the share-tunnel request handlers (no public tunnel)."""
    server.gui.configure_theme(show_share_button=False, control_width="medium")
    ws = server._websock_server
    for message_cls in (viser_messages.ShareUrlRequest, viser_messages.ShareUrlDisconnect):
        if message_cls in ws._incoming_handlers:
            ws.unregister_handler(message_cls)


def quiet_client(server: viser.ViserServer) -> None:
    """An uncluttered client for a box embedded in the dashboard: no logo, no share button, and
    the client's own software-rendering notice taken down as each client connects and again at
    its first camera reports (the client raises the notice as its page mounts, which on a busy
    machine may come after its websocket opened; its camera reports come after both)."""
    server.gui.configure_theme(show_logo=False, show_share_button=False, control_width="medium")

    def take_down(client: Any) -> None:
        reports = [0]

        def send(*_: Any) -> None:
            client._websock_connection.queue_message(
                viser_messages.RemoveNotificationMessage(SOFTWARE_RENDERING_NOTICE))

        def on_camera(_camera: Any) -> None:
            reports[0] += 1
            if reports[0] <= 3:
                send()

        send()
        client.camera.on_update(on_camera)

    server.on_client_connect(take_down)


# --------------------------------------------------------------------------- client firewall

#: Client messages that only touch the sending client's own state (its camera).
_PASS_THROUGH = (viser_messages.ViewerCameraMessage,)
_CAMERA_VECTORS = {"wxyz": 4, "position": 3, "look_at": 3, "up_direction": 3}


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def camera_report_ok(message: Any) -> bool:
    """A client's camera report is finite numbers of the right shapes (else viser's handler
    would raise on its event loop)."""
    for name, n in _CAMERA_VECTORS.items():
        v = getattr(message, name, None)
        if not isinstance(v, (tuple, list)) or len(v) != n or not all(map(_is_number, v)):
            return False
    sizes = (message.image_height, message.image_width)
    return (all(_is_number(getattr(message, k, None)) for k in ("fov", "near", "far"))
            and all(isinstance(k, int) and 0 < k < 100_000 for k in sizes))


class ClientFirewall:
    """Filters every message viser clients send to one ViserServer (see the module docstring).

    Parameters
    ----------
    server : the viser server, just started (before any GUI element exists).
    allowed : normalised origins (:func:`normalise_origin`) a client's ``Origin`` must be in.
    """

    def __init__(self, server: viser.ViserServer, allowed: frozenset[tuple[str, str, int]]):
        self._server = server
        self._ws = server._websock_server
        self._allowed = allowed
        self._lock = threading.Lock()
        self._admitted: set[int] = set()
        self._buttons: dict[str, Callable[[int], None]] = {}
        self._toggles: dict[str, Callable[[bool], None]] = {}
        self._canonical: dict[str, tuple[Any, Any, dict]] = {}
        self.refused: Counter[str] = Counter()
        self.presses = 0
        self.reasserted = 0
        self._last_log = 0.0
        self._ws_dispatch = self._ws._handle_incoming_message
        self._ws._handle_incoming_message = self._dispatch_server
        self._ws.on_client_connect(self._on_connect)
        self._ws.on_client_disconnect(self._on_disconnect)
        # A client that connected before the firewall was in place reconnects through it.
        self._ws.disconnect_all_clients()

    # --- the guarded button ---

    def guard_button(self, handle: Any, on_press: Callable[[int], None]) -> None:
        """Accept ``{"value": ...}`` updates of this button (a press: ``on_press(client_id)``,
        called on viser's event loop, must not block) and nothing else; remember its state."""
        impl = handle._impl
        impl.update_cb = []          # presses are dispatched here, not through viser's callbacks
        with self._lock:
            self._buttons[impl.uuid] = on_press
            self._canonical[impl.uuid] = (handle, dataclasses.replace(impl.props), self._fields_of(impl))

    def guard_toggle(self, handle: Any, on_change: Callable[[bool], None]) -> None:
        """Accept ``{"value": True | False}`` updates of this checkbox, a display option of the
        view (``on_change(value)``, called on viser's event loop, must not block), and nothing
        else: no other field, no other type of value."""
        handle._impl.update_cb = []
        with self._lock:
            self._toggles[handle._impl.uuid] = on_change

    @staticmethod
    def _fields_of(impl: Any) -> dict:
        return {"update_cb": list(impl.update_cb), "removed": impl.removed, "is_button": impl.is_button,
                "sync_cb": impl.sync_cb, "parent_container_id": impl.parent_container_id,
                "value": impl.value, "uuid": impl.uuid}

    def reassert(self) -> list[str]:
        """Restore every guarded button's server-side state and props to what it was built with;
        returns what had to be restored (normally nothing)."""
        restored: list[str] = []
        with self._lock:
            items = list(self._canonical.values())
        for handle, props, fields in items:
            impl = handle._impl
            current = self._fields_of(impl)
            for name, value in fields.items():
                if current[name] != value:
                    setattr(impl, name, list(value) if name == "update_cb" else value)
                    restored.append(name)
            registry = impl.gui_api._gui_input_handle_from_uuid
            if registry.get(fields["uuid"]) is not handle:
                registry[fields["uuid"]] = handle
                restored.append("registration")
            try:
                same = type(impl.props) is type(props) and impl.props == props
            except Exception:                      # a props object that cannot even be compared
                same = False
            if not same:
                impl.props = dataclasses.replace(props)
                for field in dataclasses.fields(props):   # every viewer gets the canonical props
                    handle._queue_update(field.name, getattr(props, field.name))
                restored.append("props")
        if restored:
            self.reasserted += 1
            log.error("3D view: the HALT button's state was changed (%s); restored", ", ".join(restored))
        return restored

    # --- dispatch ---

    async def _on_connect(self, conn: Any) -> None:
        # The handshake guard refused foreign origins already; checked again here so that a
        # client is admitted only by this firewall's own reading of its Origin.
        connection = self._ws._live_connections.get(conn.client_id)
        origin = None if connection is None else connection.request.headers.get("Origin")
        if connection is None or (origin is not None and normalise_origin(origin) not in self._allowed):
            self._refuse(conn.client_id, "connection from a foreign origin")
            if connection is not None:
                await connection.close(1008, "origin not allowed")
            return
        with self._lock:
            self._admitted.add(conn.client_id)
        own = conn._handle_incoming_message

        async def dispatch_connection(client_id: int, message: Any) -> None:
            if isinstance(message, _PASS_THROUGH) and self._is_admitted(client_id) and camera_report_ok(message):
                await own(client_id, message)
            # Anything else addressed to this client's own scope is dropped: the view has no
            # client-scoped elements. It is counted once, at the server-level dispatch.

        conn._handle_incoming_message = dispatch_connection

    def _on_disconnect(self, conn: Any) -> None:
        with self._lock:
            self._admitted.discard(conn.client_id)

    def _is_admitted(self, client_id: int) -> bool:
        with self._lock:
            return client_id in self._admitted

    async def _dispatch_server(self, client_id: int, message: Any) -> None:
        if not self._is_admitted(client_id):
            self._refuse(client_id, f"{type(message).__name__} from a client not admitted")
            return
        if isinstance(message, _PASS_THROUGH):
            if camera_report_ok(message):
                await self._ws_dispatch(client_id, message)
            else:
                self._refuse(client_id, "malformed ViewerCameraMessage")
            return
        if isinstance(message, viser_messages.GuiUpdateMessage):
            on_press = self._buttons.get(message.uuid)
            updates = message.updates
            if on_press is not None and isinstance(updates, dict) and set(updates) == {"value"}:
                self.presses += 1
                on_press(client_id)
                return
            on_change = self._toggles.get(message.uuid)
            if (on_change is not None and isinstance(updates, dict) and set(updates) == {"value"}
                    and isinstance(updates["value"], bool)):
                on_change(updates["value"])
                return
            what = "GuiUpdateMessage " + (
                ",".join(sorted(map(str, updates))) if isinstance(updates, dict) else "(no updates)")
            self._refuse(client_id, what)
            return
        self._refuse(client_id, type(message).__name__)

    def _refuse(self, client_id: int, what: str) -> None:
        self.refused[what] += 1
        now = time.monotonic()
        if now - self._last_log > 5.0:
            self._last_log = now
            log.warning("3D view: dropped a client message (%s, client %s; %d dropped so far)",
                        what, client_id, sum(self.refused.values()))
