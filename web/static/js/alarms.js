// Latched alarms (ISA-18.2): every halt, fault, lost connection and unconfirmed HALT becomes an
// alarm with its time, the trajectory time t, the cause in operator words, the values involved and
// the next step. An alarm stays (in the alarm bar and the list) until it is acknowledged; an
// acknowledged alarm stays in the list as history. The console's own event journal
// (GET /api/events) is shown beside it.
//
// Halts and faults are the server's alarms (GET /api/alarms): shared by every browser, acknowledged
// for all at once (POST /api/alarms/{id}/ack, who acknowledged journaled), fetched again whenever
// the telemetry frame's alarms_rev changes. Only what the server cannot know is this browser's own:
// the lost connection and the unconfirmed HALT.

import { ApiError, request } from "./api.js";
import { $, el, fmtAge, fmtClock, fmtDateTime, fmtNum } from "./format.js";
import { MODE_STATES, RUN_STATES, stateWords } from "./states.js";

const STORE_KEY = "stewart-console.alarms";
const KEEP = 200;                 // alarms kept in the list (this browser)
const JOURNAL_LIMIT = 100;        // events asked of GET /api/events

/** Severity order of the alarm kinds: the alarm bar shows the highest unacknowledged one. */
const SEVERITY = { halt_unconfirmed: 4, connection: 3, fault: 2, halt: 2 };

/** A server alarm (GET /api/alarms) as the page shows an alarm. */
export function fromServer(s) {
  const reason = s.reason ?? null;
  const words = reason != null ? explainReason(reason) : explainCause(s);
  // A halt during a run has a trajectory time t; one during an operating mode names the mode.
  const during = MODE_STATES.has(s.during) ? `while ${stateWords(s.during)} (no run: t does not apply)` : "";
  const t = RUN_STATES.has(s.during) && Number.isFinite(s.t) ? s.t : null;
  // A cause that came back is listed at its own (latest) time, the first one said beside it.
  const last = Number.isFinite(s.last_raised) ? s.last_raised : s.raised;
  return {
    id: s.id, server: true, kind: s.kind ?? "fault", key: `server:${s.cause}`, priority: s.priority,
    time: last, firstTime: s.raised, raisedAt: last * 1000, t, raw: reason, count: s.count ?? 1,
    cause: words.cause,
    values: [words.values, reason && words.values !== reason ? `console: “${reason}”` : "", during,
      s.count > 1 ? `${s.count} times, first at ${fmtClock(s.raised)}` : ""].filter(Boolean).join("; "),
    next: words.next, active: s.cleared == null, acked: s.acknowledged_by != null,
    ackedAt: s.acknowledged ?? null, ackedBy: s.acknowledged_by ?? null, shelvedUntil: s.shelved_until ?? null,
  };
}

/** An alarm of the server without a halt reason (a stream's) in operator words: {cause, values, next}. */
export function explainCause(s) {
  const cause = String(s?.cause ?? "");
  const text = String(s?.text ?? cause);
  if (cause === "stream:held") {
    return { cause: "Pose stream without targets: the platform stopped and holds", values: text,
      next: "Check the sender (motion-cueing software, network); it parks on its own if no target comes. Stop stream to keep holding." };
  }
  if (cause === "stream:lost") {
    return { cause: "Pose stream lost: the platform parks on its own", values: text,
      next: "Check the sender and the network; Engage and Start stream again once it sends." };
  }
  if (cause === "stream:dropped") {
    return { cause: "Pose stream targets dropped: not from the sender followed", values: text,
      next: "A sender restarted on another port? Press Accept new source in Operating modes to follow it." };
  }
  return { cause: text, values: "", next: "Read the alarm; make the platform safe." };
}

/**
 * A loop halt reason in operator words: {cause, values, next}. The reason texts are the loop's
 * (control_core/runtime/loop.py); anything not recognised is shown as it is, with a generic next step.
 */
export function explainReason(raw) {
  const r = String(raw ?? "").trim();
  const m = (re) => r.match(re);
  let x;
  if (!r) return { cause: "Halted (no reason given by the console)", values: "", next: "Make the platform safe, then Reset." };
  if ((x = m(/^operator halt(?: \(([^)]+)\))?/i))) {
    const VIA = { websocket: "the dashboard's HALT", rest: "a HALT request over HTTP", script: "a script",
      "halt port": "the halt port", "3d view": "the 3D view's HALT" };
    const via = x[1] ? VIA[x[1].toLowerCase()] ?? x[1] : null;
    return { cause: via ? `Emergency HALT pressed (${via})` : "Emergency HALT pressed", values: "valves closed at once, latched",
      next: "Find out why HALT was pressed; when the platform is safe, Reset and run again." };
  }
  if ((x = m(/cond\(D\)\s*=\s*([\d.eE+-]+)\s*above the halt threshold\s*([\d.eE+-]+)/))) {
    return { cause: "Platform too close to a singular pose: cond(D) passed the halt threshold",
      values: `cond(D) ${fmtNum(+x[1], 1)} > threshold ${x[2]}`,
      next: "Check the trajectory's safety report (cond(D) chart). Before Reset, set the threshold above the cond(D) where the platform stands, or it halts again at once. Change the trajectory, or raise the threshold only if the report shows the pose is safe." };
  }
  if ((x = m(/link (\d) load margin (push|pull)\s*([\d.eE+-]+)\s*kgf/i))) {
    return { cause: `Cylinder of link ${x[1]} out of force (${x[2]} load margin used up)`,
      values: `link ${x[1]} ${x[2]} margin ${fmtNum(+x[3], 1)} kgf ≤ 0`,
      next: "Reduce the payload or move it toward the platform centre; check the payload in force and the supply pressure." };
  }
  if ((x = m(/load margin fault:?\s*(.*)$/i))) {
    return { cause: "A cylinder ran out of force (load margin used up)", values: x[1],
      next: "Reduce the payload or move it toward the platform centre; check the payload in force." };
  }
  if ((x = m(/link (\d) length ([\d.eE+-]+) cm out of range \[([\d.eE+-]+),\s*([\d.eE+-]+)\] cm(?: \(LVDT ([\d.eE+-]+) V\))?/))) {
    return { cause: `Link ${x[1]} measured outside its stroke`,
      values: `l${x[1]} = ${fmtNum(+x[2], 2)} cm, range ${x[3]}–${x[4]} cm${x[5] ? `, LVDT ${x[5]} V` : ""}`,
      next: `Check the LVDT of link ${x[1]} and its wiring; if the platform really went there, check the trajectory's report.` };
  }
  if ((x = m(/gyro ([PQR]) saturated \(([\d.eE+-]+) V, range ±([\d.eE+-]+) V\)/))) {
    return { cause: "Platform turning faster than the gyro can measure",
      values: `gyro ${x[1]} at ${x[2]} V (full scale ±${x[3]} V)`,
      next: "Usually an oscillation: check the gain (k* is the calibrated one) and the payload; then Reset and run again." };
  }
  if ((x = m(/LVDT (\d) stuck at ([\d.eE+-]+) V for (\d+) cycles/))) {
    return { cause: `Link ${x[1]} does not move while its valve is driven`,
      values: `LVDT ${x[1]} unchanged at ${x[2]} V for ${x[3]} cycles`,
      next: `Check the hydraulic supply, the valve and the LVDT of link ${x[1]}.` };
  }
  if ((x = m(/lost I\/O frames:\s*(\d+)/))) {
    return { cause: "Contact with the I/O unit lost", values: `${x[1]} sensor frames missing in a row`,
      next: "Check the I/O unit, its power and the network cable; then Reset." };
  }
  if ((x = m(/(LVDT|gyro) (\w) reads a non-finite value/))) {
    return { cause: `Sensor ${x[1]} ${x[2]} gives no valid reading`, values: r,
      next: `Check the ${x[1]} ${x[2]} sensor and its wiring.` };
  }
  if (m(/malformed sensor frame/)) {
    return { cause: "The I/O unit sent a malformed sensor frame", values: r,
      next: "Check the I/O unit's firmware and configuration." };
  }
  if (m(/singular configuration/)) {
    return { cause: "Platform at a singular pose (cond(D) unbounded)", values: r,
      next: "Do not drive the platform from the console; bring it to a safe pose by hand if needed." };
  }
  if (m(/pose estimate failed|cannot estimate the pose/)) {
    return { cause: "The pose could not be estimated from the sensors", values: r,
      next: "Check the LVDTs and the gyro; then Reset." };
  }
  if (m(/internal error|non-finite valve command/)) {
    return { cause: "Internal error of the control cycle", values: r,
      next: "Keep the platform stopped; save the server log and report it." };
  }
  return { cause: `Halted: ${r}`, values: "", next: "Read the reason; make the platform safe; then Reset." };
}

export class Alarms {
  /** onChange(): the banner or the controls may follow the alarms. */
  constructor({ onChange } = {}) {
    this.onChange = onChange ?? (() => {});
    this.items = [];
    this.seq = 0;
    this.journalAvailable = null;   // null: not asked yet; false: 404
    this.journal = [];
    try {
      const kept = JSON.parse(localStorage.getItem(STORE_KEY) || "[]");
      if (Array.isArray(kept)) this.items = kept.filter((a) => a && a.id && !a.server).slice(0, KEEP);
    } catch { /* no storage: this page only */ }
    this.seq = this.items.reduce((n, a) => Math.max(n, a.seq ?? 0), 0);
    this.serverRev = null;       // the alarms_rev of the server alarms shown
    this.serverText = null;      // their JSON, as fetched
    this.serverFetching = false;
    this.onAuthError = () => {};
    this.onServer = () => {};    // called with the server alarms as the page shows them, after each fetch
    $("alarm-bar-ack").addEventListener("click", () => { const a = this.top(); if (a) this.ack(a.id); });
    $("alarms-ack-all").addEventListener("click", () => this.ackAll());
    $("journal-refresh").addEventListener("click", () => this.refreshJournal());
    $("alarm-list").addEventListener("click", (ev) => {
      const id = ev.target?.dataset?.ack;
      if (id) this.ack(id);
    });
    this.render();
  }

  _save() {
    const own = this.items.filter((a) => !a.server).slice(0, KEEP);
    try { localStorage.setItem(STORE_KEY, JSON.stringify(own)); } catch { /* this page only */ }
  }

  /** The server's alarms again: now (no `rev`), or when `rev`, a frame's alarms_rev, is one not
   * fetched yet. One request at a time; the list is drawn again only when it changed. */
  async refreshServer(rev) {
    if (rev !== undefined && (rev === this.serverRev || rev === this.fetchingRev)) return;
    if (this.serverFetching) { this.serverAgain = true; this.againRev = rev; return; }
    this.fetchingRev = rev;
    this.serverFetching = true;
    try {
      const list = await request("GET", "/api/alarms", { timeoutMs: 4000 });
      if (Array.isArray(list)) {
        if (rev !== undefined) this.serverRev = rev;
        const text = JSON.stringify(list);
        if (text !== this.serverText) {
          this.serverText = text;
          const own = this.items.filter((a) => !a.server);
          const server = list.map(fromServer);
          this.items = [...server, ...own].sort((p, q) => q.time - p.time).slice(0, KEEP);
          this.onServer(server);
          this.render();
          this.onChange();
        }
      }
    } catch { /* the console is not answering: the alarms shown stay until it does */ }
    this.fetchingRev = undefined;
    this.serverFetching = false;
    if (this.serverAgain) {
      this.serverAgain = false;
      const again = this.againRev;
      this.againRev = undefined;
      await this.refreshServer(again);
    }
  }

  async _ackServer(ids) {
    let error = null;
    for (const id of ids) {
      try {
        await request("POST", `/api/alarms/${encodeURIComponent(id)}/ack`, { auth: true });
      } catch (exc) {
        error = exc;
        if (exc instanceof ApiError && exc.status === 401) this.onAuthError(exc);
      }
    }
    $("alarm-msg").textContent = error ? `Not acknowledged: ${error.message}` : "";
    await this.refreshServer();
  }

  /**
   * Raise an alarm (latched). fields: {kind, key, cause, values, next, t, raw, time}.
   * An alarm whose key is that of one still active (its condition present) is not raised twice.
   */
  raise(fields) {
    const existing = fields.key ? this.items.find((a) => a.key === fields.key && a.active) : null;
    if (existing) return existing;
    const alarm = {
      id: `a${Date.now().toString(36)}${(++this.seq).toString(36)}`, seq: this.seq,
      kind: fields.kind, key: fields.key ?? null, time: fields.time ?? Date.now() / 1000,
      raisedAt: Date.now(), t: Number.isFinite(fields.t) ? fields.t : null, cause: fields.cause,
      values: fields.values ?? "", next: fields.next ?? "", raw: fields.raw ?? null,
      active: true, acked: false, ackedAt: null,
    };
    this.items.unshift(alarm);
    this.items.length = Math.min(this.items.length, KEEP);
    this._save();
    this.render();
    this.onChange();
    return alarm;
  }

  /** The condition behind alarms of this kind went away (they stay until acknowledged). */
  clear(kind, values) {
    let changed = false;
    for (const a of this.items) {
      if (a.kind === kind && a.active) {
        a.active = false;
        if (values) a.values = `${a.values}; ${values}`;
        changed = true;
      }
    }
    if (changed) { this._save(); this.render(); this.onChange(); }
  }

  /** The condition went away and needs no acknowledgement (a HALT confirmed after all). */
  resolve(kind, note) {
    let changed = false;
    for (const a of this.items) {
      if (a.kind === kind && !a.acked) {
        a.active = false;
        a.acked = true;
        a.ackedAt = Date.now() / 1000;
        a.values = `${a.values}; ${note}`;
        changed = true;
      }
    }
    if (changed) { this._save(); this.render(); this.onChange(); }
  }

  ack(id) {
    const a = this.items.find((x) => x.id === id);
    if (!a || a.acked) return;
    if (a.server) { this._ackServer([id]); return; }
    a.acked = true;
    a.ackedAt = Date.now() / 1000;
    this._save();
    this.render();
    this.onChange();
  }

  ackAll() {
    const server = this.items.filter((a) => a.server && !a.acked).map((a) => a.id);
    if (server.length) this._ackServer(server);
    for (const a of this.items) if (!a.acked && !a.server) { a.acked = true; a.ackedAt = Date.now() / 1000; }
    this._save();
    this.render();
    this.onChange();
  }

  /** Unacknowledged alarms, most severe then newest first. */
  unacked() {
    const now = Date.now() / 1000;
    return this.items.filter((a) => !a.acked && !(a.shelvedUntil && a.shelvedUntil > now))
      .sort((p, q) => (SEVERITY[q.kind] ?? 1) - (SEVERITY[p.kind] ?? 1) || q.raisedAt - p.raisedAt);
  }

  top() { return this.unacked()[0] ?? null; }

  /** The unacknowledged alarm of a kind (the newest), or null. */
  open(kind) { return this.items.find((a) => a.kind === kind && !a.acked) ?? null; }

  /** The alarm in one line: time, t, cause, values and the next step (the list's tooltip). */
  static line(a) {
    const t = a.t != null ? ` · t = ${fmtNum(a.t, 2)} s` : "";
    return `${fmtClock(a.time)}${t} · ${a.cause}${a.values ? ` (${a.values})` : ""}. Next: ${a.next}`;
  }

  /** The alarm bar's shorter line: time, t, cause and the next step (the values are in the list). */
  static barLine(a) {
    const t = a.t != null ? ` · t = ${fmtNum(a.t, 2)} s` : "";
    const times = a.count > 1 ? ` (${a.count} times)` : "";
    return `${fmtClock(a.time)}${t} · ${a.cause}${times}. Next: ${a.next}`;
  }

  render() {
    const bar = $("alarm-bar");
    const unacked = this.unacked();
    const top = unacked[0];
    bar.dataset.level = top ? (top.kind === "halt_unconfirmed" ? "critical" : "alarm") : "none";
    bar.dataset.kind = top ? top.kind : "";
    $("alarm-bar-text").textContent = top ? Alarms.barLine(top) : "No active alarm.";
    $("alarm-bar-text").title = top ? Alarms.line(top) : "";
    $("alarm-bar-ack").hidden = !top;
    $("alarm-bar-ack").dataset.alarm = top ? top.id : "";
    $("alarm-bar-count").textContent = unacked.length > 1 ? `${unacked.length - 1} more unacknowledged` : "";

    const rows = this.items.map((a) => el("tr", {
      "data-alarm": a.id, "data-kind": a.kind, "data-acked": String(a.acked), "data-time": String(a.time),
      class: a.acked ? "acked" : "unacked" },
    el("td", { class: "left", text: fmtDateTime(a.time) }),
    el("td", { text: a.t != null ? fmtNum(a.t, 2) : "—" }),
    el("td", { class: "left cause", text: a.cause }),
    el("td", { class: "left", text: a.values || "—" }),
    el("td", { class: "left", text: a.next || "—" }),
    el("td", { class: "left" }, a.acked
      ? `acknowledged ${fmtClock(a.ackedAt)}${a.ackedBy ? ` by ${a.ackedBy}` : ""}${a.active ? " (still present)" : ""}`
      : a.shelvedUntil && a.shelvedUntil > Date.now() / 1000
        ? el("span", {}, `shelved until ${fmtClock(a.shelvedUntil)} `, el("button", { "data-ack": a.id, class: "small-btn", text: "Acknowledge" }))
        : el("button", { "data-ack": a.id, class: "small-btn", text: "Acknowledge" }))));
    $("alarm-list").querySelector("tbody").replaceChildren(...rows);
  }

  /** The console's journal, newest first; a 404 (no journal on this server) is said plainly. */
  async refreshJournal() {
    const note = $("journal-note");
    try {
      const res = await request("GET", `/api/events?limit=${JOURNAL_LIMIT}`, { timeoutMs: 4000 });
      this.journal = Array.isArray(res) ? res : Array.isArray(res?.events) ? res.events : [];
      this.journalAvailable = true;
      note.textContent = this.journal.length ? "" : "The journal is empty.";
    } catch (exc) {
      if (exc.status === 404) {
        this.journalAvailable = false;
        note.textContent = "This console has no event journal (GET /api/events answered 404): "
          + "the list above holds only the alarms this browser saw.";
      } else {
        note.textContent = `Journal unavailable: ${exc.message}`;
      }
      return;
    }
    const rows = this.journal.map((e) => el("tr", { "data-event": String(e.id ?? ""), "data-kind": String(e.kind ?? "") },
      el("td", { class: "left", text: fmtDateTime(e.time) }),
      el("td", { class: `left kind-${e.kind}`, text: String(e.kind ?? "") }),
      el("td", { class: "left", text: String(e.source ?? "") }),
      el("td", { class: "left", text: String(e.message ?? "") })));
    $("journal").querySelector("tbody").replaceChildren(...rows);
  }

  /** The journal's time of the newest halt/fault whose message is `reason`, or null. */
  journalTime(reason) {
    const e = this.journal.find((x) => (x.kind === "halt" || x.kind === "fault") && x.message && reason && x.message.includes(reason));
    return typeof e?.time === "number" ? e.time : null;
  }
}

/** Age text for a value last updated at `at` (ms, Date.now()). */
export function ageText(at) {
  return at ? `${fmtAge((Date.now() - at) / 1000)} old` : "never received";
}
