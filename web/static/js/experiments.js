// The paper's experiments from the console (POST /api/experiments) and their reports in the run
// history: status, key figures, report.json and the logs to download, the PNG figures at a
// readable size with a caption each (click: full size). Polls while one is computing.

import { coalesced, request } from "./api.js";
import { el, fmtDateTime, fmtNum, fmtSmall } from "./format.js";
import { CONTROLLERS } from "./vocabulary.js";

const POLL_MS = 1000;   // GET /api/experiments while one is computing (it takes a few seconds)
/** A controller in the experiments' words. */
const CONTROLLER_WORDS = { constant: "constant k*", computed_force: "computed force" };
const num = fmtNum;
const small = fmtSmall;
const fmtTime = fmtDateTime;

/** What each figure shows, for its caption. */
const CAPTIONS = {
  "fig_link_responses.png": "Link displacements ξ_i(t) of both controllers, and the spread max−min ξ_i over time (cf. paper Fig. 7). "
    + "In Experiment 2 the links are commanded to different lengths, so the spread there is the commanded geometry, not a tracking error.",
  "fig_control_link6.png": "Valve voltage u_6 of link 6 for both controllers (cf. paper Fig. 8).",
  "fig_pose_errors.png": "Pose from the full forward kinematics of the logged lengths, and its tracking error, command − pose (cm, deg).",
};

/** The figures an operator compares: Exp. 1 the spread per controller and their ratio; Exp. 2 max |x|, |β|. */
function keyFigures(exp) {
  const items = [];
  const ctrls = exp.controllers ?? {};
  for (const key of CONTROLLERS) {
    const label = CONTROLLER_WORDS[key] ?? key.replaceAll("_", " ");
    const m = ctrls[key];
    if (!m) continue;
    if (m.status && m.status !== "done") {
      items.push(`${label}: ${m.status}${m.halt_reason ? ` (${m.halt_reason})` : ""}`);
    } else if (exp.number === 1) {
      items.push(`${label}: spread max ${small(m.spread_max_cm)} cm`);
    } else {
      items.push(`${label}: max |x| ${num(m.max_abs_error?.x, 3)} cm, |β| ${num(m.max_abs_error?.beta, 3)}°`);
    }
  }
  if (exp.number === 1 && Number.isFinite(exp.spread_ratio_computed_over_constant)) {
    items.push(`ratio computed/constant ${small(exp.spread_ratio_computed_over_constant)}`);
  }
  return items;
}

function statusText(exp) {
  if (exp.status === "computing") return `computing… ${Math.max(0, Date.now() / 1000 - exp.created).toFixed(0)} s`;
  return exp.error ? `${exp.status}: ${exp.error}` : exp.status;
}

function experimentRow(exp) {
  const figures = el("td", { class: "left figures" });
  const files = el("td", { class: "left files" });
  for (const f of exp.files ?? []) {
    if (f.media_type === "image/png") {
      const caption = CAPTIONS[f.name] ?? f.name;
      figures.append(el("figure", {},
        el("a", { href: f.url, target: "_blank", rel: "noopener", title: `${f.name}: open full size` },
          el("img", { src: f.url, alt: caption, "data-figure": f.name })),
        el("figcaption", { text: caption })));
    } else if (f.media_type === "application/json") {
      files.append(el("a", { href: f.url, target: "_blank", rel: "noopener", "data-file": f.name, text: f.name }));
    } else {
      files.append(el("a", { href: f.url, download: `experiment-${exp.id}-${f.name}`, "data-file": f.name, text: f.name }));
    }
  }
  if (!figures.childNodes.length) figures.textContent = "—";
  if (!files.childNodes.length) files.textContent = "—";
  const metrics = el("td", { class: "metrics" });
  const items = keyFigures(exp);
  for (const item of items) metrics.append(el("span", { text: item }));
  if (!items.length) metrics.textContent = "—";
  if (exp.controllers) metrics.title = JSON.stringify(exp.controllers, null, 1);
  return el("tr", { "data-experiment": exp.id, "data-status": exp.status },
    el("td", { class: "left", text: `Experiment ${exp.number}, ${exp.plant} plant${exp.plant === "realistic" ? ` (seed ${exp.seed})` : ""}`, title: exp.id }),
    el("td", { class: `left status-${exp.status}`, text: statusText(exp) }),
    el("td", { class: "left", text: fmtTime(exp.created) }),
    el("td", { text: Number.isFinite(exp.tau_s) ? exp.tau_s.toFixed(4) : "—" }),
    metrics, files, figures);
}

export class ExperimentsPanel {
  /**
   * root: the "Experiments" part of the run history; onAuthError(exc): a 401 seen here;
   * onChange(): the buttons may need re-enabling (called after every refresh).
   */
  constructor(root, { onAuthError, onChange } = {}) {
    this.tbody = root.querySelector("tbody");
    this.msg = root.querySelector("[data-testid=exp-msg]");
    this.buttons = [...root.querySelectorAll("button.exp-run")];
    this.onAuthError = onAuthError ?? (() => {});
    this.onChange = onChange ?? (() => {});
    this.experiments = [];
    this.rows = new Map();       // id → {status, row}: a finished row is kept, its thumbnails not reloaded
    this.refresh = coalesced(() => this.load());
    this.pollTimer = null;
    this.started = null;         // {id, label} of the experiment started from this page, until it ends
    for (const b of this.buttons) {
      b.addEventListener("click", () => this.start(Number(b.dataset.number), b.dataset.plant));
    }
    root.querySelector("#experiments-refresh")?.addEventListener("click", () => this.refresh());
  }

  /** The experiment computing now, or null. */
  get computing() { return this.experiments.find((e) => e.status === "computing") ?? null; }

  /** After the token logic: the run buttons are disabled too while one experiment is computing. */
  updateButtons() {
    const busy = this.computing;
    for (const b of this.buttons) {
      if (busy && !b.disabled) {
        b.disabled = true;
        b.title = `Experiment ${busy.number} (${busy.plant}) is computing: one at a time`;
      }
    }
  }

  showMsg(text, ok) {
    this.msg.textContent = text;
    this.msg.className = `msg ${ok ? "ok" : "bad"}`;
  }

  async start(number, plant) {
    for (const b of this.buttons) b.disabled = true;
    try {
      const res = await request("POST", "/api/experiments", { body: { number, plant }, auth: true });
      this.started = { id: res.id, label: `Experiment ${number} on the ${plant} plant` };
      this.showMsg(`${this.started.label} computing (${res.id}); its report and figures follow here.`, true);
    } catch (exc) {
      this.onAuthError(exc);
      this.showMsg(`Experiment refused (${exc.status || "no answer"}): ${exc.message}`, false);
    }
    await this.refresh();
  }

  render() {
    const rows = [];
    const seen = new Set();
    for (const exp of this.experiments) {
      seen.add(exp.id);
      const cached = this.rows.get(exp.id);
      // A computing row changes (elapsed time); a finished one never does: keep it and its images.
      if (cached && cached.status === exp.status && exp.status !== "computing") {
        rows.push(cached.row);
        continue;
      }
      const row = experimentRow(exp);
      this.rows.set(exp.id, { status: exp.status, row });
      rows.push(row);
    }
    for (const id of [...this.rows.keys()]) if (!seen.has(id)) this.rows.delete(id);
    this.tbody.replaceChildren(...rows);
  }

  /** The experiments from the server, rendered (through `this.refresh`: never twice at once). */
  async load() {
    try {
      const res = await request("GET", "/api/experiments", { timeoutMs: 5000 });
      this.experiments = Array.isArray(res) ? res : [];
      this.render();
      const mine = this.started && this.experiments.find((e) => e.id === this.started.id);
      if (mine && mine.status !== "computing") {
        this.showMsg(`${this.started.label}: ${mine.status}${mine.error ? ` (${mine.error})` : ""}.`, mine.status === "done");
        this.started = null;
      }
    } catch { /* the next refresh tries again */ }
    this.onChange();
    clearTimeout(this.pollTimer);
    if (this.computing) this.pollTimer = setTimeout(() => this.refresh(), POLL_MS);
  }
}
