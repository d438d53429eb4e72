// Table renderers: the live link table, the pose table, the violations list, the run history.

const el = (tag, attrs = {}, ...children) => {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else node.setAttribute(k, v);
  }
  for (const c of children) node.append(c);
  return node;
};

export function fmtNum(v, digits) {
  return typeof v === "number" && Number.isFinite(v) ? v.toFixed(digits) : "—";
}

/** Class of a value near a limit: "bad" at or past it, "warn" within `near` of it, "" otherwise. */
function nearClass(distance, near) {
  if (!(typeof distance === "number") || !Number.isFinite(distance)) return "";
  if (distance <= 0) return "bad";
  if (distance <= near) return "warn";
  return "";
}

export class LinksTable {
  /** cfg: GET /api/config (links, actuator sections used); may be null until loaded. */
  constructor(tbody) {
    this.tbody = tbody;
    this.cfg = null;
    this.cells = [];
    for (let i = 0; i < 6; i++) {
      const row = el("tr", { "data-link": String(i + 1) }, el("td", { text: String(i + 1) }));
      const cells = {};
      for (const key of ["length", "force", "margin", "gain", "voltage"]) {
        cells[key] = el("td", { "data-col": key, text: "—" });
        row.append(cells[key]);
      }
      this.cells.push(cells);
      tbody.append(row);
    }
  }

  update(frame) {
    const links = this.cfg?.links;
    const act = this.cfg?.actuator;
    const retracted = links?.retracted_length_cm;
    const stroke = links ? links.max_length_cm - links.min_length_cm : null;
    const uMax = act?.u_max_v;
    const pushCap = act ? act.p_s_kgf_cm2 * act.a1_cm2 : null;
    const pullCap = act ? act.p_s_kgf_cm2 * act.a2_cm2 : null;
    for (let i = 0; i < 6; i++) {
      const c = this.cells[i];
      const xi = frame.xi?.[i];
      const length = Number.isFinite(xi) && Number.isFinite(retracted) ? xi + retracted : null;
      c.length.textContent = fmtNum(length, 2);
      c.length.className = "";
      if (length != null && links) {
        const tol = links.length_tolerance_cm ?? 0;
        const outside = length < links.min_length_cm - tol || length > links.max_length_cm + tol;
        const distance = Math.min(length - links.min_length_cm, links.max_length_cm - length);
        c.length.className = outside ? "bad" : distance <= 0.1 * stroke ? "warn" : "";
      }

      const f = frame.f?.[i];
      c.force.textContent = fmtNum(f, 2);

      const m = frame.margins?.[i];
      let push = Array.isArray(m) ? m[0] : null;
      let pull = Array.isArray(m) ? m[1] : null;
      if ((push == null || pull == null) && Number.isFinite(f) && pushCap != null) {
        push = pushCap + f;
        pull = pullCap - f;
      }
      if (Number.isFinite(push) && Number.isFinite(pull)) {
        const pushSide = push / pushCap <= pull / pullCap;
        const margin = pushSide ? push : pull;
        c.margin.replaceChildren(`${fmtNum(margin, 1)} `, el("small", { text: pushSide ? "push" : "pull" }));
        c.margin.title = `push p_s·a1 + f = ${fmtNum(push, 1)} kgf, pull p_s·a2 − f = ${fmtNum(pull, 1)} kgf`;
        c.margin.className = nearClass(margin, 0.1 * (pushSide ? pushCap : pullCap));
      } else {
        c.margin.textContent = "—";
        c.margin.className = "";
      }

      c.gain.textContent = fmtNum(frame.k?.[i], 3);
      const u = frame.u?.[i];
      c.voltage.textContent = fmtNum(u, 3);
      c.voltage.className = Number.isFinite(u) && uMax ? nearClass(uMax - Math.abs(u), 0.1 * uMax) : "";
    }
  }
}

const POSE_KEYS = ["x", "y", "z", "alpha", "beta", "gamma"];

export function updatePoseTable(frame) {
  for (const [rowId, pose] of [["pose-est", frame.pose], ["pose-cmd", frame.pose_cmd]]) {
    const row = document.getElementById(rowId);
    while (row.children.length < 7) row.append(el("td"));
    POSE_KEYS.forEach((k, j) => { row.children[j + 1].textContent = fmtNum(pose?.[k], 3); });
  }
}

/** Every violation of a safety report, one row each (a run of consecutive periods is one entry). */
export function renderViolations(tbody, violations) {
  const frag = document.createDocumentFragment();
  for (const v of Array.isArray(violations) ? violations : []) {
    const span = Number.isFinite(v.t_start) && Number.isFinite(v.t_end)
      ? `${fmtNum(v.t_start, 2)}–${fmtNum(v.t_end, 2)}` : "—";
    frag.append(el("tr", { "data-kind": String(v.kind), title: v.detail ?? "" },
      el("td", { text: fmtNum(v.t, 3) }),
      el("td", { text: span }),
      el("td", { class: "left", text: String(v.kind) }),
      el("td", { text: v.link == null ? "—" : String(v.link) }),
      el("td", { text: fmtNum(v.value, 3) }),
      el("td", { text: fmtNum(v.limit, 3) })));
  }
  tbody.replaceChildren(frag);
}

const num = (v, d) => (typeof v === "number" && Number.isFinite(v) ? v.toFixed(d) : null);

/** The metrics an operator compares between runs, as short labelled items (units in the label). */
function metricItems(m) {
  const items = [];
  const add = (label, value) => { if (value != null) items.push(`${label} ${value}`); };
  add("spread (cm)", num(m.spread_max_cm, 4));
  add("max link error (cm)", num(m.max_link_error_cm, 3));
  const e = m.max_abs_error;
  if (e && typeof e === "object") {
    const pos = ["x", "y", "z"].map((k) => num(e[k], 3)).filter((v) => v != null);
    const ang = ["alpha", "beta", "gamma"].map((k) => num(e[k], 3)).filter((v) => v != null);
    if (pos.length) add("max |e| x,y,z (cm)", pos.join(", "));
    if (ang.length) add("α,β,γ (deg)", ang.join(", "));
  }
  add("cond max", num(m.cond_max, 1));
  if (m.saturated_cycles) add("saturated cycles", String(m.saturated_cycles));
  if (m.warnings) add("warnings", String(m.warnings));
  if (m.frames_lost) add("frames lost", String(m.frames_lost));
  if (m.loop && typeof m.loop === "object") {
    add("jitter p99 (ms)", num(m.loop.jitter_ms_p99, 2));
    add("overruns", m.loop.overruns != null ? String(m.loop.overruns) : null);
  }
  return items;
}

/** Figures of an experiment report, when the server lists them on the run (urls of PNGs). */
function figureUrls(run) {
  const figs = run.figures ?? run.report?.figures;
  if (!Array.isArray(figs)) return [];
  return figs.map((f) => (typeof f === "string" ? f : f?.url)).filter((u) => typeof u === "string");
}

/** A time given as s since the Unix epoch (or an ISO string), as local date and time. */
function fmtTime(t) {
  if (t == null) return "";
  const d = typeof t === "number" ? new Date(t * 1000) : new Date(t);
  if (Number.isNaN(d.getTime())) return String(t);
  const pad = (n) => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ${pad(d.getHours())}:${pad(d.getMinutes())}:${pad(d.getSeconds())}`;
}

export function renderRuns(tbody, runs) {
  tbody.replaceChildren();
  for (const run of runs) {
    const metrics = el("td", { class: "metrics" });
    if (run.metrics && typeof run.metrics === "object") {
      for (const item of metricItems(run.metrics)) metrics.append(el("span", { text: item }));
      metrics.title = JSON.stringify(run.metrics, null, 1);
    } else {
      metrics.textContent = "—";
    }
    const id = encodeURIComponent(run.id);
    const log = el("td", {}, el("a", { href: `/api/runs/${id}/log.csv`, download: `run-${run.id}.csv`, text: "log.csv" }));
    const figs = el("td", { class: "figures" });
    const urls = figureUrls(run);
    if (urls.length) {
      for (const u of urls) figs.append(el("a", { href: u, target: "_blank" }, el("img", { src: u, alt: u.split("/").pop() })));
    } else {
      figs.textContent = "—";
    }
    tbody.append(el("tr", { "data-run": String(run.id) },
      el("td", { class: "left", text: String(run.id) }),
      el("td", { class: "left", text: `${run.status ?? ""}${run.halt_reason ? ` (${run.halt_reason})` : ""}` }),
      el("td", { class: "left", text: `${run.controller ?? ""}${run.gain != null ? ` k = ${run.gain} V/cm` : ""}${run.tau != null ? ` τ = ${(+run.tau).toFixed(4)} s` : ""}` }),
      el("td", { class: "left", text: String(run.trajectory_id ?? "") }),
      el("td", { class: "left", text: fmtTime(run.created) }),
      metrics, log, figs));
  }
}

export { el };
