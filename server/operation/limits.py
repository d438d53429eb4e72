"""What a request may ask of the machine: the checks of ``[limits]`` (control_core/config.py),
the refusal they raise, the gate that bounds the off-line checks computed at once, and the same
limits written into the OpenAPI schema.

Every refusal is a `Refusal`: an HTTP status, a message and one item per offending value
``{"message", "field", "index", "value", "limit", "unit"}``; server/app.py turns it into the
console's one error shape. A refusal changes nothing.
"""
from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np

from control_core.config import Config
from control_core.control.laws import parameter_ranges, parameter_violations
from control_core.errors import ControlCoreError
from control_core.model.hydraulics import load_margins
from control_core.model.kinematics import Geometry
from control_core.model.pose import POSE_FIELDS, POSE_UNITS
from control_core.model.statics import Payload, StaticsModel, static_forces
from control_core.planning.trajectory import (MAX_ABS_ANGLE_DEG, MAX_ABS_POSITION_CM, NAME_PATTERN, Trajectory)

#: Retry-After of a 429 (the off-line checks in progress), s.
CHECK_RETRY_AFTER_S = 2


def item(message: str, field: str | None = None, value: Any = None, limit: Any = None, unit: str | None = None,
         index: int | None = None, **extra: Any) -> dict:
    """One error item of the console's error shape."""
    return {"message": message, "field": field, "index": index, "value": value, "limit": limit, "unit": unit,
            **extra}


class Refusal(Exception):
    """A request refused: ``status`` (4xx), a message, its items, optional headers."""

    def __init__(self, status: int, message: str, errors: list[dict] | None = None,
                 headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status = status
        self.message = message
        self.errors = errors if errors else [item(message)]
        self.headers = headers


def _refuse(items: list[dict], status: int = 422) -> None:
    if items:
        message = items[0]["message"] if len(items) == 1 else "; ".join(i["message"] for i in items)
        raise Refusal(status, message, items)


# --- payload ----------------------------------------------------------------------------------

def payload_items(cfg: Config, masses: list[dict]) -> list[dict]:
    """Items for every payload value outside ``[limits.payload]``: count, weights (finite, > 0),
    the total against the rated load, positions (finite, within the envelope around the top
    plate). masses: [{"weight_kgf", "position_cm"}] already of the right types."""
    lim = cfg.limits.payload
    out = []
    if len(masses) > lim.max_masses:
        out.append(item(f"masses: {len(masses)} point masses, more than the limit of {lim.max_masses}",
                        "masses", len(masses), lim.max_masses, "count"))
        return out
    total = 0.0
    for k, m in enumerate(masses):
        w = float(m["weight_kgf"])
        where = f"masses.{k}.weight_kgf"
        if not (math.isfinite(w) and w > 0):
            out.append(item(f"{where}: the weight must be a finite number > 0 kgf, got {w!r}", where, _json(w), 0.0,
                            "kgf", k))
        elif w > lim.rated_load_kgf:
            out.append(item(f"{where}: {w:g} kgf is more than the rated load of {lim.rated_load_kgf:g} kgf", where, w,
                            lim.rated_load_kgf, "kgf", k))
        else:
            total += w
        x, y, z = (float(v) for v in m["position_cm"])
        where = f"masses.{k}.position_cm"
        if not all(math.isfinite(v) for v in (x, y, z)):
            out.append(item(f"{where}: the position must be 3 finite numbers in cm", where,
                            [_json(v) for v in (x, y, z)], None, "cm", k))
            continue
        r = math.hypot(x, y)
        if r > lim.envelope_radius_cm:
            out.append(item(f"{where}: the mass is {r:.4g} cm from the platform's axis, outside the envelope of "
                            f"radius {lim.envelope_radius_cm:g} cm around the top plate", where, [x, y, z],
                            lim.envelope_radius_cm, "cm", k))
        if not lim.envelope_z_min_cm <= z <= lim.envelope_z_max_cm:
            bound = lim.envelope_z_min_cm if z < lim.envelope_z_min_cm else lim.envelope_z_max_cm
            out.append(item(f"{where}: z = {z:g} cm in {{P}} is outside the envelope's "
                            f"[{lim.envelope_z_min_cm:g}, {lim.envelope_z_max_cm:g}] cm (the top plate is z = 0)",
                            where, [x, y, z], bound, "cm", k))
    if not out and total > lim.rated_load_kgf:
        out.append(item(f"masses: the total payload {total:g} kgf is more than the rated load of "
                        f"{lim.rated_load_kgf:g} kgf", "masses", total, lim.rated_load_kgf, "kgf"))
    return out


def check_payload(cfg: Config, masses: list[dict]) -> None:
    """Refusal 422 for a payload outside ``[limits.payload]`` (see `payload_items`)."""
    _refuse(payload_items(cfg, masses))


def check_payload_at_pose(cfg: Config, geom: Geometry, payload: Payload, pose: np.ndarray | None) -> None:
    """Refusal 422 when the payload leaves a link without push or pull margin (p_s·a_1 + f <= 0
    or p_s·a_2 − f <= 0 kgf, the radicands of (43)/(44)) at ``pose`` (cm, rad), or when the statics
    cannot be solved there. pose None (not known): nothing to check."""
    if pose is None or not np.all(np.isfinite(pose)):
        return
    where = (f"at the current pose [{pose[0]:.2f}, {pose[1]:.2f}, {pose[2]:.2f}] cm, "
             f"[{math.degrees(pose[3]):.2f}, {math.degrees(pose[4]):.2f}, {math.degrees(pose[5]):.2f}] deg")
    try:
        f = static_forces(StaticsModel.build(cfg, geom, payload), pose).f_p
    except ControlCoreError as exc:
        _refuse([item(f"masses: {where} the statics cannot be solved with this payload ({exc})", "masses")])
        return
    push, pull = load_margins(f, cfg.actuator)
    items = []
    for i in range(6):
        if not push[i] > 0:
            items.append(item(f"masses: {where} link {i + 1} could not push its load: push margin "
                              f"p_s·a_1 + f = {push[i]:.2f} kgf", "masses", float(push[i]), 0.0, "kgf", link=i + 1))
        if not pull[i] > 0:
            items.append(item(f"masses: {where} link {i + 1} could not pull its load: pull margin "
                              f"p_s·a_2 − f = {pull[i]:.2f} kgf", "masses", float(pull[i]), 0.0, "kgf", link=i + 1))
    _refuse(items)


# --- controller parameters and thresholds -----------------------------------------------------

def check_run_parameters(cfg: Config, gain: float | None, tau: float | None) -> None:
    """Refusal 422 for a constant gain outside [gain_min_k_star, gain_max_k_star]·k* (V/cm) or a
    τ outside [tau_min_s, tau_max_s] (s), whichever controller they are given with (the schema
    states both ranges; a value outside is refused, not ignored). The limits are the core's own
    (control_core.control.laws.parameter_violations): the loop checks every controller it builds
    (a run's, a stream's, a mode's) with the same definition; this check answers with the items
    before anything is sent to the loop. Runs, streams and modes call it alike."""
    _refuse(parameter_items(parameter_violations(cfg, gain, tau)))


def parameter_items(violations: list[dict]) -> list[dict]:
    """The console's error items of controller-limit violations
    (control_core.control.laws.parameter_violations, ParameterLimitError.items)."""
    return [item(i["message"], i["field"], i["value"], i["limit"], i["unit"]) for i in violations]


def check_thresholds(cfg: Config, cond_halt: float | None, cond_rate_warn: float | None) -> None:
    """Refusal 422 for a threshold outside ``[limits.thresholds]``."""
    lim = cfg.limits.thresholds
    items = []
    for name, value, lo, hi, unit in (("cond_halt", cond_halt, lim.cond_halt_min, lim.cond_halt_max, "dimensionless"),
                                      ("cond_rate_warn", cond_rate_warn, lim.cond_rate_warn_min,
                                       lim.cond_rate_warn_max, "1/s")):
        if value is None:
            continue
        if not lo <= value <= hi:
            u = "" if unit == "dimensionless" else f" {unit}"
            items.append(item(f"{name}: {value:g}{u} is outside [{lo:g}, {hi:g}]{u}", name, value,
                              lo if value < lo else hi, unit))
    _refuse(items)


def first_time_above(times: np.ndarray, cond: np.ndarray, threshold: float, t_from: float) -> float | None:
    """The first trajectory time >= t_from (s) at which cond(D) exceeds threshold, or None."""
    later = times >= t_from
    over = later & ~(cond <= threshold)
    if not over.any():
        return None
    return float(times[int(np.argmax(over))])


# --- the off-line check's cost ----------------------------------------------------------------

def check_poses(cfg: Config, traj: Trajectory, dt: float) -> None:
    """Refusal 422 when an off-line check of traj at dt (s) would evaluate more than
    ``check_max_poses`` poses (duration / dt + 1), or dt is below ``check_dt_min_s``."""
    lim = cfg.limits.trajectory
    if dt < lim.check_dt_min_s:
        _refuse([item(f"dt: {dt:g} s is below the smallest check step of {lim.check_dt_min_s:g} s", "dt", dt,
                      lim.check_dt_min_s, "s")])
    poses = math.floor(traj.duration / dt + 1e-9) + 2
    if poses > lim.check_max_poses:
        _refuse([item(f"dt: {dt:g} s over the trajectory's {traj.duration:g} s gives {poses - 1} poses to check, "
                      f"more than the limit of {lim.check_max_poses} (use a larger dt or a shorter trajectory)",
                      "dt", dt, round(traj.duration / (lim.check_max_poses - 1), 9), "s")])


class CheckGate:
    """At most ``total`` off-line checks at once, of which at most ``public`` for the endpoint
    that needs no token. Beyond: Refusal 429 with Retry-After. Use as ``with gate.slot(public)``."""

    def __init__(self, total: int, public: int):
        self._total = threading.BoundedSemaphore(total)
        self._public = threading.BoundedSemaphore(public)
        self.total, self.public = total, public

    def slot(self, public: bool = False) -> "_Slot":
        return _Slot(self, public)


class _Slot:
    def __init__(self, gate: CheckGate, public: bool):
        self.gate, self.public = gate, public
        self._held: list[threading.BoundedSemaphore] = []

    def __enter__(self) -> "_Slot":
        sems = ([self.gate._public] if self.public else []) + [self.gate._total]
        for sem in sems:
            if not sem.acquire(blocking=False):
                self.__exit__(None, None, None)
                which = (f"{self.gate.public} for POST /api/safety/check" if self.public and sem is self.gate._public
                         else f"{self.gate.total}")
                raise Refusal(429, f"too many off-line safety checks at once (at most {which}): retry in "
                                   f"{CHECK_RETRY_AFTER_S} s", [item(
                                       f"too many off-line safety checks at once (at most {which})", None,
                                       None, int(which.split()[0]), "count")],
                              headers={"Retry-After": str(CHECK_RETRY_AFTER_S)})
            self._held.append(sem)
        return self

    def __exit__(self, *exc) -> None:
        while self._held:
            self._held.pop().release()


# --- the stored form of a check ---------------------------------------------------------------

def compact_report(report: dict, document_samples: int) -> dict:
    """The report as stored with a trajectory: its `samples` thinned to at most
    document_samples + 2 (evenly spaced, the first, the last and the one at t_cond_max kept),
    besides the sample at each listed violation's worst time, so the stored form grows with the
    document and its violations, not with its duration. Violations (at most 100) and the summary
    are kept whole; POST /api/safety/check gives every sample."""
    samples = report.get("samples") or []
    keep = max(2, document_samples + 2)
    if len(samples) <= keep:
        return report
    idx = set(np.round(np.linspace(0, len(samples) - 1, keep - 1)).astype(int).tolist())
    t_max = report.get("t_cond_max")
    if t_max is not None:
        idx.add(min(range(len(samples)), key=lambda k: abs(samples[k]["t"] - t_max)))
    times = np.array([sm["t"] for sm in samples])
    for v in report.get("violations") or []:
        if isinstance(v.get("t"), (int, float)):
            idx.add(int(np.clip(np.searchsorted(times, v["t"]), 0, len(samples) - 1)))
    return {**report, "samples": [samples[k] for k in sorted(idx)]}


# --- the same limits in the OpenAPI schema ----------------------------------------------------

def _prop(schema: dict, model: str, field: str) -> dict | None:
    props = schema.get("components", {}).get("schemas", {}).get(model, {}).get("properties", {})
    return props.get(field)


def _number_schema(prop: dict) -> dict:
    """The numeric branch of a property (itself, or its anyOf member of type number)."""
    for branch in prop.get("anyOf", []):
        if branch.get("type") in ("number", "integer"):
            return branch
    return prop


def _bound(schema: dict, model: str, field: str, lo: float | None = None, hi: float | None = None,
           note: str | None = None) -> None:
    prop = _prop(schema, model, field)
    if prop is None:
        return
    target = _number_schema(prop)
    if lo is not None:
        target["minimum"] = lo
        target.pop("exclusiveMinimum", None)
    if hi is not None:
        target["maximum"] = hi
        target.pop("exclusiveMaximum", None)
    if note and note not in prop.get("description", ""):
        prop["description"] = f"{prop.get('description', '')}; {note}"


def apply_limits(schema: dict, cfg: Config) -> dict:
    """Write ``[limits]`` into the OpenAPI schema (minimum/maximum, minItems/maxItems, maxLength,
    pattern): the bounds the server enforces, so that a client (or a fuzzer) reads them there."""
    pay, th, tr = cfg.limits.payload, cfg.limits.thresholds, cfg.limits.trajectory
    _bound(schema, "PayloadMass", "weight_kgf", None, pay.rated_load_kgf,
           f"at most the rated load {pay.rated_load_kgf:g} kgf (also the total of all masses)")
    pos = _prop(schema, "PayloadMass", "position_cm")
    if pos is not None:
        reach = max(pay.envelope_radius_cm, abs(pay.envelope_z_min_cm), pay.envelope_z_max_cm)
        pos.setdefault("items", {}).update({"type": "number", "minimum": -reach, "maximum": reach})
        pos["description"] = (f"{pos.get('description', '')}; within the envelope: sqrt(x² + y²) <= "
                              f"{pay.envelope_radius_cm:g} cm, {pay.envelope_z_min_cm:g} <= z <= "
                              f"{pay.envelope_z_max_cm:g} cm")
    masses = _prop(schema, "PayloadDocument", "masses")
    if masses is not None:
        masses["maxItems"] = pay.max_masses
    for model in ("RunRequest", "StreamStartRequest"):   # the controller limits of the core, as they are there
        for r in parameter_ranges(cfg).values():
            _bound(schema, model, r.field, round(r.lo, 12), round(r.hi, 12), r.stated)
    _bound(schema, "ThresholdsUpdate", "cond_halt", th.cond_halt_min, th.cond_halt_max)
    _bound(schema, "ThresholdsUpdate", "cond_rate_warn", th.cond_rate_warn_min, th.cond_rate_warn_max)
    _bound(schema, "SafetyCheckRequest", "dt", tr.check_dt_min_s, 1.0,
           f"duration / dt + 1 at most {tr.check_max_poses} poses")
    _bound(schema, "SafetyCheckRequest", "cond_halt", th.cond_halt_min, th.cond_halt_max)
    samples = _prop(schema, "TrajectoryDocument", "samples")
    if samples is not None:
        samples["minItems"] = 2
        samples["maxItems"] = tr.max_samples
    name = _prop(schema, "TrajectoryDocument", "name")
    if name is not None:
        name.update({"minLength": 1, "maxLength": tr.max_name_chars, "pattern": NAME_PATTERN})
    _bound(schema, "TrajectorySample", "t", 0.0, tr.max_duration_s)
    for f in POSE_FIELDS:   # beta (pitch) is bounded apart: strictly within ±90°, below
        if POSE_UNITS[f] == "cm":
            _bound(schema, "TrajectorySample", f, -MAX_ABS_POSITION_CM, MAX_ABS_POSITION_CM)
        elif f != "beta":
            _bound(schema, "TrajectorySample", f, -MAX_ABS_ANGLE_DEG, MAX_ABS_ANGLE_DEG)
    beta = _prop(schema, "TrajectorySample", "beta")
    if beta is not None:
        beta.update({"exclusiveMinimum": -90.0, "exclusiveMaximum": 90.0})
    for path in schema.get("paths", {}).values():
        for op in path.values():
            for param in op.get("parameters", []) if isinstance(op, dict) else []:
                if param.get("name") == "name" and param.get("in") == "query":
                    target = param.setdefault("schema", {})
                    for branch in target.get("anyOf", [target]):
                        if branch.get("type") == "string":
                            branch.update({"minLength": 1, "maxLength": tr.max_name_chars, "pattern": NAME_PATTERN})
    return schema


def _json(v: float) -> float | None:
    return v if math.isfinite(v) else None
