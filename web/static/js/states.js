// The console's states (docs/API.md) as the page shows them: the state word, what the phase means in
// words (the operating modes' from the frame's `motion`), which states move the platform, and
// which allow a new run, a park, an engage or a move, and a stream. An unknown name is shown as
// it is.

import { fmtLeft, fmtNum } from "./format.js";
import {
  DRIVEN_STATES, MODE_STATES, POSE_KEYS, RUN_STATES, START_STATES, STREAM_START_STATES, TRACKING_STATES,
} from "./vocabulary.js";

// The groups of states come from the server (vocabulary.js); re-exported under the page's names.
export { DRIVEN_STATES, MODE_STATES, RUN_STATES, STREAM_START_STATES, TRACKING_STATES };
/** States from which a new run may start (the loop's START_STATES). */
export const RUNNABLE_STATES = START_STATES;
/** States from which park, engage and a move may start (the loop's START_STATES). */
export const MOTION_START_STATES = START_STATES;

/** The page's own states besides the console's: a HALT sent but not confirmed, no connection. */
const PAGE_LABELS = { halting: "HALTING…", unknown: "NO CONNECTION" };
/** The state word shown in the banner: a console state in capitals, its underscores as spaces. */
export const STATE_LABELS = new Proxy(PAGE_LABELS, {
  get: (labels, name) => labels[name] ?? (typeof name === "string" ? name.replaceAll("_", " ").toUpperCase() : undefined),
});

/** Whether a Pose {x.. cm, alpha.. deg} is the configured pose [x, y, z cm, α, β, γ deg]. */
function samePose(pose, arr) {
  return !!pose && Array.isArray(arr) && arr.length === POSE_KEYS.length && arr.length > 0
    && POSE_KEYS.every((k, i) => Number.isFinite(pose[k]) && Math.abs(pose[k] - arr[i]) < 0.01);
}

/** The held pose in words: "at the neutral pose", or its six values. */
export function holdWords(target, motionCfg) {
  if (samePose(target, motionCfg?.neutral_pose)) return "at the neutral pose";
  if (samePose(target, motionCfg?.park_pose)) return "at the park pose";
  if (!target) return "at a fixed pose";
  return `at x ${fmtNum(target.x, 1)}, y ${fmtNum(target.y, 1)}, z ${fmtNum(target.z, 1)} cm; `
    + `α ${fmtNum(target.alpha, 1)}°, β ${fmtNum(target.beta, 1)}°, γ ${fmtNum(target.gamma, 1)}°`;
}

/**
 * The phase in words: "to the start pose, 11 s left".
 * ctx: {t: trajectory time (s, negative before running), duration: the trajectory's (s),
 *       homingS: the homing move's duration estimated from the check (s) or null,
 *       name: trajectory name, cause: the halt cause in operator words,
 *       motion: the frame's `motion` (label, target, seconds_left, stream) or null,
 *       motionCfg: /api/config's `motion` (neutral_pose, park_pose, stream_timeout_ms)}
 */
export function phaseWords(state, ctx = {}) {
  const t = typeof ctx.t === "number" && Number.isFinite(ctx.t) ? ctx.t : null;
  switch (state) {
    case "idle": return "valves closed, ready for a run";
    case "initial_test": {
      if (t == null) return "platform at rest: measuring the gyro bias";
      const untilMotion = -t;
      const homing = ctx.homingS;
      const left = homing != null ? fmtLeft(untilMotion - homing) : "";
      if (left) return `at rest, measuring the gyro bias, ${left}; homing next`;
      if (homing != null) return "at rest, measuring the gyro bias; homing next";
      return `at rest, measuring the gyro bias; motion in about ${Math.ceil(untilMotion)} s`;
    }
    case "homing": return t == null ? "to the start pose" : `to the start pose, ${fmtLeft(-t)}`;
    case "running": {
      if (t == null) return "following the trajectory";
      const of = ctx.duration != null ? ` of ${fmtNum(ctx.duration, 1)} s` : "";
      const left = ctx.duration != null ? `, ${fmtLeft(ctx.duration - t)}` : "";
      return `${ctx.name ? `${ctx.name}: ` : ""}t = ${fmtNum(t, 1)} s${of}${left}`;
    }
    case "done": return "trajectory complete, valves closed";
    case "halted": return ctx.cause ? ctx.cause : "valves closed, latched: reset needed";
    case "parking":
    case "moving": {
      const m = ctx.motion;
      const words = m?.label || (state === "parking" ? "to the park pose" : "to the target pose");
      const left = Number.isFinite(m?.seconds_left) ? `, ${fmtLeft(m.seconds_left)}` : "";
      return `${words}${left}`;
    }
    case "parked": return "at the park pose, valves closed";
    case "holding": {
      if (!ctx.motion) return "closed loop at a fixed pose";
      const words = holdWords(ctx.motion.target, ctx.motionCfg);
      return words.startsWith("at the") ? `${words}, closed loop` : words;
    }
    case "streaming": {
      const s = ctx.motion?.stream;
      if (!s) return "following streamed targets";
      if (!s.source) return "waiting for the first target";
      const timeout = ctx.motionCfg?.stream_timeout_ms;
      const held = s.held ? `, HELD: no target for ${Number.isFinite(timeout) ? `${timeout} ms` : "the stream timeout"}` : "";
      return `${s.source}, ${fmtNum(s.rate_hz, 1)} Hz${held}`;
    }
    case "halting": return "HALT sent, waiting for the console to confirm";
    case "unknown": return "no data from the console";
    default: return "";
  }
}

/** A state name in words for messages ("initial test"). */
export function stateWords(state) {
  return String(state ?? "unknown").replace(/_/g, " ");
}
