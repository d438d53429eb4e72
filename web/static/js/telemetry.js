// Live telemetry: the WS /ws/telemetry frames of API.md, kept in a rolling buffer for the charts.

/** Columns kept per frame; each is a plain array aligned with `x` (receive time, s since epoch). */
export function seriesNames() {
  const names = [];
  for (const key of ["xi", "r", "err", "k", "f", "u"]) {
    for (let i = 1; i <= 6; i++) names.push(`${key}${i}`);
  }
  for (const key of ["x", "y", "z", "alpha", "beta", "gamma"]) names.push(`pe_${key}`);
  names.push("cond", "cond_halt", "warn", "period_ms", "jitter_ms_p99");
  return names;
}

const POSE_KEYS = ["x", "y", "z", "alpha", "beta", "gamma"];
const DRIVEN_STATES = new Set(["homing", "running"]);

function num(v) {
  return typeof v === "number" && Number.isFinite(v) ? v : null;
}

export class RollingBuffer {
  /** windowS: seconds kept (s). */
  constructor(windowS) {
    this.windowS = windowS;
    this.x = [];
    this.cols = {};
    for (const name of seriesNames()) this.cols[name] = [];
    this.version = 0;
  }

  /** tRecv: receive time, s since the epoch; condHalt: the halt threshold in force (the frame has none). */
  push(tRecv, frame, condHalt) {
    const c = this.cols;
    // A reference exists only while the platform is driven; outside homing and running the
    // frame's r is a placeholder, and so would be the tracking errors.
    const driven = DRIVEN_STATES.has(frame.state);
    this.x.push(tRecv);
    for (let i = 0; i < 6; i++) {
      const xi = num(frame.xi?.[i]);
      const r = driven ? num(frame.r?.[i]) : null;
      c[`xi${i + 1}`].push(xi);
      c[`r${i + 1}`].push(r);
      c[`err${i + 1}`].push(xi != null && r != null ? r - xi : null);
      c[`k${i + 1}`].push(num(frame.k?.[i]));
      c[`f${i + 1}`].push(num(frame.f?.[i]));
      c[`u${i + 1}`].push(num(frame.u?.[i]));
    }
    for (const key of POSE_KEYS) {
      const cmd = driven ? num(frame.pose_cmd?.[key]) : null;
      const est = num(frame.pose?.[key]);
      c[`pe_${key}`].push(cmd != null && est != null ? cmd - est : null);
    }
    const cond = num(frame.cond);
    c.cond.push(cond);
    c.cond_halt.push(num(condHalt));
    c.warn.push(Array.isArray(frame.warnings) && frame.warnings.length ? cond : null);
    c.period_ms.push(num(frame.loop?.period_ms));
    c.jitter_ms_p99.push(num(frame.loop?.jitter_ms_p99));
    this.version++;
    this._trim(tRecv);
  }

  _trim(now) {
    const cutoff = now - this.windowS;
    let n = 0;
    while (n < this.x.length && this.x[n] < cutoff) n++;
    // Trim in chunks: one splice per ~64 frames instead of a shift per frame.
    if (n >= 64 || (n > 0 && this.x.length > 4096)) {
      this.x.splice(0, n);
      for (const name in this.cols) this.cols[name].splice(0, n);
    }
  }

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
      this.onFrame(frame, Date.now() / 1000);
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
