"""The 3D view's HALT button: a press on viser's event loop is handed to a thread of its own that
calls ``halt()`` once per burst of presses, so neither a slow halt nor a slow scene holds up the other."""
from __future__ import annotations

import logging
import time

from .frames import HALT_REASON

log = logging.getLogger("server.viewer")


class HaltButton:
    """HALT presses → ``self._halt(HALT_REASON)`` (a part of :class:`server.viewer.Viewer`)."""

    def _on_halt_press(self, _client_id: int) -> None:
        """A HALT press from a client (on viser's event loop): hand it to the halt thread."""
        self._halt_presses += 1
        if self._first_press_t is None:
            self._first_press_t = time.perf_counter()
        self._halt_pressed.set()

    def _halt_worker(self) -> None:
        """Calls halt() once per burst of presses, off viser's event loop."""
        while True:
            self._halt_pressed.wait()
            if self._stop.is_set():
                return
            self._halt_pressed.clear()
            pressed_t, self._first_press_t = self._first_press_t, None
            try:
                self._halt(HALT_REASON)
                self._halts_called += 1
            except Exception:
                log.exception("halt() from the 3D view failed")
            if pressed_t is not None:
                self._halt_latency_s.append(time.perf_counter() - pressed_t)
            log.warning("HALT pressed in the 3D view")
