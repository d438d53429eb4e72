// Shared formatting and DOM helpers: every number, time and age on the page is written here,
// so "—" for missing data, the units and the decimals are the same everywhere.

export const MISSING = "—";

/** v with `digits` decimals, or "—" when v is not a finite number. */
export function fmtNum(v, digits) {
  if (typeof v !== "number" || !Number.isFinite(v)) return MISSING;
  const s = v.toFixed(digits);
  return /^-0(\.0*)?$/.test(s) ? s.slice(1) : s;   // no "-0.00"
}

/** v with its unit ("12.50 cm"), or "—". */
export function fmtUnit(v, digits, unit) {
  const s = fmtNum(v, digits);
  return s === MISSING || !unit ? s : `${s} ${unit}`;
}

/** A number or null: finite numbers only. */
export function num(v) {
  return typeof v === "number" && Number.isFinite(v) ? v : null;
}

/** A length or ratio that may be tiny (the ideal plant's computed-force spread is ~6e-5 cm). */
export function fmtSmall(v) {
  if (typeof v !== "number" || !Number.isFinite(v)) return MISSING;
  return v !== 0 && Math.abs(v) < 0.001 ? v.toExponential(1) : v.toFixed(4);
}

/** A number in its shortest honest form (a threshold 1000, a gain 1.8). */
export function fmtPlain(v) {
  return typeof v === "number" && Number.isFinite(v) ? String(+v.toPrecision(6)) : MISSING;
}

const pad = (n) => String(n).padStart(2, "0");

/** A time given as s since the Unix epoch (or an ISO string), as local date and time. */
export function fmtDateTime(t) {
  if (t == null) return MISSING;
  const d = typeof t === "number" ? new Date(t * 1000) : new Date(t);
  if (Number.isNaN(d.getTime())) return String(t);
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ${pad(d.getHours())}:${pad(d.getMinutes())}:${pad(d.getSeconds())}`;
}

/** Local wall-clock time hh:mm:ss of t (s since the epoch). */
export function fmtClock(t) {
  if (typeof t !== "number" || !Number.isFinite(t)) return MISSING;
  const d = new Date(t * 1000);
  return `${pad(d.getHours())}:${pad(d.getMinutes())}:${pad(d.getSeconds())}`;
}

/** An age in s as operators read it: "0.4 s", "12 s", "3 min 5 s". */
export function fmtAge(s) {
  if (typeof s !== "number" || !Number.isFinite(s)) return MISSING;
  if (s < 10) return `${Math.max(0, s).toFixed(1)} s`;
  if (s < 120) return `${Math.round(s)} s`;
  const m = Math.floor(s / 60);
  return `${m} min ${Math.round(s - 60 * m)} s`;
}

/** A duration left ("11 s left"), rounded up so that 0.2 s left reads "1 s left". */
export function fmtLeft(s) {
  if (typeof s !== "number" || !Number.isFinite(s)) return "";
  return `${Math.max(0, Math.ceil(s - 1e-6))} s left`;
}

/** A percentage with one decimal. */
export function fmtPct(v) {
  const s = fmtNum(v, 1);
  return s === MISSING ? s : `${s} %`;
}

/** A DOM element: el("td", {class: "x", text: "…", title: "…"}, ...children). */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v == null) continue;
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else node.setAttribute(k, v);
  }
  for (const c of children) if (c != null) node.append(c);
  return node;
}

export const $ = (id) => document.getElementById(id);

/** Set an element's text only when it changed: no style or layout work for a repeated value. */
export function setText(node, text) {
  const n = typeof node === "string" ? $(node) : node;
  if (n && n.textContent !== text) n.textContent = text;
}

/** Set a data attribute only when it changed. */
export function setData(node, key, value) {
  const n = typeof node === "string" ? $(node) : node;
  if (n && n.dataset[key] !== value) n.dataset[key] = value;
}

/** A status message in one of the page's message lines. */
export function showMsg(id, text, ok) {
  const node = $(id);
  if (!node) return;
  node.textContent = text;
  node.className = `msg ${ok ? "ok" : "bad"}`;
}
