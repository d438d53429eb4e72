// The sessions next to the run history: one row per park, engage, move or stream (and the hold
// after it), newest first, with who commanded it, its times, its end and the log to download.

import { el, fmtDateTime, MISSING } from "./format.js";

function endText(s) {
  if (s.status === "active") return "active";
  const end = `${s.status}${s.end_state ? ` (${s.end_state})` : ""}`;
  return s.halt_reason ? `${end} — ${s.halt_reason}` : end;
}

/** tbody: the sessions table's body; sessions: GET /api/sessions. */
export function renderSessions(tbody, sessions) {
  tbody.replaceChildren();
  for (const s of sessions) {
    const id = encodeURIComponent(s.id);
    const log = el("a", { href: `/api/sessions/${id}/log.csv`, download: `session-${s.id}.csv`, text: "log.csv" });
    const rows = `${s.rows ?? MISSING}${s.log_error ? ` — ${s.log_error}` : ""}`;
    tbody.append(el("tr", { "data-session": String(s.id), "data-kind": String(s.kind ?? "") },
      el("td", { class: "left", text: String(s.id) }),
      el("td", { class: "left", text: String(s.kind ?? MISSING) }),
      el("td", { class: "left", text: String(s.user ?? MISSING) }),
      el("td", { class: "left", text: fmtDateTime(s.started) }),
      el("td", { class: "left", text: s.ended != null ? fmtDateTime(s.ended) : MISSING }),
      el("td", { class: `left status-${s.end_state ?? s.status}`, text: endText(s) }),
      el("td", { class: "left", text: rows }),
      el("td", {}, log)));
  }
}
