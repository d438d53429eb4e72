// The live link table and the pose table. Colours come from the loop's own limits, with
// hysteresis so that noise at a limit does not flicker, and so that nothing is amber or red at
// park or at rest:
//   length: red past the range the loop halts on (min/max ± tolerance ± sensor margin); amber only
//           within 1 cm of an end while the valve drives the link toward it (at rest, at the end
//           stop, a link is where it belongs);
//   load margin: red at or below 0 kgf (the loop halts there); amber below 10 % of the cylinder's
//           capacity p_s·a (cleared above 15 %);
//   valve: red at ±u_max (saturated, the loop clips); amber from 90 % of u_max (cleared below 80 %).

import { el, fmtNum, MISSING, setText } from "./format.js";
import { POSE_KEYS } from "./vocabulary.js";

const LENGTH_WARN_CM = 1.0;        // amber within this of an end while driven toward it, cm
const LENGTH_CLEAR_CM = 1.5;       // ... cleared beyond this, cm
const DRIVE_MIN_V = 0.5;           // a valve command below this does not drive a link, V
const MARGIN_WARN = 0.10;          // fraction of capacity: amber below
const MARGIN_CLEAR = 0.15;         // ... cleared above
const U_WARN = 0.90;               // fraction of u_max: amber from
const U_CLEAR = 0.80;              // ... cleared below

/** Hysteresis: the class to show given the previous one and the enter/clear conditions. */
export function hysteresis(prev, { bad, warnEnter, warnStay }) {
  if (bad) return "bad";
  if (warnEnter) return "warn";
  if ((prev === "warn" || prev === "bad") && warnStay) return "warn";
  return "";
}

/** The loop's limits from GET /api/config (null until it is loaded). */
export function loopLimits(cfg) {
  const links = cfg?.links;
  const act = cfg?.actuator;
  if (!links || !act) return null;
  const retracted = links.retracted_length_cm;
  // The loop halts when a measured length leaves [min − tol, max + tol] (control_core/runtime/loop.py).
  const tol = (links.length_tolerance_cm ?? 0) + (cfg.safety?.sensor_range_margin_cm ?? 0)
    + (retracted - links.min_length_cm);
  return {
    retracted, minLen: links.min_length_cm, maxLen: links.max_length_cm, haltTol: tol,
    stroke: links.max_length_cm - links.min_length_cm, uMax: act.u_max_v,
    pushCap: act.p_s_kgf_cm2 * act.a1_cm2, pullCap: act.p_s_kgf_cm2 * act.a2_cm2,
  };
}

export class LinksTable {
  constructor(tbody) {
    this.tbody = tbody;
    this.limits = null;
    this.cells = [];
    this.prev = [];
    for (let i = 0; i < 6; i++) {
      const row = el("tr", { "data-link": String(i + 1) }, el("td", { text: String(i + 1) }));
      const cells = {};
      for (const key of ["length", "force", "margin", "gain", "voltage"]) {
        cells[key] = el("td", { "data-col": key, text: MISSING });
        row.append(cells[key]);
      }
      this.cells.push(cells);
      this.prev.push({ length: "", margin: "", voltage: "" });
      tbody.append(row);
    }
  }

  set cfg(cfg) {
    this.limits = loopLimits(cfg);
    const L = this.limits;
    const legend = document.getElementById("links-legend");
    if (legend && L) {
      legend.textContent = `Amber: valve ≥ ${U_WARN * 100} % of ±${L.uMax} V, load margin < ${MARGIN_WARN * 100} % of capacity, `
        + `or within ${LENGTH_WARN_CM} cm of an end while driven toward it. Red: the loop's own limits `
        + `(valve saturated, margin ≤ 0 kgf, length outside ${fmtNum(L.minLen - L.haltTol, 2)}–${fmtNum(L.maxLen + L.haltTol, 2)} cm).`;
    }
  }

  _set(i, key, node, cls) {
    this.prev[i][key] = cls;
    if (node.className !== cls) node.className = cls;
  }

  update(frame) {
    const L = this.limits;
    for (let i = 0; i < 6; i++) {
      const c = this.cells[i];
      const prev = this.prev[i];
      const xi = frame.xi?.[i];
      const u = frame.u?.[i];
      const length = Number.isFinite(xi) && L ? xi + L.retracted : null;
      setText(c.length, fmtNum(length, 2));
      if (length != null) {
        const toMin = length - L.minLen;
        const toMax = L.maxLen - length;
        const drivenDown = Number.isFinite(u) && u < -DRIVE_MIN_V;
        const drivenUp = Number.isFinite(u) && u > DRIVE_MIN_V;
        const bad = toMin < -L.haltTol || toMax < -L.haltTol;
        const warnEnter = (drivenDown && toMin <= LENGTH_WARN_CM) || (drivenUp && toMax <= LENGTH_WARN_CM);
        const warnStay = (drivenDown && toMin <= LENGTH_CLEAR_CM) || (drivenUp && toMax <= LENGTH_CLEAR_CM);
        this._set(i, "length", c.length, hysteresis(prev.length, { bad, warnEnter, warnStay }));
      } else {
        this._set(i, "length", c.length, "");
      }

      const f = frame.f?.[i];
      setText(c.force, fmtNum(f, 1));

      const m = frame.margins?.[i];
      let push = Array.isArray(m) ? m[0] : null;
      let pull = Array.isArray(m) ? m[1] : null;
      if ((!Number.isFinite(push) || !Number.isFinite(pull)) && Number.isFinite(f) && L) {
        push = L.pushCap + f;
        pull = L.pullCap - f;
      }
      const atRestZero = push === 0 && pull === 0;   // no statics computed (no cycle yet)
      if (Number.isFinite(push) && Number.isFinite(pull) && L && !atRestZero) {
        const pushSide = push / L.pushCap <= pull / L.pullCap;
        const margin = pushSide ? push : pull;
        const frac = margin / (pushSide ? L.pushCap : L.pullCap);
        const side = pushSide ? "push" : "pull";
        if (c.margin.dataset.shown !== `${fmtNum(margin, 0)} ${side}`) {
          c.margin.dataset.shown = `${fmtNum(margin, 0)} ${side}`;
          c.margin.replaceChildren(`${fmtNum(margin, 0)} `, el("small", { text: side }));
        }
        c.margin.title = `push p_s·a1 + f = ${fmtNum(push, 1)} kgf, pull p_s·a2 − f = ${fmtNum(pull, 1)} kgf`;
        this._set(i, "margin", c.margin, hysteresis(prev.margin,
          { bad: margin <= 0, warnEnter: frac < MARGIN_WARN, warnStay: frac <= MARGIN_CLEAR }));
      } else {
        setText(c.margin, MISSING);
        c.margin.dataset.shown = "";
        this._set(i, "margin", c.margin, "");
      }

      setText(c.gain, fmtNum(frame.k?.[i], 2));
      setText(c.voltage, fmtNum(u, 2));
      if (Number.isFinite(u) && L) {
        const a = Math.abs(u) / L.uMax;
        this._set(i, "voltage", c.voltage, hysteresis(prev.voltage,
          { bad: a >= 1 - 1e-9, warnEnter: a >= U_WARN, warnStay: a >= U_CLEAR }));
      } else {
        this._set(i, "voltage", c.voltage, "");
      }
    }
  }
}

export function updatePoseTable(frame) {
  for (const [rowId, pose] of [["pose-est", frame.pose], ["pose-cmd", frame.pose_cmd]]) {
    const row = document.getElementById(rowId);
    while (row.children.length < 7) row.append(el("td"));
    POSE_KEYS.forEach((k, j) => { setText(row.children[j + 1], fmtNum(pose?.[k], 2)); });
  }
}
