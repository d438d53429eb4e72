// The operating modes outside runs: Park and Engage, a move to a pose with the envelope beside
// its fields, and the status of a pose stream with its Start and Stop. Each command is allowed
// in the states the server allows it (states.js); a disabled control says why in visible text.
// The server checks every move's whole path and answers 422 with its violations (shown here
// with their units) or 409 with the reason; the page's own envelope is advisory.

import { request } from "./api.js";
import { $, el, fmtClock, fmtNum, fmtPlain, fmtUnit, setText, showMsg } from "./format.js";
import { KIND_UNITS } from "./report.js";
import { gainError, tauError } from "./runctl.js";
import { app, handleAuthError, hasToken, isStale, onControls } from "./session.js";
import { MOTION_START_STATES, STREAM_START_STATES, stateWords } from "./states.js";
import { POSE_KEYS, POSE_UNITS, poseLabel } from "./vocabulary.js";

/** The pose fields of the move form: key, unit and the label the page writes (the server's vocabulary). */
export function poseFields() {
  return POSE_KEYS.map((key) => ({ key, unit: POSE_UNITS[key], label: poseLabel(key) }));
}

// ---------------------------------------------------------------- the platform's inverse kinematics

/** Joint angles Λ_i (base) and λ_i (platform), eq. (2), rad. */
function jointAngles(theta) {
  const a = new Array(6);
  for (const i of [1, 3, 5]) {
    a[i - 1] = (i * Math.PI) / 3 - theta / 2;
    a[i] = a[i - 1] + theta;
  }
  return a;
}

/**
 * Link lengths l_i = ‖p + R P_i − B_i‖, eq. (5)-(7), cm, for a pose {x, y, z cm; alpha, beta,
 * gamma deg}, R = Rz(α)·Ry(β)·Rx(γ); geometry: /api/config's `geometry`. null without geometry.
 */
export function linkLengths(pose, geometry) {
  const g = geometry;
  if (!g || !Number.isFinite(g.base_radius_cm) || !Number.isFinite(g.platform_radius_cm)) return null;
  const big = jointAngles(g.theta_b_rad), small = jointAngles(g.theta_p_rad);
  const rad = Math.PI / 180;
  const [ca, sa] = [Math.cos(pose.alpha * rad), Math.sin(pose.alpha * rad)];
  const [cb, sb] = [Math.cos(pose.beta * rad), Math.sin(pose.beta * rad)];
  const [cg, sg] = [Math.cos(pose.gamma * rad), Math.sin(pose.gamma * rad)];
  const R = [[ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg],
    [sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg],
    [-sb, cb * sg, cb * cg]];
  const out = [];
  for (let i = 0; i < 6; i++) {
    const P = [g.platform_radius_cm * Math.cos(small[i]), g.platform_radius_cm * Math.sin(small[i]), 0];
    const B = [g.base_radius_cm * Math.cos(big[i]), g.base_radius_cm * Math.sin(big[i]), 0];
    const p = [pose.x, pose.y, pose.z];
    let s = 0;
    for (let r = 0; r < 3; r++) {
      const v = p[r] + R[r][0] * P[0] + R[r][1] * P[1] + R[r][2] * P[2] - B[r];
      s += v * v;
    }
    out.push(Math.sqrt(s));
  }
  return out;
}

/** The on-line envelope's link range: the link range less the envelope margin, cm; or null. */
export function envelopeRange(cfg) {
  const lo = cfg?.links?.min_length_cm, hi = cfg?.links?.max_length_cm;
  const m = cfg?.motion?.envelope_length_margin_cm ?? 0;
  if (!Number.isFinite(lo) || !Number.isFinite(hi)) return null;
  return { min: lo + m, max: hi - m, margin: m };
}

/**
 * The entered target against the envelope's link range: {inside, lengths, outside: [{link,
 * value, limit, side}]}; null without the configuration or with a non-finite field.
 */
export function targetEnvelope(pose, cfg) {
  if (!pose || poseFields().some((f) => !Number.isFinite(pose[f.key]))) return null;
  const range = envelopeRange(cfg);
  const lengths = linkLengths(pose, cfg?.geometry);
  if (!range || !lengths) return null;
  const outside = [];
  lengths.forEach((l, i) => {
    if (!(l >= range.min)) outside.push({ link: i + 1, value: l, limit: range.min, side: "short" });
    else if (!(l <= range.max)) outside.push({ link: i + 1, value: l, limit: range.max, side: "long" });
  });
  return { inside: outside.length === 0, lengths, outside, range };
}

/** A move's violation in words with its units ("link 3 length 126.10 cm, limit 124.79 cm, at t = 2.30 s"). */
export function violationText(v) {
  const unit = KIND_UNITS[v.kind] ?? "";
  const digits = v.kind === "cond" ? 1 : 2;
  const what = v.kind === "cond" ? "cond(D)" : v.kind === "length" ? "length" : v.kind === "load_margin" ? "load margin"
    : v.kind === "speed" ? "speed" : v.kind === "valve" ? "feedforward valve demand" : String(v.kind ?? "value");
  const parts = [`${v.link != null ? `link ${v.link} ` : ""}${what} ${fmtUnit(v.value, digits, unit)}`,
    `limit ${fmtUnit(v.limit, v.kind === "cond" ? 0 : 2, unit)}`];
  if (Number.isFinite(v.t)) parts.push(`at t = ${fmtNum(v.t, 2)} s of the move`);
  return `${parts.join(", ")}${v.detail ? ` (${v.detail})` : ""}`;
}

// ---------------------------------------------------------------- the panel

let dirty = false;          // the operator edited the move fields: no prefill from the frames
let busy = false;           // a command is in flight

function enteredPose() {
  const pose = {};
  for (const f of poseFields()) pose[f.key] = $(`move-${f.key}`).valueAsNumber;
  return pose;
}

function fillPose(pose) {
  if (!pose) return;
  for (const f of poseFields()) {
    const v = pose[f.key];
    if (Number.isFinite(v)) $(`move-${f.key}`).value = (+v.toFixed(2)).toString();
  }
  renderEnvelope();
}

function controllerChoice() {
  const ctl = document.querySelector("input[name=controller]:checked")?.value ?? "computed_force";
  const body = { controller: ctl };
  if (ctl === "constant") {
    const k = $("gain-input").valueAsNumber;
    const err = gainError(k, app.cfg);
    if (err) return { err };
    body.gain = k;
  } else {
    const raw = $("tau-input").value.trim();
    const tau = raw === "" ? null : $("tau-input").valueAsNumber;
    const err = tauError(raw === "" ? null : (Number.isFinite(tau) ? tau : NaN), app.cfg);
    if (err) return { err };
    if (tau != null) body.tau = tau;
  }
  return { body };
}

export function renderEnvelope() {
  const cfg = app.cfg;
  const range = envelopeRange(cfg);
  const m = cfg?.motion;
  const lines = [];
  if (range) {
    lines.push(`Envelope: links ${fmtNum(range.min, 2)}–${fmtNum(range.max, 2)} cm (${fmtPlain(cfg.links.min_length_cm)}–${fmtPlain(cfg.links.max_length_cm)} cm less ${fmtPlain(range.margin)} cm).`);
  }
  if (m && Number.isFinite(m.stream_cond_limit)) {
    // The envelope follows the halt threshold in force (a margin below it): GET /api/config motion.
    const halt = app.thresholds?.cond_halt ?? cfg?.safety?.cond_halt;
    const margin = Number.isFinite(m.stream_cond_margin) ? m.stream_cond_margin : 0;
    const limit = Number.isFinite(halt) ? Math.min(m.stream_cond_limit, (1 - margin) * halt) : m.stream_cond_limit;
    lines.push(`Streaming: cond(D) < ${fmtPlain(limit)} (halt > ${fmtPlain(halt)}). The console checks a move's whole path.`);
  }
  $("move-envelope-ranges").replaceChildren(...lines.map((t) => el("div", { text: t })));
  const verdict = $("move-verdict");
  const pose = enteredPose();
  const bad = poseFields().find((f) => !Number.isFinite(pose[f.key]));
  const env = bad ? null : targetEnvelope(pose, cfg);
  let text, level;
  if (bad) { text = `Field ${bad.label ?? bad.key} is empty or not a number (${bad.unit}).`; level = "bad"; }
  else if (!env) { text = "Envelope unknown (no configuration yet)."; level = "unknown"; }
  else if (env.inside) {
    const lo = Math.min(...env.lengths), hi = Math.max(...env.lengths);
    text = `Target inside the link range: lengths ${fmtNum(lo, 2)} to ${fmtNum(hi, 2)} cm.`; level = "ok";
  } else {
    const worst = env.outside.reduce((a, o) => (Math.abs(o.value - o.limit) > Math.abs(a.value - a.limit) ? o : a));
    const more = env.outside.length - 1;
    const what = `link ${worst.link} ${fmtNum(worst.value, 2)} cm ${worst.side === "long" ? ">" : "<"} ${fmtNum(worst.limit, 2)} cm`
      + (more ? `, ${more} more link${more === 1 ? "" : "s"} outside` : "");
    if (dirty) { text = `Target outside the link range: ${what}. The console will refuse this move.`; level = "bad"; }
    else { text = `The pose the platform is at is outside the move envelope: ${what}. Park goes there, Move does not.`; level = "info"; }
  }
  setText(verdict, text);
  verdict.dataset.level = level;
}

function showMoveError(title, lines) {
  const box = $("move-error");
  box.replaceChildren(el("div", { class: "strong", text: title }), ...lines.map((t) => el("div", { class: "violation", text: t })));
  box.hidden = false;
}

function clearMoveError() {
  $("move-error").hidden = true;
  $("move-error").replaceChildren();
}

async function command(label, path, body) {
  busy = true;
  updateModes();
  clearMoveError();
  try {
    const res = await request("POST", path, { body, auth: true });
    showMsg("modes-msg", `${label} accepted at ${fmtClock(Date.now() / 1000)}.`, true);
    return res;
  } catch (exc) {
    handleAuthError(exc);
    const status = exc.status || "no answer";
    const violations = Array.isArray(exc.detail?.violations) ? exc.detail.violations : [];
    if (exc.status === 422) {
      showMsg("modes-msg", `${label} refused (422): ${exc.detail?.message ?? exc.message}. Nothing moved.`, false);
      if (violations.length) showMoveError(`${label} refused: ${violations.length} violation${violations.length === 1 ? "" : "s"}`, violations.map(violationText));
    } else if (exc.status === 409) {
      showMsg("modes-msg", `${label} refused (409): ${exc.message}`, false);
    } else {
      showMsg("modes-msg", `${label} refused (${status}): ${exc.message}`, false);
    }
    return null;
  } finally {
    busy = false;
    updateModes();
  }
}

/** Enable the mode commands where the token and the state allow them; say why where not. */
export function updateModes() {
  const token = hasToken() && !app.tokenRejected;
  const state = app.state;
  const canMove = MOTION_START_STATES.has(state);
  const allowed = [...MOTION_START_STATES].join(", ");
  const stale = isStale();
  let why = "";
  if (!token) why = "Read-only: Park, Engage, Move and streaming need the operator token.";
  else if (stale) why = "Not live (no telemetry for over 1 s): Park, Engage, Move and Start stream wait for live data. HALT works.";
  else if (!canMove) why = `Park, Engage and Move are allowed when ${allowed}; the console is ${stateWords(state)}.`;
  for (const id of ["park-btn", "engage-btn", "move-btn"]) $(id).disabled = !token || !canMove || busy || stale;
  setText("modes-why", why);
  const streaming = state === "streaming";
  $("stream-start-btn").disabled = !token || !STREAM_START_STATES.has(state) || busy || stale;
  $("stream-stop-btn").disabled = !token || !streaming || busy;
  $("stream-accept-btn").disabled = !token || !streaming || busy;
  let swhy = "";
  if (token && !streaming && !stale && !STREAM_START_STATES.has(state)) swhy = `Streaming starts from holding (Engage first); the console is ${stateWords(state)}.`;
  setText("stream-why", swhy);
  const ctl = document.querySelector("input[name=controller]:checked")?.value;
  setText("stream-ctl", ctl === "constant" ? `constant k = ${fmtPlain($("gain-input").valueAsNumber)} V/cm` : "computed force τ");
}

/** The motion and stream status of a telemetry frame. */
export function updateMotion(frame) {
  const m = frame?.motion ?? null;
  if (!dirty && frame?.pose && document.activeElement?.closest?.("#move-fields") == null) fillPose(frame.pose);
  const s = m?.stream ?? null;
  const box = $("stream-status");
  box.dataset.active = String(!!s);
  box.dataset.held = String(!!s?.held);
  if (!s) {
    setText("stream-source", frame?.state === "streaming" ? "waiting for targets" : "not streaming");
    for (const id of ["stream-rate", "stream-received", "stream-limited", "stream-dropped", "stream-latency"]) setText(id, "—");
    setText("stream-held", "");
    showRefused(null);
    return;
  }
  showRefused(s);
  setText("stream-source", s.source ?? "no source yet");
  setText("stream-rate", `${fmtNum(s.rate_hz, 1)} Hz`);
  setText("stream-received", String(s.received));
  setText("stream-limited", String(s.limited));
  setText("stream-dropped", String(s.dropped));
  setText("stream-latency", Number.isFinite(s.latency_ms_p99) ? `${fmtNum(s.latency_ms_p99, 1)} ms` : "—");
  const timeout = app.cfg?.motion?.stream_timeout_ms;
  setText("stream-held", s.held ? `HELD — no target for ${Number.isFinite(timeout) ? `${fmtPlain(timeout)} ms` : "the stream timeout"}: holding in place` : "following");
}

/**
 * The stream's format in words: absolute poses in cm and degrees (not offsets from neutral), the
 * neutral pose, and the UDP datagram's field order with its scale and offset when not plain.
 */
export function streamFormatWords(cfg) {
  const n = cfg?.motion?.neutral_pose;
  const neutral = Array.isArray(n) && n.length === 6 && n.every(Number.isFinite)
    ? ` (neutral: x ${fmtPlain(n[0])}, y ${fmtPlain(n[1])}, z ${fmtPlain(n[2])} cm; α ${fmtPlain(n[3])}, β ${fmtPlain(n[4])}, γ ${fmtPlain(n[5])}°)`
    : "";
  const f = cfg?.stream;
  let udp = "";
  if (f && Array.isArray(f.fields)) {
    const plain = (arr, v) => !Array.isArray(arr) || arr.every((x) => x === v);
    const mapped = plain(f.scale, 1) && plain(f.offset, 0) ? "" : ", each value = raw × scale + offset ([stream] of the configuration)";
    udp = ` UDP: one datagram per target, “${f.fields.join(f.separator ?? ",")}”${mapped}.`;
  }
  return `Targets are absolute poses, not offsets from neutral: x, y, z in cm, α, β, γ in degrees${neutral}.${udp}`;
}

/** The stream panel's format line, from the configuration in force (once it is loaded). */
export function renderStreamFormat() {
  setText("stream-format", streamFormatWords(app.cfg));
}

// The stream's dropped count when its source last changed: drops before an accept are not the new source's.
let refusedSource;
let refusedBase = 0;

/** Dropped targets while streaming: a restarted sender is not followed until accepted; say so. */
function showRefused(s) {
  const box = $("stream-refused");
  const total = s && Number.isInteger(s.dropped) ? s.dropped : 0;
  if (!s) { refusedSource = undefined; refusedBase = 0; }
  else if (refusedSource === undefined) { refusedSource = s.source; refusedBase = 0; }
  else if (s.source !== refusedSource) { refusedSource = s.source; refusedBase = total; }
  const dropped = Math.max(0, total - refusedBase);
  box.hidden = dropped === 0;
  const from = s?.source ? `the stream follows ${s.source}` : "the stream follows the first sender";
  setText("stream-refused", dropped ? `${dropped} target${dropped === 1 ? "" : "s"} dropped: ${from}. `
    + "A sender restarted on another port is not followed until you press Accept new source." : "");
}

export function wireModes() {
  const grid = $("move-fields");
  grid.replaceChildren(...poseFields().map((f) => el("label", { class: "move-field" },
    el("span", { class: "move-name", text: f.label ?? f.key }),
    el("input", { id: `move-${f.key}`, "data-testid": `move-${f.key}`, type: "number", step: f.unit === "cm" ? "0.5" : "0.5",
      "aria-label": `${f.key}, ${f.unit}` }),
    el("span", { class: "unit", text: f.unit }))));
  for (const f of poseFields()) {
    $(`move-${f.key}`).addEventListener("input", () => { dirty = true; renderEnvelope(); });
  }
  $("move-current").addEventListener("click", () => { dirty = false; fillPose(app.lastFrame?.pose); });
  const feedforward = () => ({ feedforward: $("modes-ff").checked });
  $("park-btn").addEventListener("click", async () => { if (await command("Park", "/api/park", feedforward())) dirty = false; });
  $("engage-btn").addEventListener("click", async () => { if (await command("Engage", "/api/engage", feedforward())) dirty = false; });
  $("move-btn").addEventListener("click", async () => {
    const pose = enteredPose();
    const bad = poseFields().find((f) => !Number.isFinite(pose[f.key]));
    if (bad) { showMsg("modes-msg", `Move: field ${bad.label ?? bad.key} is empty or not a number (${bad.unit}). Nothing was sent.`, false); return; }
    const speed = $("move-speed").valueAsNumber;
    if (!(speed > 0 && speed <= 1)) {
      showMsg("modes-msg", `Move: speed ${fmtPlain(speed)} refused: the speed scale must be above 0 and at most 1 (a fraction of the velocity limits). Nothing was sent.`, false);
      return;
    }
    const res = await command("Move", "/api/move", { pose, speed_scale: speed, ...feedforward() });
    if (res) dirty = true;   // keep the target shown while the platform moves to it
  });
  $("stream-start-btn").addEventListener("click", () => {
    const c = controllerChoice();
    if (c.err) { showMsg("modes-msg", `Start stream: ${c.err}`, false); return; }
    command("Start stream", "/api/stream/start", { ...c.body, ...feedforward() });
  });
  $("stream-stop-btn").addEventListener("click", () => command("Stop stream", "/api/stream/stop"));
  $("stream-accept-btn").addEventListener("click", async () => {
    const res = await command("Accept new source", "/api/stream/source/accept");
    if (res) showMsg("modes-msg", `Accept new source: the next sender is followed${res.previous ? `; ${res.previous} is refused from now on` : ""}.`, true);
  });

  for (const node of document.querySelectorAll("input[name=controller], #gain-input")) node.addEventListener("input", updateModes);
  onControls(updateModes);
  updateModes();
  renderEnvelope();
}
