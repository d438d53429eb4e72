// The workspace map panel: GET /api/workspace/map drawn as a heat map on a canvas (cond(D) on a
// log scale against the halt threshold, or the smallest load margin), unreachable poses grey,
// the loaded trajectory's path overlaid and the live pose as a marker.
//
// Kept light: the grid is painted once per fetch into an offscreen canvas (one pixel per grid
// pose, scaled up), the axes and the path once per fetch or resize into a second one; a frame
// of the marker copies that and draws one circle, at most at the chart rate, only while the
// panel is on screen and the pose has moved.

import { request } from "./api.js";
import { $, fmtNum, fmtPlain, setText } from "./format.js";
import { app } from "./session.js";
import { POSE_KEYS, POSE_UNITS as UNITS, poseLabel } from "./vocabulary.js";

const RESOLUTION = 60;          // values per axis
const HELD_TOL = { cm: 0.5, deg: 0.5 };   // the pose is off the map's plane beyond this
const REFETCH_MIN_MS = 1500;    // at most one map per this while the pose leaves its plane
const PAD = { left: 58, right: 64, top: 8, bottom: 40 };   // CSS px around the grid
const UNREACHABLE = [200, 203, 208];
const SINGULAR = [20, 20, 24];
const FONT = "14px system-ui, sans-serif";

/** A colour from green (good) through amber to red (at the limit), s in [0, 1]. */
function ramp(s) {
  const c = Math.max(0, Math.min(1, s));
  const stops = [[46, 125, 50], [224, 160, 0], [179, 38, 30]];
  const k = c < 0.5 ? 0 : 1;
  const f = c < 0.5 ? c / 0.5 : (c - 0.5) / 0.5;
  return stops[k].map((a, j) => Math.round(a + (stops[k + 1][j] - a) * f));
}

/** How each layer turns a grid value into a colour, and its colour bar's labels. */
const LAYERS = {
  cond: {
    words: "cond(D), log scale from the map's lowest to the halt threshold; past it dark red, singular black",
    grid: (m) => m.cond,
    colour: (v, m) => {
      if (v == null) return SINGULAR;
      if (v > m.cond_halt) return [110, 14, 10];
      return ramp(Math.log(Math.max(v, m.condLow) / m.condLow) / Math.log(m.cond_halt / m.condLow));
    },
    ticks: (m) => [[0, fmtPlain(Math.round(m.condLow))], [0.5, fmtPlain(Math.round(Math.sqrt(m.condLow * m.cond_halt)))],
      [1, fmtPlain(m.cond_halt)]],
  },
  margin: {
    words: "smallest load margin, kgf; red at 0 (a cylinder out of force)",
    grid: (m) => m.margin_min_kgf,
    colour: (v, m) => (v == null ? SINGULAR : v <= 0 ? [110, 14, 10] : ramp(1 - v / m.marginTop)),
    ticks: (m) => [[0, fmtNum(m.marginTop, 0)], [0.5, fmtNum(m.marginTop / 2, 0)], [1, "0"]],
  },
};

/** Nice tick values over [lo, hi]: about `n` of them at 1, 2 or 5 × 10^k. */
function ticks(lo, hi, n = 5) {
  const raw = (hi - lo) / n;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((k) => k * mag).find((s) => s >= raw) ?? raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) out.push(+v.toFixed(6));
  return out;
}

export class WorkspaceMapView {
  constructor(canvas) {
    this.canvas = canvas;
    this.map = null;
    this.grid = document.createElement("canvas");    // one pixel per grid pose
    this.base = document.createElement("canvas");    // grid, axes, path and colour bar at canvas size
    this.path = null;                                // [[a, b] …] of the loaded trajectory, axis units
    this.pathFor = null;                             // the trajectory id the path is of
    this.pathDoc = null;                             // {id, samples} of the last trajectory read
    this.checkSeen = null;                           // the report the map was fetched for
    this.marker = null;                              // {a, b, px, py, inside} of the last drawn pose
    this.lastPoseKey = "";
    this.fetching = false;
    this.again = false;                              // a fetch asked for while one was in flight
    this.lastFetch = -Infinity;
    this.fetches = 0;
    this.markerDraws = 0;
    this.visible = false;
    this.error = null;
    new IntersectionObserver((entries) => {
      this.visible = entries.some((e) => e.isIntersecting);
      if (this.visible) this.lastPoseKey = "";       // draw the marker again once shown
    }).observe(canvas);
    new ResizeObserver(() => this._layout()).observe(canvas);
    canvas.addEventListener("mousemove", (ev) => this._hover(ev));
    canvas.addEventListener("mouseleave", () => setText($("ws-hover"), ""));
    $("ws-plane").addEventListener("change", () => this.fetch());
    $("ws-layer").addEventListener("change", () => this._paint());
    $("ws-refresh").addEventListener("click", () => this.fetch());
    document.addEventListener("payload:changed", () => this.fetch());
  }

  get plane() { return $("ws-plane").value; }
  get layer() { return LAYERS[$("ws-layer").value] ?? LAYERS.cond; }

  /** GET the map of the chosen plane through the current pose, with the payload in force. */
  async fetch() {
    if (this.fetching) { this.again = true; return; }
    this.fetching = true;
    this.lastFetch = performance.now();
    const plane = this.plane;
    try {
      const m = await request("GET", `/api/workspace/map?plane=${encodeURIComponent(plane)}&resolution=${RESOLUTION}`,
        { timeoutMs: 15000 });
      if (plane !== this.plane) return;
      // The colour scales: cond(D) from the map's lowest (below the halt threshold) to the
      // threshold, the margin from 0 to the map's largest.
      const conds = m.cond.flat().filter((v) => v != null && v >= 1);
      m.condLow = Math.min(m.cond_halt / 10, Math.max(1, conds.length ? Math.min(...conds) : 1));
      m.marginTop = Math.max(1, ...m.margin_min_kgf.flat().filter((v) => v != null && v > 0));
      this.map = m;
      this.fetches++;
      this.error = null;
      this.pathFor = null;             // the path again, in this plane's axes
      this.marker = null;              // the last marker was in the previous map's axes
      this.lastPoseKey = "";
      this._paint();
    } catch (exc) {
      this.error = exc.message;
      setText($("ws-msg"), `Workspace map unavailable: ${exc.message}`);
    } finally {
      this.fetching = false;
      if (this.again) { this.again = false; this.fetch(); }
    }
  }

  /** Called at the chart rate: the path when the trajectory changed, a new map when the pose
   *  left the map's plane or the report was checked again (the payload may have changed), and
   *  the marker when the pose moved. */
  tick() {
    if (!this.map) {
      if (!this.fetching && performance.now() - this.lastFetch > 5000) this.fetch();
      return;
    }
    const tr = app.trajectory;
    if (tr?.check !== this.checkSeen) {
      this.checkSeen = tr?.check;
      if (this.fetches > 0 && tr?.check) { this.fetch(); return; }
    }
    if ((tr?.id ?? null) !== this.pathFor) this._loadPath(tr);
    const pose = app.lastFrame?.pose;
    if (!pose || !this.visible) return;
    if (this._offPlane(pose) && !this.fetching && performance.now() - this.lastFetch >= REFETCH_MIN_MS) {
      this.fetch();
    }
    const [ka, kb] = this.map.axes.map((a) => a.name);
    const key = `${fmtNum(pose[ka], 2)},${fmtNum(pose[kb], 2)}`;
    if (key === this.lastPoseKey) return;
    this.lastPoseKey = key;
    this._drawMarker(pose[ka], pose[kb]);
  }

  /** What the page shows, for the tests. */
  info() {
    const m = this.map;
    return {
      fetches: this.fetches, markerDraws: this.markerDraws, plane: m?.plane ?? null, resolution: m?.resolution ?? null,
      at: m?.at ?? null, marker: this.marker ? { ...this.marker } : null, pathPoints: this.path?.length ?? 0,
      error: this.error,
    };
  }

  /** The CSS pixel of the pose (a, b) on the canvas, in the axes' units (for the tests), or null. */
  pixelOf(a, b) {
    if (!this.map) return null;
    const dpr = devicePixelRatio || 1;
    const [px, py, inside] = this._toPx(a, b);
    return { px: px / dpr, py: py / dpr, inside };
  }

  _offPlane(pose) {
    const m = this.map;
    const free = new Set(m.axes.map((a) => a.name));
    return POSE_KEYS.some((k) => !free.has(k) && Number.isFinite(pose[k])
      && Math.abs(pose[k] - m.at[k]) > HELD_TOL[UNITS[k]]);
  }

  /** The loaded trajectory's path in this map's two axes (its document read once per trajectory). */
  async _loadPath(tr) {
    this.pathFor = tr?.id ?? null;
    this.path = null;
    if (!tr?.id) { this._drawBase(); return; }
    if (this.pathDoc?.id !== tr.id) {
      try {
        const rec = await request("GET", `/api/trajectories/${encodeURIComponent(tr.id)}`, { timeoutMs: 10000 });
        this.pathDoc = { id: tr.id, samples: Array.isArray(rec?.document?.samples) ? rec.document.samples : [] };
      } catch { this.pathDoc = null; }
    }
    if (this.pathFor !== tr.id || !this.map || this.pathDoc?.id !== tr.id) return;
    const [ka, kb] = this.map.axes.map((a) => a.name);
    this.path = this.pathDoc.samples.filter((s) => Number.isFinite(s[ka]) && Number.isFinite(s[kb])).map((s) => [s[ka], s[kb]]);
    this._drawBase();
  }

  _layout() {
    const dpr = devicePixelRatio || 1;
    const w = Math.max(200, Math.floor(this.canvas.clientWidth));
    const h = Math.max(160, Math.floor(this.canvas.clientHeight));
    if (this.canvas.width === w * dpr && this.canvas.height === h * dpr) return;
    this.canvas.width = this.base.width = w * dpr;
    this.canvas.height = this.base.height = h * dpr;
    this._drawBase();
  }

  /** The grid into its offscreen canvas, one pixel per pose, row 0 (the second axis' lowest) at the bottom. */
  _paint() {
    const m = this.map;
    if (!m) return;
    const n = m.resolution;
    const layer = this.layer;
    const values = layer.grid(m);
    this.grid.width = this.grid.height = n;
    const ctx = this.grid.getContext("2d");
    const img = ctx.createImageData(n, n);
    for (let j = 0; j < n; j++) {
      for (let i = 0; i < n; i++) {
        const c = m.reachable[j][i] ? layer.colour(values[j][i], m) : UNREACHABLE;
        const o = 4 * ((n - 1 - j) * n + i);
        img.data[o] = c[0]; img.data[o + 1] = c[1]; img.data[o + 2] = c[2]; img.data[o + 3] = 255;
      }
    }
    ctx.putImageData(img, 0, 0);
    const held = POSE_KEYS.filter((k) => !m.axes.some((a) => a.name === k))
      .map((k) => `${poseLabel(k)} = ${fmtNum(m.at[k], 2)} ${UNITS[k]}`).join(", ");
    setText($("ws-legend"), `${layer.words}; grey: out of stroke. Through ${held}, payload ${fmtNum(m.payload_kgf, 1)} kgf; `
      + `${n} × ${n} poses in ${fmtNum(m.elapsed_ms, 0)} ms.`);
    setText($("ws-msg"), "");
    this._drawBase();
  }

  /** Plot area in canvas pixels. */
  _area() {
    const dpr = devicePixelRatio || 1;
    return { x: PAD.left * dpr, y: PAD.top * dpr, w: this.base.width - (PAD.left + PAD.right) * dpr,
      h: this.base.height - (PAD.top + PAD.bottom) * dpr, dpr };
  }

  _toPx(a, b) {
    const r = this._area();
    const [ax, bx] = this.map.axes.map((x) => x.values);
    const fa = (a - ax[0]) / (ax[ax.length - 1] - ax[0]);
    const fb = (b - bx[0]) / (bx[bx.length - 1] - bx[0]);
    return [r.x + fa * r.w, r.y + (1 - fb) * r.h, fa >= 0 && fa <= 1 && fb >= 0 && fb <= 1];
  }

  /** Grid, axes with their units, the colour bar and the trajectory's path, at canvas size. */
  _drawBase() {
    const ctx = this.base.getContext("2d");
    ctx.clearRect(0, 0, this.base.width, this.base.height);
    const m = this.map;
    if (!m || this.base.width === 0) { this._blit(); return; }
    const r = this._area();
    const { dpr } = r;
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(this.grid, r.x, r.y, r.w, r.h);
    ctx.strokeStyle = "#5b6270";
    ctx.lineWidth = dpr;
    ctx.strokeRect(r.x, r.y, r.w, r.h);
    ctx.fillStyle = "#1d2330";
    ctx.font = FONT.replace("14px", `${14 * dpr}px`);
    const [A, B] = m.axes;
    const lo = (ax) => ax.values[0];
    const hi = (ax) => ax.values[ax.values.length - 1];
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (const v of ticks(lo(A), hi(A))) ctx.fillText(String(v), this._toPx(v, lo(B))[0], r.y + r.h + 3 * dpr);
    ctx.fillText(`${poseLabel(A.name)} (${A.unit})`, r.x + r.w / 2, r.y + r.h + 20 * dpr);
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (const v of ticks(lo(B), hi(B))) ctx.fillText(String(v), r.x - 4 * dpr, this._toPx(lo(A), v)[1]);
    ctx.save();
    ctx.translate(12 * dpr, r.y + r.h / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.fillText(`${poseLabel(B.name)} (${B.unit})`, 0, 0);
    ctx.restore();
    this._drawColourBar(ctx, r);
    if (this.path && this.path.length > 1) {
      ctx.save();
      ctx.beginPath();
      ctx.rect(r.x, r.y, r.w, r.h);
      ctx.clip();
      ctx.strokeStyle = "#ffffff";
      ctx.lineWidth = 4 * dpr;
      const line = () => {
        ctx.beginPath();
        this.path.forEach(([a, b], k) => { const [px, py] = this._toPx(a, b); if (k) ctx.lineTo(px, py); else ctx.moveTo(px, py); });
        ctx.stroke();
      };
      line();
      ctx.strokeStyle = "#1f5fa8";
      ctx.lineWidth = 2 * dpr;
      line();
      ctx.restore();
    }
    this.lastPoseKey = "";
    this._blit();
  }

  _drawColourBar(ctx, r) {
    const { dpr } = r;
    const x = r.x + r.w + 8 * dpr;
    const w = 12 * dpr;
    for (let k = 0; k < r.h; k += dpr) {
      const c = ramp(1 - k / r.h);
      ctx.fillStyle = `rgb(${c.join(",")})`;
      ctx.fillRect(x, r.y + k, w, dpr + 0.5);
    }
    ctx.fillStyle = "#1d2330";
    ctx.textAlign = "left";
    ctx.textBaseline = "middle";
    ctx.font = `${12 * dpr}px system-ui, sans-serif`;
    for (const [f, label] of this.layer.ticks(this.map)) {
      const y = r.y + (1 - f) * r.h;
      ctx.fillText(label, x + w + 3 * dpr, Math.min(Math.max(y, r.y + 6 * dpr), r.y + r.h - 6 * dpr));
    }
  }

  _blit() {
    const ctx = this.canvas.getContext("2d");
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    if (this.base.width) ctx.drawImage(this.base, 0, 0);
  }

  /** The base and one marker at the pose (a, b) in the axes' units (clamped to the edge, hollow, when outside). */
  _drawMarker(a, b) {
    if (!this.map || !Number.isFinite(a) || !Number.isFinite(b)) return;
    this._blit();
    const r = this._area();
    let [px, py, inside] = this._toPx(a, b);
    px = Math.min(Math.max(px, r.x), r.x + r.w);
    py = Math.min(Math.max(py, r.y), r.y + r.h);
    const ctx = this.canvas.getContext("2d");
    ctx.beginPath();
    ctx.arc(px, py, 6 * r.dpr, 0, 2 * Math.PI);
    ctx.lineWidth = 3 * r.dpr;
    ctx.strokeStyle = "#ffffff";
    ctx.stroke();
    ctx.lineWidth = 2 * r.dpr;
    ctx.strokeStyle = "#000000";
    ctx.stroke();
    if (inside) { ctx.fillStyle = "#000000"; ctx.beginPath(); ctx.arc(px, py, 2.5 * r.dpr, 0, 2 * Math.PI); ctx.fill(); }
    this.marker = { a, b, px: px / r.dpr, py: py / r.dpr, inside };
    this.markerDraws++;
    const [A, B] = this.map.axes;
    setText($("ws-pose"), `Live pose: ${poseLabel(A.name)} ${fmtNum(a, 2)} ${A.unit}, ${poseLabel(B.name)} ${fmtNum(b, 2)} ${B.unit}`
      + (inside ? "" : " (off the map)"));
  }

  /** The value under the pointer. */
  _hover(ev) {
    const m = this.map;
    if (!m) return;
    const r = this._area();
    const rect = this.canvas.getBoundingClientRect();
    const fa = ((ev.clientX - rect.left) * r.dpr - r.x) / r.w;
    const fb = 1 - ((ev.clientY - rect.top) * r.dpr - r.y) / r.h;
    if (fa < 0 || fa > 1 || fb < 0 || fb > 1) { setText($("ws-hover"), ""); return; }
    const n = m.resolution;
    const i = Math.min(n - 1, Math.round(fa * (n - 1)));
    const j = Math.min(n - 1, Math.round(fb * (n - 1)));
    const [A, B] = m.axes;
    const where = `${poseLabel(A.name)} ${fmtNum(A.values[i], 1)} ${A.unit}, ${poseLabel(B.name)} ${fmtNum(B.values[j], 1)} ${B.unit}`;
    const what = m.reachable[j][i]
      ? `cond(D) ${m.cond[j][i] == null ? "singular" : fmtNum(m.cond[j][i], 1)}, margin ${fmtNum(m.margin_min_kgf[j][i], 1)} kgf`
      : "out of stroke";
    setText($("ws-hover"), `${where}: ${what}`);
  }
}
