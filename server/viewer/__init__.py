"""The viser 3D view of the platform: a live scene drawn from the loop's telemetry, and a HALT.

The package: :class:`Viewer` (its life cycle, here) built from its parts, the scene
(`scene_build`), the GUI panel (`panel`), the HALT button (`halt`), the update thread
(`updates`), the frame reading (`frames`) and the reachable volume (`volume`).

What the scene shows, its units and colours: :mod:`server.viewer.scene` (pure geometry). How the view
is protected from its clients (viser has no authentication): :mod:`server.viewer.viser_compat`. In
short, the view binds loopback unless told otherwise, a browser page from a foreign origin
cannot open its websocket, and a client can do exactly two things: press HALT, and show or hide
the reachable volume (a display option).

Layout, for a view embedded in the dashboard: a small floating panel in the top-right corner
holds HALT, the console state (coloured by :func:`server.viewer.scene.state_style`), the holder
and the reachable volume's checkbox (:mod:`server.viewer.volume`); viser's own control panel,
with cond(D), the halt reason, the warnings and the legend, starts minimised; no logo, no share
button, no software-rendering notice (:func:`server.viewer.viser_compat.quiet_client`); the
camera is fitted to the platform's whole workspace.

The update thread never runs inside the control cycle: it only calls ``snapshot()``, which
returns a copy of the loop's latest frame, and a HALT press reaches ``halt()`` through a thread
of its own, so neither a slow halt nor a slow scene holds up the other.
"""
from __future__ import annotations

import logging
import math
import threading
from collections import deque
from types import MappingProxyType
from typing import Any, Callable, Iterable, Mapping

import numpy as np
import viser

from control_core.config import Config
from control_core.model.kinematics import Geometry

from . import viser_compat
from .frames import COND_WARN_FRACTION, HALT_REASON, own_origins, pose_from_document
from .halt import HaltButton
from .panel import GuiPanel
from .scene_build import SceneBuilder
from .updates import SceneUpdates

log = logging.getLogger(__name__)

__all__ = ["Viewer", "HALT_REASON", "COND_WARN_FRACTION", "pose_from_document", "own_origins"]


class Viewer(SceneBuilder, GuiPanel, HaltButton, SceneUpdates):
    """The viser 3D view, updated from telemetry frames at ``rate_hz`` in its own thread.

    Parameters
    ----------
    cfg : the platform config (geometry, actuator capacities, default cond_halt).
    snapshot : returns the latest telemetry frame (docs/API.md websocket frame plus "run_id",
        "halt_reason", "margins", "pose_cmd", "payload", "cond_halt"); must be cheap and never
        block on the control cycle.
    halt : called with HALT_REASON when the operator presses HALT in the view.
    host, port : where viser listens (loopback by default); viser moves to the next free port
        when ``port`` is busy (``port=0``: any free port) — read :attr:`port`.
    rate_hz : update rate of the scene, Hz.
    allowed_origins : browser origins besides the view's own (:func:`own_origins`) allowed to
        open its websocket, e.g. the console's ``http://127.0.0.1:8000``.
    """

    def __init__(self, cfg: Config, snapshot: Callable[[], dict], halt: Callable[[str], None],
                 host: str = "127.0.0.1", port: int = 8080, rate_hz: float = 30.0,
                 allowed_origins: Iterable[str] = ()):
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and 0 < rate_hz <= 240):
            raise ValueError(f"viewer rate_hz must be in (0, 240] Hz, got {rate_hz!r}")
        self._allowed_origins = tuple(allowed_origins)
        for origin in self._allowed_origins:
            if viser_compat.normalise_origin(origin) is None:
                raise ValueError(f"allowed origin {origin!r} is not scheme://host[:port] (http or https)")
        self._cfg = cfg
        self._snapshot = snapshot
        self._halt = halt
        self._host = host
        self._requested_port = port
        self._rate_hz = float(rate_hz)
        self._geom = Geometry.from_config(cfg)
        self._push_capacity = cfg.actuator.push_capacity
        self._pull_capacity = cfg.actuator.pull_capacity

        self._server: viser.ViserServer | None = None
        self._firewall: viser_compat.ClientFirewall | None = None
        self._thread: threading.Thread | None = None
        self._halt_thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._halt_pressed = threading.Event()
        self._lock = threading.RLock()
        self._h: dict[str, Any] = {}
        self._payload_key: tuple | None = None
        self._pose: np.ndarray | None = None
        self._fractions = np.full(6, np.nan)
        self._frames = 0
        self._skipped = 0
        self._last_key: str | None = None
        self._payload_repr: str | None = None
        self._sent: dict[tuple, Any] = {}
        self._update_s: deque[float] = deque(maxlen=1000)
        self._update_t: deque[float] = deque(maxlen=1000)
        self._snapshot_errors = 0
        self._last_error_log = 0.0
        self._halt_presses = 0
        self._halts_called = 0
        self._first_press_t: float | None = None
        self._halt_latency_s: deque[float] = deque(maxlen=1000)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "Viewer":
        """Check viser, start it on host:port behind its guards, build the scene, start the
        update and halt threads. Raises ViserCompatibilityError on an unsupported viser."""
        with self._lock:
            if self._server is not None:
                return self
            viser_compat.check_viser()
            viser_compat.install_origin_guard()
            server = viser.ViserServer(host=self._host, port=self._requested_port,
                                       label="Stewart platform", verbose=False)
            try:
                port = server.get_port()
                allowed = viser_compat.allow_origins(port, [*own_origins(self._host, port),
                                                            *self._allowed_origins])
                self._firewall = viser_compat.ClientFirewall(server, allowed)
                self._server = server
                viser_compat.disable_sharing(server)
                viser_compat.quiet_client(server)
                self._build_scene(server)
                self._build_gui(server)
            except Exception:
                viser_compat.forget_origins(server.get_port())
                server.stop()
                self._server = None
                self._firewall = None
                raise
        self._stop.clear()
        self._halt_thread = threading.Thread(target=self._halt_worker, name="viser-view-halt", daemon=True)
        self._halt_thread.start()
        self._thread = threading.Thread(target=self._run, name="viser-view-update", daemon=True)
        self._thread.start()
        log.info("3D view (viser) on %s", self.url)
        return self

    def stop(self) -> None:
        """Stop the threads (bounded joins) and the viser server. Idempotent."""
        self._stop.set()
        self._halt_pressed.set()
        for thread in (self._thread, self._halt_thread):
            if thread is not None:
                thread.join(timeout=5.0)
        self._thread = self._halt_thread = None
        with self._lock:
            server, self._server = self._server, None
            if server is not None:
                viser_compat.forget_origins(server.get_port())
                server.stop()

    @property
    def port(self) -> int:
        """The port viser really listens on (it moves on when the requested one is busy)."""
        if self._server is None:
            raise RuntimeError("the 3D view is not started")
        return self._server.get_port()

    @property
    def url(self) -> str:
        host = f"[{self._host}]" if ":" in self._host else self._host
        return f"http://{host}:{self.port}"

    @property
    def server(self) -> viser.ViserServer:
        """The underlying ViserServer (for tests and embedding)."""
        if self._server is None:
            raise RuntimeError("the 3D view is not started")
        return self._server

    @property
    def handles(self) -> Mapping[str, Any]:
        """The scene and GUI handles by name, read-only (for tests and embedding)."""
        return MappingProxyType(self._h)

    @property
    def firewall(self) -> viser_compat.ClientFirewall:
        """The client firewall: counts of dropped messages and presses (for tests)."""
        if self._firewall is None:
            raise RuntimeError("the 3D view is not started")
        return self._firewall
