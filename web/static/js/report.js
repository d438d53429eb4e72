// The off-line safety report: the verdict in the run strip, the closest approach to each limit,
// every violation with its unit, its explanation and a suggested fix, and the two charts.

import { $, el, fmtNum, fmtPct, fmtPlain, fmtUnit, MISSING } from "./format.js";
import { loopLimits } from "./links.js";

const KIND_WORDS = {
  cond: "cond(D) above the halt threshold", length: "link length outside its range",
  load_margin: "cylinder out of force (load margin)", speed: "link faster than its valve can drive",
};
export const KIND_UNITS = { cond: "", length: "cm", load_margin: "kgf", speed: "cm/s", valve: "V" };

/** A suggested fix for one violation (check: the whole report, for the duration). */
export function suggestFix(v, check, cfg) {
  const link = v.link != null ? `link ${v.link}` : "a link";
  switch (v.kind) {
    case "speed": {
      const ratio = Number.isFinite(v.value) && Number.isFinite(v.limit) && v.limit > 0 ? v.value / v.limit : null;
      const dur = check?.duration;
      if (ratio != null && Number.isFinite(dur)) {
        return `Slow the move down ×${fmtNum(ratio, 2)}: this trajectory needs ≥ ${fmtNum(Math.ceil(dur * ratio * 10) / 10, 1)} s (it has ${fmtNum(dur, 1)} s).`;
      }
      return "Slow the move down (stretch its time axis).";
    }
    case "length": {
      const lim = cfg?.links;
      const range = lim ? ` (range ${lim.min_length_cm}–${lim.max_length_cm} cm)` : "";
      return `Bring the pose back inside the workspace: ${link} would need ${fmtUnit(v.value, 2, "cm")}${range}.`;
    }
    case "valve":
      return `Slow the trajectory down here, or run it without feedforward: ${link}'s valve would saturate on the fed-forward speed alone.`;
    case "load_margin":
      return `Lighten the payload or move it toward the centre: ${link}'s cylinder would run out of force.`;
    case "cond":
      return `Keep the path away from this pose (less tilt or offset), or raise the halt threshold above ${fmtNum(v.value, 0)} only if this pose is known to be safe.`;
    default:
      return v.detail ?? "See the detail.";
  }
}

/** The closest-approach rows from the report's summary: [limit, worst, link, t, limit value, margin %]. */
export function closestApproach(check, cfg) {
  const s = check?.summary ?? {};
  const L = loopLimits(cfg);
  const rows = [];
  const stroke = L?.stroke;
  // Amber below 10 % of margin, red past the limit; the shortest link at its retracted end
  // (within the configured tolerance) is where a link rests, not a warning.
  const tolPct = stroke ? (100 * (cfg?.links?.length_tolerance_cm ?? 0)) / stroke : 0;
  const add = (label, worst, unit, digits, link, t, limitText, marginPct, restsAtLimit = false) => {
    let level = "";
    if (Number.isFinite(marginPct)) {
      if (marginPct < -tolPct - 1e-9 || (!restsAtLimit && marginPct < 0)) level = "bad";
      else if (!restsAtLimit && marginPct < 10) level = "warn";
    }
    rows.push({ label, worst: fmtUnit(worst, digits, unit), link: link ?? MISSING, t: fmtNum(t, 2), limit: limitText,
      margin: fmtPct(restsAtLimit && marginPct < 0 && marginPct >= -tolPct ? 0 : marginPct), level });
  };
  if (Number.isFinite(s.length_min_cm)) {
    add("shortest link", s.length_min_cm, "cm", 2, s.length_min_link, s.length_min_t, fmtUnit(cfg?.links?.min_length_cm, 2, "cm"),
      stroke ? (100 * (s.length_min_cm - cfg.links.min_length_cm)) / stroke : null, true);
  }
  if (Number.isFinite(s.length_max_cm)) {
    add("longest link", s.length_max_cm, "cm", 2, s.length_max_link, s.length_max_t, fmtUnit(cfg?.links?.max_length_cm, 2, "cm"),
      stroke ? (100 * (cfg.links.max_length_cm - s.length_max_cm)) / stroke : null);
  }
  if (Number.isFinite(s.push_margin_min_kgf)) {
    add("push load margin", s.push_margin_min_kgf, "kgf", 1, s.push_margin_min_link, s.push_margin_min_t,
      `0 kgf (capacity ${fmtNum(L?.pushCap, 0)} kgf)`, L ? (100 * s.push_margin_min_kgf) / L.pushCap : null);
  }
  if (Number.isFinite(s.pull_margin_min_kgf)) {
    add("pull load margin", s.pull_margin_min_kgf, "kgf", 1, s.pull_margin_min_link, s.pull_margin_min_t,
      `0 kgf (capacity ${fmtNum(L?.pullCap, 0)} kgf)`, L ? (100 * s.pull_margin_min_kgf) / L.pullCap : null);
  }
  if (Number.isFinite(s.speed_use_max)) {
    // The period of the largest share asked / available: the speed asked and the speed the valve
    // delivers there (speed_margin included, so the rule's limit is 100 %).
    const asked = s.speed_use_max_cm_s;
    const avail = s.speed_use_max_limit_cm_s;
    const limitText = Number.isFinite(avail) ? `100 % (${fmtNum(avail, 2)} cm/s available)` : "100 %";
    add("link speed / valve speed", 100 * s.speed_use_max, "%", 1, s.speed_use_max_link, s.speed_use_max_t,
      Number.isFinite(asked) ? `${limitText}; asked ${fmtNum(asked, 2)} cm/s` : limitText, 100 * (1 - s.speed_use_max));
  }
  if (Number.isFinite(check?.cond_max)) {
    add("cond(D)", check.cond_max, "", 1, null, check.t_cond_max, fmtPlain(check.cond_halt),
      100 * (1 - check.cond_max / check.cond_halt));
  }
  return rows;
}

export class SafetyReportView {
  constructor(charts) {
    this.charts = charts;
    this.cfg = null;
  }

  show(check, trajectoryName) {
    const summary = $("safety-summary");
    const detail = $("safety-detail");
    const closest = $("closest-table").querySelector("tbody");
    const tbody = $("violations").querySelector("tbody");
    $("safety-title").textContent = trajectoryName ? `— ${trajectoryName}` : "";
    if (!check) {
      summary.textContent = "No trajectory checked yet.";
      summary.className = "summary";
      delete summary.dataset.ok;
      detail.textContent = "No trajectory checked yet.";
      closest.replaceChildren();
      tbody.replaceChildren();
      $("safety-shade-note").textContent = "";
      return;
    }
    const listed = check.violations?.length ?? 0;
    const total = Number.isInteger(check.violation_count) ? check.violation_count : listed;
    const condText = `cond(D) max ${fmtNum(check.cond_max, 1)} at t = ${fmtNum(check.t_cond_max, 2)} s (threshold ${fmtPlain(check.cond_halt)})`;
    const first = check.violations?.[0];
    if (check.ok) {
      summary.textContent = `PASS — ${condText}`;
      summary.className = "summary ok";
    } else {
      // The run strip names what failed first, short; the panel has the whole headline.
      const what = first ? `${first.link != null ? `link ${first.link} ` : ""}${first.kind} at t = ${fmtNum(first.t_start ?? first.t, 2)} s` : "";
      summary.textContent = what ? `FAIL — ${what}` : `FAIL — ${total} violation${total === 1 ? "" : "s"}`;
      summary.className = "summary bad";
    }
    summary.dataset.ok = String(!!check.ok);
    summary.title = `${check.headline ?? summary.textContent} (open the full safety report)`;
    const head = check.headline ?? (check.ok ? `PASS — ${condText}` : summary.textContent);

    const periods = check.checked_periods ?? check.samples?.length ?? 0;
    const cut = total > listed ? ` The first ${listed} are listed; ${total - listed} more were not sent by the server.` : "";
    detail.textContent = `${head}. ${check.ok ? "" : `${condText}. `}Checked ${periods} control periods`
      + `${Number.isFinite(check.dt) ? ` of ${fmtNum(check.dt, 3)} s` : ""}${Number.isFinite(check.duration) ? ` over ${fmtNum(check.duration, 2)} s` : ""}, `
      + `with the payload ${Number.isFinite(check.payload_kgf) ? `${fmtNum(check.payload_kgf, 1)} kgf (besides the platform)` : "in force"} `
      + `and the halt threshold ${fmtPlain(check.cond_halt)}.${cut}`;

    closest.replaceChildren(...closestApproach(check, this.cfg).map((r) => el("tr", { class: r.level ? "low" : "" },
      el("td", { class: "left", text: r.label }), el("td", { text: r.worst }), el("td", { text: String(r.link) }),
      el("td", { text: r.t }), el("td", { text: r.limit }), el("td", { class: r.level, text: r.margin }))));

    const frag = document.createDocumentFragment();
    for (const v of Array.isArray(check.violations) ? check.violations : []) {
      const unit = KIND_UNITS[v.kind] ?? "";
      const span = Number.isFinite(v.t_start) && Number.isFinite(v.t_end) ? `${fmtNum(v.t_start, 2)}–${fmtNum(v.t_end, 2)}` : MISSING;
      const explain = el("td", { class: "left explain" },
        el("div", { text: v.detail ?? KIND_WORDS[v.kind] ?? String(v.kind) }),
        el("div", { class: "fix", text: `Fix: ${suggestFix(v, check, this.cfg)}` }));
      frag.append(el("tr", { "data-kind": String(v.kind) },
        el("td", { text: fmtNum(v.t, 2) }),
        el("td", { text: span }),
        el("td", { class: "left", text: KIND_WORDS[v.kind] ? `${v.kind}: ${KIND_WORDS[v.kind]}` : String(v.kind) }),
        el("td", { text: v.link == null ? MISSING : String(v.link) }),
        el("td", { text: fmtUnit(v.value, v.kind === "cond" ? 1 : 2, unit) }),
        el("td", { text: fmtUnit(v.limit, v.kind === "cond" ? 0 : 2, unit) }),
        explain));
    }
    tbody.replaceChildren(frag);
    const links = this.cfg?.links;
    this.charts.show(check, links ? { min: links.min_length_cm, max: links.max_length_cm } : null);
    $("safety-shade-note").textContent = check.violations?.length
      ? "Shaded: the violations, each on the chart of its kind (speed and valve on the speed chart)." : "";
  }
}

/** The first trajectory time ≥ tFrom where the checked cond(D) passes `threshold`, or null. */
export function haltTimeFor(check, threshold, tFrom) {
  const samples = Array.isArray(check?.samples) ? check.samples : [];
  for (const s of samples) {
    if (s.t >= tFrom - 1e-9 && Number.isFinite(s.cond) && s.cond > threshold) return s.t;
  }
  return null;
}

/** The homing move's duration as the loop plans it (cosine profile): from the current lengths
 *  to the trajectory's first, s; null when unknown. */
export function homingDuration(check, xi, cfg) {
  const l0 = check?.samples?.[0]?.lengths;
  const c = cfg?.control;
  const retracted = cfg?.links?.retracted_length_cm;
  if (!Array.isArray(l0) || !Array.isArray(xi) || !c || !Number.isFinite(retracted)) return null;
  let dl = 0;
  for (let i = 0; i < 6; i++) if (Number.isFinite(l0[i]) && Number.isFinite(xi[i])) dl = Math.max(dl, Math.abs(l0[i] - (xi[i] + retracted)));
  return Math.max(c.homing_min_s, (Math.PI / 2) * dl / c.homing_speed_cm_s);
}
