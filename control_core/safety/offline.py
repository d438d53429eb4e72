"""The off-line safety check of a trajectory (docs/API.md "Safety report").

Along every control period dt of the interpolated trajectory (:meth:`Trajectory.sampled`), all
poses at once (batched numpy):

- ``cond``: cond(D), the 2-norm condition number of the force matrix D of eq. (33), above the
  halt threshold (default ``cfg.safety.cond_halt``). A singular D (cond(D) infinite, or too large
  to solve, :data:`~control_core.model.statics.COND_SOLVE_LIMIT`) and a vertical link (the link frame
  (18) undefined: the on-line statics refuses such a pose) are ``cond`` violations too.
- ``length``: a link length l_i of eq. (7) outside [min_length_cm − tol, max_length_cm + tol],
  tol = ``cfg.links.length_tolerance_cm`` (the semantics of :func:`kinematics.check_lengths`).
- ``load_margin``: a push margin p_s·a_1 + f_P_ix or a pull margin p_s·a_2 − f_P_ix <= 0 kgf, the
  radicands of (43)/(44), with f_P_ix the static link force of eq. (31).
- ``speed``: the link speed the trajectory asks, |l_i(t_{k+1}) − l_i(t_k)| / (t_{k+1} − t_k) in
  cm/s, above what the valve delivers at ±u_max_v under the static load, eq. (43)/(44)
  (:func:`hydraulics.max_link_speeds`, the smaller of the two ends of the period) times
  ``cfg.safety.speed_margin``. Extension is compared with the push speed, retraction with the
  pull speed. The violation's time is the start of the control period.
- ``valve`` (a run with feedforward only, docs/SPEC.md section 21): the valve voltage the
  feedforward asks, |v_i| = sqrt(a_1³+a_2³)·|ṙ_i|/(c_w sqrt(margin)) = |k_i·τ·ṙ_i| (V), with ṙ_i
  the central differences of l_i at the control period (the run's own table) and the margin of
  the direction of ṙ_i, above ``u_max_v``: the law would saturate there on the reference alone.
  The violation's time is the sample's.

With a calibration in force (``link_model``, docs/SPEC.md section 12b) the same rules use its
values: the margins are p_s·a_1 + f − F_c and p_s·a_2 − f − F_c (its supply pressure, each
link's Coulomb friction), the valve's speeds are :meth:`LinkModel.max_speeds` (its push and pull
constants, the viscous friction, the valve range less the offset and the deadband), and the
feedforward's demand is the command whose deadband output is :meth:`LinkModel.spool_for_speed`,
u0 + v + d·sign(v).

Violations are collapsed: consecutive control periods violating the same kind on the same link
(and the same side: below/above the length range, push/pull margin) make ONE entry, reported at
its worst value (largest cond, deepest excursion, smallest margin, largest excess speed) with
``t_start`` and ``t_end`` of the run. At most :data:`MAX_VIOLATIONS` entries are listed (the
earliest runs); ``violation_count`` is the number of runs before that cap and
``violations_truncated`` how many were left out.

``samples`` holds every control period when there are at most :data:`MAX_REPORT_SAMPLES` of
them, else that many evenly spaced, always including the first, the last and the sample at
``t_cond_max``.

In :meth:`SafetyReport.to_dict`, numbers that are not finite (cond(D) of an exactly singular D,
forces where D cannot be solved) are ``null``, so the report is always valid JSON.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import Config
from ..errors import ControlCoreError
from ..model.hydraulics import load_margins, max_link_speeds
from ..model.geometry import COND_REFINE, VERTICAL_LINK_TOL, Geometry, StaticsModel, force_systems
from ..model.geometry import condition_numbers_fast as cond_2norm
from ..model.kinematics import inverse_kinematics_batch, length_range
from ..planning.generator import MotionLimits, generated_path
from ..model.statics import COND_SOLVE_LIMIT, Payload
from ..planning.reference import link_rates
from ..planning.trajectory import Trajectory

__all__ = [
    "MAX_REPORT_SAMPLES", "MAX_VIOLATIONS", "CHUNK", "COND_REFINE", "SPEED_SLACK_CM_S", "SafetyCheckError",
    "SafetyReport", "check_trajectory", "cond_2norm", "force_systems", "length_range", "margin_violation",
    "unreachable_sample", "target_length_report", "check_motion", "cond_along", "feedforward_demand",
]

#: Most entries of ``samples`` in a report.
MAX_REPORT_SAMPLES = 2000
#: Most entries of ``violations`` in a report (the earliest collapsed runs).
MAX_VIOLATIONS = 100
#: Poses evaluated per batch (bounds the memory of the (n, 6, 6) intermediates).
CHUNK = 8192
#: Slack on the speed comparison, cm/s: keeps rounding noise of a held pose from counting.
SPEED_SLACK_CM_S = 1e-9


def margin_violation(margins: np.ndarray) -> tuple[int, ...] | None:
    """The index of the first load margin <= 0 kgf (or NaN) in `margins`, None when every one is
    positive: the ``load_margin`` rule (a margin must be > 0 kgf) as the on-line rule applies it
    to one pose's (6, 2) push/pull margins; the off-line check masks the same ``<= 0``."""
    bad = ~(np.asarray(margins) > 0)
    if not bad.any():
        return None
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), bad.shape))


class SafetyCheckError(ControlCoreError):
    """An invalid parameter of the check itself (dt, cond_halt)."""


def _evaluate(model: StaticsModel, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lengths (n, 6) cm, cond(D) (n,), static forces f_P = D⁻¹p (n, 6) kgf, eq. (31) (NaN where D
    cannot be solved or a link is vertical) and the vertical-link mask (n, 6), for poses (n, 6)."""
    lengths, D, p, h = force_systems(model, poses)
    vertical = h < VERTICAL_LINK_TOL
    cond = cond_2norm(D)
    solvable = (cond < COND_SOLVE_LIMIT) & ~vertical.any(axis=1)
    if solvable.all():
        forces = np.linalg.solve(D, p[..., None])[..., 0]
    else:
        forces = np.full((poses.shape[0], 6), np.nan)
        if solvable.any():
            forces[solvable] = np.linalg.solve(D[solvable], p[solvable][..., None])[..., 0]
    return lengths, cond, forces, vertical


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (inclusive) indices of the runs of True in a 1-D mask."""
    d = np.diff(mask.astype(np.int8), prepend=0, append=0)
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass(frozen=True)
class SafetyReport:
    """Result of :func:`check_trajectory` (docs/API.md "Safety report").

    ok : True when there is no violation. cond_halt : the threshold used. cond_max : the largest
    cond(D) along the trajectory, at t_cond_max (s). samples : tuple of dicts {"t": s, "cond",
    "lengths": [6 × cm], "forces": [6 × kgf, static f_P_ix, negative in compression]}.
    violations : tuple of dicts {"t": s, "kind", "link": 1-6 or None, "value", "limit",
    "t_start": s, "t_end": s, "detail": str}; value and limit in the kind's unit (cond:
    dimensionless; length: cm; load_margin: kgf; speed: cm/s). dt : control period checked, s.
    checked_periods : number of poses checked. violation_count, violations_truncated : see the
    module docstring. summary : extremes along the trajectory (lengths, margins, speeds).
    """

    ok: bool
    cond_halt: float
    cond_max: float
    t_cond_max: float
    samples: tuple[dict, ...]
    violations: tuple[dict, ...]
    dt: float = 0.01
    duration: float = 0.0
    checked_periods: int = 0
    violation_count: int = 0
    violations_truncated: int = 0
    trajectory: str = ""
    payload_kgf: float = 0.0
    summary: dict = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The safety report of docs/API.md as a JSON-safe dict (non-finite numbers become null),
        with the extra fields dt, duration, checked_periods, violation_count,
        violations_truncated, trajectory, payload_kgf and summary."""
        samples = []
        for s in self.samples:
            samples.append({
                "t": s["t"], "cond": _finite_or_none(s["cond"]), "lengths": list(s["lengths"]),
                "forces": [_finite_or_none(f) for f in s["forces"]]})
        violations = []
        for v in self.violations:
            violations.append({**v, "value": _finite_or_none(v["value"]), "limit": _finite_or_none(v["limit"])})
        return {
            "ok": self.ok, "cond_halt": self.cond_halt, "cond_max": _finite_or_none(self.cond_max),
            "t_cond_max": self.t_cond_max, "samples": samples, "violations": violations,
            "dt": self.dt, "duration": self.duration, "checked_periods": self.checked_periods,
            "violation_count": self.violation_count, "violations_truncated": self.violations_truncated,
            "trajectory": self.trajectory, "payload_kgf": self.payload_kgf,
            "summary": {k: (_finite_or_none(v) if isinstance(v, float) else v) for k, v in self.summary.items()},
        }


@dataclass
class _Category:
    """One kind of violation on one link and side, over the checked periods."""

    kind: str
    link: int | None
    mask: np.ndarray            # (K,) bool, violated
    value: np.ndarray           # (K,) reported value
    limit: np.ndarray | float   # (K,) or one reported limit
    sign: float                 # +1: larger value − limit is worse; −1: smaller is worse
    t_start: np.ndarray         # (K,) start time of each period, s
    t_end: np.ndarray           # (K,) end time of each period, s
    detail: str

    def limit_at(self, k: int) -> float:
        return float(self.limit[k]) if isinstance(self.limit, np.ndarray) else float(self.limit)


def _collapse(categories: list[_Category]) -> tuple[list[dict], int]:
    """Collapse each category's runs of consecutive violations into one entry at its worst value.
    Returns (the earliest MAX_VIOLATIONS entries sorted by t_start, total number of runs)."""
    entries = []
    total = 0
    for c in categories:
        starts, ends = _runs(c.mask)
        total += starts.shape[0]
        for s, e in zip(starts[:MAX_VIOLATIONS], ends[:MAX_VIOLATIONS]):
            limit = c.limit[s:e + 1] if isinstance(c.limit, np.ndarray) else c.limit
            with np.errstate(invalid="ignore"):
                severity = c.sign * (c.value[s:e + 1] - limit)
            w = int(s + np.argmax(np.where(np.isnan(severity), -np.inf, severity)))
            entries.append({
                "t": float(c.t_start[w]), "kind": c.kind, "link": c.link,
                "value": float(c.value[w]), "limit": c.limit_at(w),
                "t_start": float(c.t_start[s]), "t_end": float(c.t_end[e]), "detail": c.detail})
    entries.sort(key=lambda v: (v["t_start"], v["kind"], v["link"] or 0))
    return entries[:MAX_VIOLATIONS], total


def _sample_indices(m: int, i_cond_max: int) -> np.ndarray:
    if m <= MAX_REPORT_SAMPLES:
        return np.arange(m)
    even = np.round(np.linspace(0, m - 1, MAX_REPORT_SAMPLES - 1)).astype(np.int64)
    return np.unique(np.append(even, i_cond_max))


def check_trajectory(cfg: Config, geom: Geometry, traj: Trajectory, payload: Payload | None,
                     dt: float = 0.01, cond_halt: float | None = None, feedforward: bool = False,
                     link_model=None) -> SafetyReport:
    """The off-line safety check of a trajectory with a payload, at every control period dt (s).

    cond(D) (33) against cond_halt (default cfg.safety.cond_halt), link lengths (7) against
    their range ± tolerance, load margins of (43)/(44), link speeds against the valves at
    ±u_max_v (see the module docstring for each rule, how violations are collapsed and capped,
    and how samples are chosen); with ``feedforward`` the valve demand of the fed-forward link
    speeds against ±u_max_v too. payload None is the bare platform. ``link_model``: the
    calibration in force (None: Table 1). Returns a SafetyReport.
    Raises SafetyCheckError for dt not finite > 0 or cond_halt not finite > 1, and ValueError
    when dt gives more than trajectory.MAX_PERIODS control periods.
    """
    dt, halt = _check_parameters(dt, cfg.safety.cond_halt if cond_halt is None else cond_halt, cond_halt)
    payload = payload if payload is not None else Payload()
    times, poses = traj.sampled(dt)
    ev = _evaluate_all(StaticsModel.build(cfg, geom, payload), poses)
    push, pull = load_margins(ev.forces, cfg.actuator) if link_model is None else link_model.margins(ev.forces)
    abs_speed, cap, too_fast = _speed_limits(cfg, times, ev.lengths, ev.forces, link_model)
    cats = _cond_categories(ev.cond, halt, times) + _link_categories(
        cfg, times, ev, halt, push, pull, abs_speed, cap, too_fast, link_model is not None)
    if feedforward:
        cats += _valve_categories(cfg, times, ev.lengths, push, pull, ev.forces, link_model)
    violations, total = _collapse(cats)

    i_max = int(np.argmax(ev.cond))
    singular = ~(ev.cond < COND_SOLVE_LIMIT)
    return SafetyReport(
        ok=total == 0, cond_halt=halt, cond_max=float(ev.cond[i_max]), t_cond_max=float(times[i_max]),
        samples=_report_samples(times, ev, i_max), violations=tuple(violations), dt=dt, duration=traj.duration,
        checked_periods=times.shape[0], violation_count=total, violations_truncated=total - len(violations),
        trajectory=traj.name, payload_kgf=payload.weight,
        summary=_summary(times, ev.lengths, push, pull, abs_speed, cap, singular))


def _check_parameters(dt, halt, asked) -> tuple[float, float]:
    """(dt, cond_halt) as floats; SafetyCheckError naming the bad one."""
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise SafetyCheckError(f"dt must be a finite control period > 0 s, got {dt!r}")
    halt = float(halt)
    if not (math.isfinite(halt) and halt > 1):
        raise SafetyCheckError(f"cond_halt must be a finite number > 1 (cond(D) >= 1 always), got {asked!r}")
    return dt, halt


@dataclass(frozen=True)
class _Evaluation:
    """The statics at every checked period: lengths (m, 6) cm, cond (m,), forces (m, 6) kgf,
    vertical (m, 6) bool."""

    lengths: np.ndarray
    cond: np.ndarray
    forces: np.ndarray
    vertical: np.ndarray


def _evaluate_all(model: StaticsModel, poses: np.ndarray) -> _Evaluation:
    """:func:`_evaluate` over all poses, CHUNK at a time (bounded memory)."""
    m = poses.shape[0]
    lengths = np.empty((m, 6))
    cond = np.empty(m)
    forces = np.empty((m, 6))
    vertical = np.empty((m, 6), dtype=bool)
    for s in range(0, m, CHUNK):
        lengths[s:s + CHUNK], cond[s:s + CHUNK], forces[s:s + CHUNK], vertical[s:s + CHUNK] = \
            _evaluate(model, poses[s:s + CHUNK])
    return _Evaluation(lengths, cond, forces, vertical)


def _speed_limits(cfg: Config, times: np.ndarray, lengths: np.ndarray, forces: np.ndarray,
                  link_model=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per control period (m−1, 6): |link speed| asked (cm/s), the valve's speed at ±u_max_v
    under the static load (the smaller of the period's two ends, × speed_margin, cm/s; with a
    calibration its model's), and whether the speed asked exceeds it."""
    if link_model is None:
        v_ext, v_ret = max_link_speeds(forces, cfg.actuator)
    else:
        with np.errstate(invalid="ignore"):
            v_ext, v_ret = link_model.max_speeds(np.nan_to_num(forces, nan=0.0))
        unsolved = np.isnan(forces)
        v_ext, v_ret = np.where(unsolved, np.nan, v_ext), np.where(unsolved, np.nan, v_ret)
    margin = cfg.safety.speed_margin
    with np.errstate(invalid="ignore"):
        speed = np.diff(lengths, axis=0) / np.diff(times)[:, None]
        cap_ext = np.minimum(v_ext[:-1], v_ext[1:]) * margin
        cap_ret = np.minimum(v_ret[:-1], v_ret[1:]) * margin
        cap = np.where(speed >= 0, cap_ext, cap_ret)
        too_fast = np.abs(speed) > cap + SPEED_SLACK_CM_S
    return np.abs(speed), cap, too_fast


def feedforward_demand(cfg: Config, times: np.ndarray, lengths: np.ndarray, push: np.ndarray,
                       pull: np.ndarray, forces: np.ndarray | None = None, link_model=None) -> np.ndarray:
    """|v| (m, 6), V: the valve voltage the feedforward asks at each sample for the link speeds
    of ``lengths`` (cm) at ``times`` (s), the inverse of (43)/(44) with the push (extending) or
    pull (retracting) margin in kgf (NaN where that margin is <= 0: a load_margin violation).
    With a calibration's ``link_model`` and the static ``forces`` (kgf): |u0 + v + d·sign(v)|, v
    its :meth:`~LinkModel.spool_for_speed` (NaN where the speed is out of reach)."""
    act = cfg.actuator
    rdot = link_rates(lengths, times)
    if link_model is not None:
        with np.errstate(invalid="ignore"):
            v = link_model.spool_for_speed(rdot, np.nan_to_num(forces, nan=0.0))
            u = np.abs(link_model.null_offset_v + v + link_model.deadband_v * np.sign(v))
        return np.where(np.isnan(forces), np.nan, u)
    margin = np.where(rdot >= 0, push, pull)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(margin > 0, act.area_factor * np.abs(rdot) / (act.c_w * np.sqrt(np.maximum(margin, 0))),
                        np.nan)


def _valve_categories(cfg: Config, times: np.ndarray, lengths: np.ndarray, push: np.ndarray,
                      pull: np.ndarray, forces: np.ndarray | None = None, link_model=None) -> list[_Category]:
    """The ``valve`` rule of a run with feedforward: |k·τ·ṙ| above u_max_v, one category per link."""
    demand = feedforward_demand(cfg, times, lengths, push, pull, forces, link_model)
    u_max = cfg.actuator.u_max_v
    with np.errstate(invalid="ignore"):
        over = demand > u_max
    return [_Category("valve", int(i) + 1, over[:, i], demand[:, i], u_max, 1.0, times, times,
                      f"link {i + 1} feedforward valve demand |k·τ·ṙ| above ±{u_max:g} V (it would saturate)")
            for i in np.flatnonzero(over.any(axis=0))]


def _cond_categories(cond: np.ndarray, halt: float, times: np.ndarray) -> list[_Category]:
    """The ``cond`` rule over the whole platform (no link): cond(D) above the halt threshold."""
    if not (cond > halt).any():
        return []
    singular = ~(cond < COND_SOLVE_LIMIT)
    return [_Category("cond", None, cond > halt, cond, halt, 1.0, times, times,
                      f"cond(D) above the halt threshold {halt:g}"
                      + ("; D singular where cond is null" if singular.any() else ""))]


def _link_categories(cfg: Config, times: np.ndarray, ev: _Evaluation, halt: float, push: np.ndarray,
                     pull: np.ndarray, abs_speed: np.ndarray, cap: np.ndarray,
                     too_fast: np.ndarray, calibrated: bool = False) -> list[_Category]:
    """The per-link rules (vertical link, length range, load margins, speed), one category per
    rule, side and link that is violated somewhere."""
    links, act = cfg.links, cfg.actuator
    lo, hi = length_range(links)
    lengths = ev.lengths
    with np.errstate(invalid="ignore"):
        below, above = lengths < lo, lengths > hi
        no_push, no_pull = push <= 0, pull <= 0
    speed_detail = (f"speed above what the valve delivers at ±{act.u_max_v:g} V"
                    f" (× speed_margin {cfg.safety.speed_margin:g})")
    ts, te = times[:-1], times[1:]
    friction = " − F_c (calibrated)" if calibrated else ""
    checks = [
        (ev.vertical, "cond", np.full(times.shape[0], np.inf), halt, 1.0, times, times,
         "vertical: its frame (18) is undefined, the statics cannot be solved"),
        (below, "length", lengths, lo, -1.0, times, times, f"shorter than {links.min_length_cm} cm − tolerance"),
        (above, "length", lengths, hi, 1.0, times, times, f"longer than {links.max_length_cm} cm + tolerance"),
        (no_push, "load_margin", push, 0.0, -1.0, times, times,
         f"cannot push its load: p_s·a_1 + f_P{friction} <= 0 kgf"),
        (no_pull, "load_margin", pull, 0.0, -1.0, times, times,
         f"cannot pull its load: p_s·a_2 − f_P{friction} <= 0 kgf"),
        (too_fast, "speed", abs_speed, cap, 1.0, ts, te, speed_detail),
    ]
    cats = []
    for mask, kind, value, limit, sign, t0, t1, detail in checks:
        for i in np.flatnonzero(mask.any(axis=0)):
            v = value if value.ndim == 1 else value[:, i]
            lim = limit[:, i] if isinstance(limit, np.ndarray) else limit
            cats.append(_Category(kind, int(i) + 1, mask[:, i], v, lim, sign, t0, t1, f"link {i + 1} {detail}"))
    return cats


def _report_samples(times: np.ndarray, ev: _Evaluation, i_cond_max: int) -> tuple[dict, ...]:
    """The report's samples (see the module docstring for which)."""
    idx = _sample_indices(times.shape[0], i_cond_max)
    return tuple(
        {"t": t, "cond": c, "lengths": l, "forces": f}
        for t, c, l, f in zip(times[idx].tolist(), ev.cond[idx].tolist(), ev.lengths[idx].tolist(),
                              ev.forces[idx].tolist()))


def _summary(times: np.ndarray, lengths: np.ndarray, push: np.ndarray, pull: np.ndarray,
             abs_speed: np.ndarray, cap: np.ndarray, singular: np.ndarray) -> dict:
    """Extremes along the trajectory, each with its link (1-6) and time (s)."""
    def at(a: np.ndarray, arg) -> tuple[float, int, float]:
        k, i = np.unravel_index(int(arg), a.shape)
        return float(a[k, i]), int(i) + 1, float(times[k])

    out: dict[str, Any] = {}
    out["length_min_cm"], out["length_min_link"], out["length_min_t"] = at(lengths, np.argmin(lengths))
    out["length_max_cm"], out["length_max_link"], out["length_max_t"] = at(lengths, np.argmax(lengths))
    if (~singular).any():
        push_ok = np.where(singular[:, None], np.inf, push)
        pull_ok = np.where(singular[:, None], np.inf, pull)
        out["push_margin_min_kgf"], out["push_margin_min_link"], out["push_margin_min_t"] = \
            at(push_ok, np.argmin(push_ok))
        out["pull_margin_min_kgf"], out["pull_margin_min_link"], out["pull_margin_min_t"] = \
            at(pull_ok, np.argmin(pull_ok))
    if abs_speed.size:
        out["speed_max_cm_s"], out["speed_max_link"], out["speed_max_t"] = at(abs_speed, np.argmax(abs_speed))
        with np.errstate(divide="ignore", invalid="ignore"):
            use = np.where(abs_speed > SPEED_SLACK_CM_S, abs_speed / cap, 0.0)
        use = np.where(np.isnan(use), 0.0, use)
        out["speed_use_max"], out["speed_use_max_link"], out["speed_use_max_t"] = at(use, np.argmax(use))
    return out


def unreachable_sample(cfg: Config, geom: Geometry, traj: Trajectory) -> tuple[int, str] | None:
    """The first sample of `traj` whose pose is outside the workspace (a link length of (7)
    outside :func:`length_range`), as (sample index, what is wrong); None when all are reachable."""
    links = cfg.links
    lo, hi = length_range(links)
    lengths = inverse_kinematics_batch(geom, traj.poses)
    bad = (lengths < lo) | (lengths > hi)
    if not bad.any():
        return None
    k, i = (int(v) for v in np.argwhere(bad)[0])
    return k, (f"pose outside the workspace: link {i + 1} would be {lengths[k, i]:.3f} cm long, "
               f"outside [{links.min_length_cm}, {links.max_length_cm}] cm")


def target_length_report(cfg: Config, geom: Geometry, target: np.ndarray) -> dict | None:
    """The failing safety report (as a dict, docs/API.md) of a motion target (cm, rad) whose own
    link lengths of (7) are outside :func:`length_range`: one ``length`` violation per such link,
    at no time (there is no path); None when the target is reachable."""
    links = cfg.links
    lo, hi = length_range(links)
    lengths = inverse_kinematics_batch(geom, np.asarray(target, float)[None, :])[0]
    bad = np.flatnonzero((lengths < lo) | (lengths > hi))
    if not bad.size:
        return None
    violations = []
    for i in (int(k) for k in bad):
        limit = links.max_length_cm if lengths[i] > links.max_length_cm else links.min_length_cm
        violations.append({"t": None, "kind": "length", "link": i + 1, "value": float(lengths[i]),
                           "limit": float(limit), "unit": "cm"})
    return {"ok": False, "violation_count": len(violations), "violations": violations,
            "message": f"target outside the workspace: link {int(bad[0]) + 1} length "
                       f"{lengths[bad[0]]:.3f} cm, outside [{links.min_length_cm}, {links.max_length_cm}] cm"}


def check_motion(cfg: Config, geom: Geometry, start: np.ndarray, target: np.ndarray, speed_scale: float,
                 payload: Payload | None, dt: float, cond_halt: float | None = None, link_model=None) -> dict:
    """The off-line safety report (as a dict) of the path the jerk-limited generator takes from
    ``start`` to ``target`` (cm, rad) at ``speed_scale``, one pose per control period dt (s); for
    a target outside the length range, :func:`target_length_report`. The path starts where the
    platform is, measured: at an end stop its lengths may read up to the on-line sensor margin
    past the range (LVDT noise), so the check widens the range by that margin, as the loop's
    on-line rule does. MotionError for a target or speed_scale the generator refuses."""
    unreachable = target_length_report(cfg, geom, target)
    if unreachable is not None:
        return unreachable
    poses = generated_path(MotionLimits.from_config(cfg), dt, start, target, speed_scale)
    traj = Trajectory("move", np.arange(poses.shape[0]) * dt, poses)
    links = cfg.links
    widened = cfg.model_copy(update={"links": links.model_copy(update={
        "length_tolerance_cm": links.length_tolerance_cm + cfg.safety.sensor_range_margin_cm})})
    return check_trajectory(widened, geom, traj, payload, dt=dt, cond_halt=cond_halt, link_model=link_model).to_dict()


def cond_along(cfg: Config, geom: Geometry, traj: Trajectory, payload: Payload | None,
               dt: float) -> tuple[np.ndarray, np.ndarray]:
    """cond(D) of eq. (33) along `traj` at every control period dt (s), with `payload`:
    (times (m,) s, cond (m,)), CHUNK poses at a time. A pose with a vertical link (horizontal
    extent below :data:`~control_core.model.geometry.VERTICAL_LINK_TOL`, the statics undefined) counts
    as singular: cond infinite, as in the off-line ``cond`` rule."""
    model = StaticsModel.build(cfg, geom, payload if payload is not None else Payload())
    times, poses = traj.sampled(dt)
    cond = np.empty(times.shape[0])
    for s in range(0, times.shape[0], CHUNK):
        _, D, _, h = force_systems(model, poses[s:s + CHUNK])
        c = cond_2norm(D)
        c[(h < VERTICAL_LINK_TOL).any(axis=1)] = np.inf
        cond[s:s + CHUNK] = c
    return times, cond
