// The names the API uses (GET /api/config `vocabulary`: the console's states and their groups,
// run statuses, controllers, pose fields and their units), defined once in the control core.
// The page never spells these lists out: it adopts the server's at start, before anything that
// reads them is built. Until then every list is empty. The sets and arrays are exported once and
// filled in place, so a module that imported them sees the adopted names.

/** Every console state. */
export const STATES = new Set();
/** States of a run (a trajectory being executed). */
export const RUN_STATES = new Set();
/** States in which the loop drives the valves (a run or a motion: the platform may move). */
export const DRIVEN_STATES = new Set();
/** The operating modes outside runs in which the valves are driven. */
export const MODE_STATES = new Set();
/** States from which a new run, a park, an engage or a move may start. */
export const START_STATES = new Set();
/** States from which a stream may start. */
export const STREAM_START_STATES = new Set();
/** States where a reference exists (the tracking errors mean something). */
export const TRACKING_STATES = new Set();
/** Every status of a run in the history. */
export const RUN_STATUSES = new Set();
/** The controllers a run or a stream may use, in the server's order. */
export const CONTROLLERS = [];
/** The pose fields in order (x, y, z, then the Z-Y-X angles). */
export const POSE_KEYS = [];
/** The unit of each pose field (cm or deg). */
export const POSE_UNITS = {};

function fill(target, names) {
  if (target instanceof Set) {
    target.clear();
    for (const n of names ?? []) target.add(n);
  } else {
    target.splice(0, target.length, ...(names ?? []));
  }
}

/** Adopt GET /api/config's `vocabulary`. */
export function adoptVocabulary(v) {
  fill(STATES, v?.states);
  fill(RUN_STATES, v?.run_states);
  fill(DRIVEN_STATES, v?.active_states);
  fill(MODE_STATES, v?.motion_states);
  fill(START_STATES, v?.start_states);
  fill(STREAM_START_STATES, v?.stream_start_states);
  fill(TRACKING_STATES, v?.tracking_states);
  fill(RUN_STATUSES, v?.run_statuses);
  fill(CONTROLLERS, v?.controllers);
  fill(POSE_KEYS, v?.pose_fields);
  for (const k of Object.keys(POSE_UNITS)) delete POSE_UNITS[k];
  Object.assign(POSE_UNITS, v?.pose_units ?? {});
}

/** The pose fields of one unit ("cm": the position, "deg": the angles), in order. */
export function poseKeysIn(unit) {
  return POSE_KEYS.filter((k) => POSE_UNITS[k] === unit);
}

/** A pose field as the page writes it: the Greek letter of an angle, else its name. */
const LETTERS = { alpha: "α", beta: "β", gamma: "γ" };
export function poseLabel(key) {
  return LETTERS[key] ?? key;
}
