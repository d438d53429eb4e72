// Live telemetry: the WS /ws/telemetry frames of docs/API.md, kept in a rolling buffer for the charts.
// The x axis is trajectory time: during a run the frame's t (negative in initial test and
// homing, 0 when the running phase starts); outside a run it keeps counting seconds from the
// last value, so the axis never jumps back while nothing runs. A new run starts a new buffer.

import { num } from "./format.js";
import { RUN_STATES, TRACKING_STATES } from "./states.js";
import { POSE_KEYS } from "./vocabulary.js";

/** Columns kept per frame; each is a plain array aligned with `x` (s). */
export function seriesNames() {
  const names = [];
  for (const key of ["xi", "r", "err", "k", "f", "u"]) {
    for (let i = 1; i <= 6; i++) names.push(`${key}${i}`);
  }
  for (const key of POSE_KEYS) names.push(`pe_${key}`);
  names.push("cond", "cond_halt", "warn_cond", "warn_sat", "period_ms", "jitter_ms_p99");
  return names;
}

/** Warnings by the chart they concern: valve saturation (u chart), cond(D) (cond chart), others. */
export function classifyWarnings(warnings) {
  const out = { sat: [], cond: [], other: [] };
  for (const w of Array.isArray(warnings) ? warnings : []) {
    const text = String(w);
    const sat = text.match(/valve saturated on link\(s\)\s*([\d,\s]+)/);
    if (sat) out.sat.push(...sat[1].split(",").map((s) => Number(s.trim())).filter((n) => n >= 1 && n <= 6));
    else if (/cond\(D\)/.test(text)) out.cond.push(text);
    else out.other.push(text);
  }
  return out;
}

export class RollingBuffer {
  /** windowS: seconds of x kept (s). */
  constructor(windowS) {
    this.windowS = windowS;
    this.version = 0;
    this.clear();
  }

  clear() {
    this.x = [];
    this.states = [];
    this.cols = {};
    for (const name of seriesNames()) this.cols[name] = [];
    this.lastRecv = null;
    this.runId = undefined;
    this.version++;
  }

  /** tRecv: receive time, s since the epoch; condHalt: the halt threshold in force. */
  push(tRecv, frame, condHalt) {
    const state = String(frame.state ?? "unknown");
    const inRun = RUN_STATES.has(state);
    const runId = frame.run_id ?? null;
    const frameT = num(frame.t);
    if (inRun && runId !== this.runId && this.runId !== undefined) this.clear();   // a new run: a new axis
    if (inRun) this.runId = runId;
    else if (this.runId === undefined) this.runId = null;
    const lastX = this.x.length ? this.x[this.x.length - 1] : null;
    let x;
    if (inRun && frameT != null) x = frameT;
    else if (lastX != null && this.lastRecv != null) x = lastX + Math.max(0, tRecv - this.lastRecv);
    else x = 0;
    if (lastX != null && x < lastX - 0.5) { this.clear(); this.runId = inRun ? runId : null; }
    else if (lastX != null && x <= lastX) x = lastX + 1e-6;
    this.lastRecv = tRecv;

    const c = this.cols;
    // A reference exists only while the platform is driven to one; elsewhere r is a placeholder.
    const tracking = TRACKING_STATES.has(state);
    this.x.push(x);
    this.states.push(state);
    for (let i = 0; i < 6; i++) {
      const xi = num(frame.xi?.[i]);
      const r = tracking ? num(frame.r?.[i]) : null;
      c[`xi${i + 1}`].push(xi);
      c[`r${i + 1}`].push(r);
      c[`err${i + 1}`].push(xi != null && r != null ? r - xi : null);
      c[`k${i + 1}`].push(num(frame.k?.[i]));
      c[`f${i + 1}`].push(num(frame.f?.[i]));
      c[`u${i + 1}`].push(num(frame.u?.[i]));
    }
    for (const key of POSE_KEYS) {
      const cmd = tracking ? num(frame.pose_cmd?.[key]) : null;
      const est = num(frame.pose?.[key]);
      c[`pe_${key}`].push(cmd != null && est != null ? cmd - est : null);
    }
    const cond = num(frame.cond);
    const warn = classifyWarnings(frame.warnings);
    c.cond.push(state === "halted" && cond === 0 ? null : cond);
    c.cond_halt.push(num(frame.cond_halt) ?? num(condHalt));
    c.warn_cond.push(warn.cond.length ? cond : null);
    c.warn_sat.push(warn.sat.length ? warn.sat : null);
    c.period_ms.push(num(frame.loop?.period_ms));
    c.jitter_ms_p99.push(num(frame.loop?.jitter_ms_p99));
    this.version++;
    this._trim(x);
  }

  _trim(now) {
    const cutoff = now - this.windowS;
    let n = 0;
    while (n < this.x.length && this.x[n] < cutoff) n++;
    // Trim in chunks: one splice per ~64 frames instead of a shift per frame.
    if (n >= 64 || (n > 0 && this.x.length > 4096)) {
      this.x.splice(0, n);
      this.states.splice(0, n);
      for (const name in this.cols) this.cols[name].splice(0, n);
    }
  }

  get latestX() { return this.x.length ? this.x[this.x.length - 1] : 0; }

  get length() { return this.x.length; }
}

/**
 * The websocket, reconnecting every second while closed.
 * onFrame(frame, tRecv): each frame; onStatus(open: bool): connection changes.
 */
export class TelemetrySocket {
  constructor(onFrame, onStatus) {
    this.onFrame = onFrame;
    this.onStatus = onStatus;
    this.ws = null;
    this.open = false;
    this.frames = 0;
    this.lastFrameAt = 0;      // Date.now() of the last frame, ms
    this._stopped = false;
    this._connect();
  }

  _connect() {
    if (this._stopped) return;
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    let ws;
    try {
      ws = new WebSocket(`${proto}//${location.host}/ws/telemetry`);
    } catch {
      setTimeout(() => this._connect(), 1000);
      return;
    }
    this.ws = ws;
    ws.onopen = () => { this.open = true; this.onStatus(true); };
    ws.onmessage = (ev) => {
      let frame;
      try { frame = JSON.parse(ev.data); } catch { return; }
      if (!frame || typeof frame !== "object" || frame.type === "ack" || frame.type === "error") return;
      this.frames++;
      this.lastFrameAt = Date.now();
      this.onFrame(frame, this.lastFrameAt / 1000);
    };
    ws.onclose = () => {
      const wasOpen = this.open;
      this.open = false;
      this.ws = null;
      if (wasOpen) this.onStatus(false);
      setTimeout(() => this._connect(), 1000);
    };
    ws.onerror = () => { /* onclose follows */ };
  }

  /** Send a JSON message if connected; returns true when sent. */
  send(obj) {
    if (this.ws && this.ws.readyState === WebSocket.OPEN) {
      try { this.ws.send(JSON.stringify(obj)); return true; } catch { return false; }
    }
    return false;
  }
}
