"""The 3D view's GUI panel: HALT and the console state in a floating panel, cond(D), the halt
reason, the warnings and the legend in viser's control panel, and their updates."""
from __future__ import annotations

import html
import math

import viser

from . import scene as sc
from . import holder as viewer_holder
from . import volume as vol
from .frames import _STATUS_OK_COLOUR, _STATUS_WARN_COLOUR, COND_WARN_FRACTION, _float


class GuiPanel:
    """Builds and updates the GUI handles in ``self._h`` (a part of :class:`server.viewer.Viewer`)."""

    def _build_gui(self, server: viser.ViserServer) -> None:
        gui = server.gui
        h = self._h
        # HALT and the state word in a small panel of their own that stays open in a corner;
        # the details live in viser's control panel, minimised so it covers nothing.
        h["halt_panel"] = panel = gui.add_panel()
        with panel.add_tab("Console"):
            h["halt_button"] = gui.add_button("HALT", color="red", icon=viser.Icon.HAND_STOP,
                                              hint="Emergency halt: valves to zero, latched")
            h["state_html"] = gui.add_html(self._state_html("(no telemetry yet)", None, None))
            h["holder_text"] = viewer_holder.attach(gui, self._snapshot, lambda: self._server is not server).handle
            h["volume"] = vol.ReachVolume(server, self._cfg, self._geom, self.firewall.guard_toggle,
                                      lambda: self._server is not server)
        panel.float(x=-8, y=8, width=240)
        self.firewall.guard_button(h["halt_button"], self._on_halt_press)
        h["status_html"] = gui.add_html(self._status_html(None, None, [], None))
        h["legend"] = gui.add_markdown(
            f"**Scene in metres.** **Force arrows**: {sc.ARROW_M_PER_KGF:g} m per kgf of |f_P_ix| "
            f"({100 * sc.ARROW_M_PER_KGF:.2f} m per 100 kgf), at least {sc.ARROW_MIN_M:g} m long; "
            f"blue = compression (f < 0), red = tension; each labelled in kgf at its link's "
            f"midpoint. **Links**: load margin min(push, pull) / capacity, green "
            f">= {sc.MARGIN_GREEN_FRACTION:.0%}, amber {sc.MARGIN_AMBER_FRACTION:.0%}, red 0 %. "
            f"**Ghost**: commanded pose. **Platform colour**: the console state. **Reachable volume** "
            f"(blue, the checkbox beside HALT): the boundary of the positions of the platform's origin at its "
            f"current orientation (in {vol.ANGLE_STEP_DEG:g}° steps) with the payload in force, every link "
            f"within its stroke, cond(D) below the halt threshold and every load margin above zero; a ray "
            f"march from the neutral position along {10 * 4 ** vol.SUBDIVISIONS + 2} directions.")
        gui.main_panel.minimize()


    @staticmethod
    def _state_html(state: str, cond: float | None, cond_halt: float | None) -> str:
        style = sc.state_style(state)
        near = cond is not None and cond_halt is not None and (
            not math.isfinite(cond) or cond >= COND_WARN_FRACTION * cond_halt)
        cond_colour = _STATUS_WARN_COLOUR if near else "inherit"
        cond_text = "n/a" if cond is None else f"{cond:.1f}"
        halt_text = "" if cond_halt is None else f" / {cond_halt:g}"
        return (f'<div style="font-family: sans-serif; line-height: 1.3; white-space: normal">'
                f'<div style="color: {style.text_hex}; font-size: 16px"><b>{html.escape(state.upper())}</b></div>'
                f'<div style="color: {style.text_hex}; font-size: 13px">{html.escape(style.words)}</div>'
                f'<div style="font-size: 13px; color: {cond_colour}">cond(D) {cond_text}{halt_text}</div>'
                f'</div>')

    @staticmethod
    def _status_html(cond: float | None, cond_halt: float | None, warnings: list[str],
                     halt_reason: str | None) -> str:
        near = cond is not None and cond_halt is not None and (
            not math.isfinite(cond) or cond >= COND_WARN_FRACTION * cond_halt)
        colour = _STATUS_WARN_COLOUR if near else _STATUS_OK_COLOUR
        cond_text = "n/a" if cond is None else f"{cond:.1f}"
        halt_text = "n/a" if cond_halt is None else f"{cond_halt:g}"
        parts = [
            '<div style="font-family: sans-serif; line-height: 1.5">',
            f'<div>cond(D): <b style="color: {colour}">{cond_text}</b> (halt at {halt_text})</div>',
        ]
        if halt_reason:
            parts.append(f'<div style="color: {_STATUS_WARN_COLOUR}">Halt: {html.escape(halt_reason)}</div>')
        for w in warnings[:5]:
            parts.append(f'<div style="color: #e65100">&#9888; {html.escape(str(w))}</div>')
        parts.append("</div>")
        return "".join(parts)

    def _update_status(self, frame: dict) -> None:
        state = frame.get("state")
        state = state if isinstance(state, str) else "unknown"
        cond = _float(frame, "cond")
        cond_halt = _float(frame, "cond_halt")
        if cond_halt is None:
            cond_halt = float(self._cfg.safety.cond_halt)
        warnings = frame.get("warnings")
        warnings = [str(w) for w in warnings] if isinstance(warnings, list) else []
        halt_reason = frame.get("halt_reason")
        halt_reason = halt_reason if isinstance(halt_reason, str) else None
        near = cond is not None and (not math.isfinite(cond) or cond >= COND_WARN_FRACTION * cond_halt)
        cond_text = "n/a" if cond is None else f"{cond:.1f}"
        text = f"state: {state} | cond(D) {cond_text} / {cond_halt:g}"
        if near:
            text = "NEAR HALT THRESHOLD | " + text
        if halt_reason:
            text += f" | halt: {halt_reason}"
        style = sc.state_style(state)
        self._set("platform_plate", "color", style.platform_rgb)
        self._set("status_label", "text", text)
        self._set("state_html", "content", self._state_html(state, cond, cond_halt))
        self._set("status_html", "content", self._status_html(cond, cond_halt, warnings, halt_reason))
