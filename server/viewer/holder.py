"""The holder of control in the 3D view: a read-only text "In control: NAME" (or "nobody") in
the view's Console panel, beside HALT, kept current by a small thread of its own (four looks a
second, so a change shows within a second; an unchanged name costs nothing). The name comes from
the view's frames (``control``: server/operation/runtime.py adds the holder to them); the text cannot be
edited from a browser (disabled, and the view's client firewall drops GUI updates)."""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

#: Seconds between two looks at the holder.
PERIOD_S = 0.25
LABEL = "In control"


def holder_text(holder: str | None) -> str:
    """What the text says: the holder's name, or "nobody"."""
    return holder if isinstance(holder, str) and holder else "nobody"


class HolderText:
    """The text element and its updating thread; ``stopped()`` true ends the thread."""

    def __init__(self, gui: Any, snapshot: Callable[[], dict | None], stopped: Callable[[], bool]):
        self._snapshot = snapshot
        self._stopped = stopped
        self._wake = threading.Event()
        self.handle = gui.add_text(LABEL, initial_value=holder_text(self._holder()), disabled=True,
                                   hint="who is in control of the platform (take, release and hand over in "
                                        "the dashboard)")
        self._thread = threading.Thread(target=self._run, name="viser-view-holder", daemon=True)
        self._thread.start()

    def _holder(self) -> str | None:
        try:
            frame = self._snapshot()
        except Exception:   # the loop is being restarted: keep what is shown
            return None
        return frame.get("control") if isinstance(frame, dict) else None

    def update(self) -> None:
        """Show the holder now (only when the text differs)."""
        text = holder_text(self._holder())
        if self.handle.value != text:
            self.handle.value = text

    def _run(self) -> None:
        while not self._wake.wait(PERIOD_S):
            if self._stopped():
                return
            try:
                self.update()
            except Exception:
                log.exception("3D view: the holder's name could not be shown")
                return


def attach(gui: Any, snapshot: Callable[[], dict | None], stopped: Callable[[], bool]) -> HolderText:
    """Add "In control: NAME" to ``gui`` (inside the panel being built) and keep it current."""
    return HolderText(gui, snapshot, stopped)
