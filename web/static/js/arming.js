// The arm step on live hardware and the hand-over of control (docs/API.md, "Arming on live
// hardware, hand-over"). ARM beside Run: shown only when the console needs an arm before a motion
// command (arm_required), enabled for the holder, counting down the arm's time left. "hand over"
// beside the header's control element: asks for the user to hand control to.

import { request } from "./api.js";
import { confirmDialog } from "./dialog.js";
import { $, el } from "./format.js";
import { app, handleAuthError, renderControl } from "./session.js";

/** Seconds between two looks at GET /api/control while an arm is needed (its use, its expiry). */
const ARM_POLL_MS = 1000;
let status = null;        // the last GET /api/control
let answeredAt = 0;       // performance.now() of that answer, ms (armed_left_s counts from it)

/** Fetch the control status and show it; called at start, every second on hardware, and after a change. */
export async function refreshArm() {
  try {
    status = await request("GET", "/api/control", { timeoutMs: 3000 });
    answeredAt = performance.now();
  } catch {
    return;
  }
  renderArm();
}

function secondsLeft() {
  if (!status?.armed || status.armed_left_s == null) return 0;
  return Math.max(0, status.armed_left_s - (performance.now() - answeredAt) / 1000);
}

/** The ARM button: hidden unless arm_required; "ARMED n s" while an arm waits for a command. */
export function renderArm() {
  const btn = $("arm-btn");
  const needed = !!status?.arm_required;
  btn.hidden = !needed;
  if (!needed) return;
  const me = app.session?.user ?? null;
  const mine = me != null && status.holder === me;
  const left = secondsLeft();
  const armed = left > 0;
  const text = armed ? `ARMED ${Math.ceil(left)} s` : "ARM";
  if (btn.textContent !== text) btn.textContent = text;
  btn.dataset.armed = String(armed);
  btn.disabled = !mine || app.state === "halted";
  btn.title = !mine
    ? `only the user in control may arm (${status.holder ?? "nobody"} is in control)`
    : app.state === "halted" ? "halted: reset the halt first, then arm"
    : armed ? `armed for one motion command, ${Math.ceil(left)} s left (a halt disarms)`
    : `live hardware: arm before each motion command (run, park, engage, move, stream start); an arm lasts ${status.arm_timeout_s ?? 30} s`;
}

async function arm() {
  const msg = $("run-msg");
  try {
    status = await request("POST", "/api/control/arm", { auth: true });
    answeredAt = performance.now();
    msg.textContent = "";
    renderControl(status.holder ?? null);
  } catch (exc) {
    handleAuthError(exc);
    msg.textContent = `Arm refused: ${exc.message}`;
  }
  renderArm();
}

async function handOver() {
  const input = el("input", { id: "handover-to", type: "text", maxlength: "64", autocomplete: "off" });
  input.dataset.testid = "handover-to";
  input.setAttribute("aria-label", "user to hand control to");
  const ok = await confirmDialog({
    title: "Hand control over",
    body: [el("p", { text: `${app.control ?? "Nobody"} is in control. The user named below (an operator or an engineer) will be; this is journaled with both names.` }),
      el("label", { text: "to: " }), input],
    ok: "Hand over", testid: "handover-ok" });
  const to = input.value.trim();
  if (!ok || !to) return;
  const holder = $("control-holder");
  try {
    const res = await request("POST", "/api/control/hand_over", { auth: true, body: { to } });
    renderControl(res?.holder ?? null);
    holder.title = "";
    delete holder.dataset.refused;
  } catch (exc) {
    handleAuthError(exc);
    holder.title = `Hand-over refused: ${exc.message}`;
    holder.dataset.refused = exc.message;
  }
  refreshArm();
}

export function wireArming() {
  $("arm-btn").addEventListener("click", arm);
  $("handover-btn").addEventListener("click", handOver);
  refreshArm();
  setInterval(() => { if (status?.arm_required) refreshArm(); }, ARM_POLL_MS);
  setInterval(() => { if (status?.arm_required) renderArm(); }, 250);
}
