// The console's states (API.md) as the page shows them: the state word, what the phase means in
// words, which states move the platform, and which allow a new run. States the loop does not have
// yet (parking, parked, moving, holding, streaming) are handled by name so they show correctly
// the day they appear; an unknown name is shown as it is.

import { fmtLeft, fmtNum } from "./format.js";

export const STATE_LABELS = {
  idle: "IDLE", initial_test: "INITIAL TEST", homing: "HOMING", running: "RUNNING",
  done: "DONE", halted: "HALTED", parking: "PARKING", parked: "PARKED", moving: "MOVING",
  holding: "HOLDING", streaming: "STREAMING", halting: "HALTING…", unknown: "NO CONNECTION",
};

/** States in which the loop drives the valves (the platform may move). */
export const DRIVEN_STATES = new Set(["initial_test", "homing", "running", "parking", "moving", "holding", "streaming"]);
/** States of a run (a trajectory being executed). */
export const RUN_STATES = new Set(["initial_test", "homing", "running"]);
/** States from which a new run may start. */
export const RUNNABLE_STATES = new Set(["idle", "done", "parked"]);
/** States where a reference exists (the tracking errors mean something). */
export const TRACKING_STATES = new Set(["homing", "running", "moving", "holding", "streaming", "parking"]);

/**
 * The phase in words: "to the start pose, 11 s left".
 * ctx: {t: trajectory time (s, negative before running), duration: the trajectory's (s),
 *       homingS: the homing move's duration estimated from the check (s) or null,
 *       name: trajectory name, cause: the halt cause in operator words}
 */
export function phaseWords(state, ctx = {}) {
  const t = typeof ctx.t === "number" && Number.isFinite(ctx.t) ? ctx.t : null;
  switch (state) {
    case "idle": return "valves closed, ready for a run";
    case "initial_test": {
      if (t == null) return "platform at rest: measuring the gyro bias";
      const untilMotion = -t;
      const homing = ctx.homingS;
      if (homing != null) {
        return `at rest, measuring the gyro bias, ${fmtLeft(untilMotion - homing)}; homing next`;
      }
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
    case "parking": return "to the park pose";
    case "parked": return "at the park pose, valves closed";
    case "moving": return "to the target pose";
    case "holding": return "closed loop at a fixed pose";
    case "streaming": return "following streamed targets";
    case "halting": return "HALT sent, waiting for the console to confirm";
    case "unknown": return "no data from the console";
    default: return "";
  }
}

/** A state name in words for messages ("initial test"). */
export function stateWords(state) {
  return String(state ?? "unknown").replace(/_/g, " ");
}
