"""`stewart-console check FILE`: the off-line safety check of a trajectory file (docs/API.md, CLI).

FILE is a trajectory document, JSON (samples or preset) or CSV (control_core.planning.trajectory).
Options: ``--payload FILE`` (a payload document; default: the bare platform), ``--dt S`` (the
control period checked; default: the config's 1 / control.rate_hz, 0.01 s with Table 1),
``--cond-halt X`` (default: the config's safety.cond_halt), ``--json`` (print the safety report
of docs/API.md instead of the summary), ``--config FILE`` (default: config/platform.toml),
``--calibration FILE`` (a calibration document: the load margins and valve speeds of its link
model, docs/SPEC.md section 12b; default: Table 1).

Exit status: 0 when the trajectory passes, 1 when it has a violation, 2 when a file (trajectory,
payload or configuration) cannot be read or is invalid; the reason goes to stderr (and, with
``--json``, also to stdout as ``{"error", "index", "field"}``).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

EXIT_PASS, EXIT_FAIL, EXIT_INVALID = 0, 1, 2

_UNITS = {"cond": "", "length": "cm", "load_margin": "kgf", "speed": "cm/s", "valve": "V"}


def _finite_above(lower: float, what: str, why: str = ""):
    """An argparse type: a finite float > `lower`, refused with a message naming `what`."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number{what and ' of ' + what}: {text!r}") from None
        if not (math.isfinite(value) and value > lower):
            raise argparse.ArgumentTypeError(f"must be a finite number > {lower:g}{why}, got {text!r}")
        return value
    return parse


_positive_seconds = _finite_above(0.0, "seconds", " s")
_cond_threshold = _finite_above(1.0, "", " (cond(D) >= 1 always)")


def register(subparsers: Any) -> None:
    """Add the `check` subcommand."""
    p = subparsers.add_parser(
        "check", help="off-line safety check of a trajectory file (JSON or CSV)",
        description="Check a trajectory along every control period: cond(D), link lengths, load "
                    "margins and link speeds. Exit 0 when it passes, 1 when it fails, 2 for an "
                    "unreadable or invalid file.")
    p.add_argument("file", metavar="FILE", help="trajectory document: JSON samples, JSON preset or CSV")
    p.add_argument("--payload", metavar="FILE",
                   help='payload document {"masses": [{"weight_kgf", "position_cm"}]} (default: bare platform)')
    p.add_argument("--dt", metavar="S", type=_positive_seconds, default=None,
                   help="control period to check at, s (default: 1 / control.rate_hz of the config)")
    p.add_argument("--cond-halt", metavar="X", type=_cond_threshold, default=None,
                   help="halt threshold on cond(D) (default: safety.cond_halt of the config)")
    p.add_argument("--json", action="store_true", help="print the safety report (docs/API.md) as JSON")
    p.add_argument("--config", metavar="FILE", help="platform configuration TOML (default: config/platform.toml)")
    p.add_argument("--calibration", metavar="FILE",
                   help="calibration document: check with its link model (default: the nominal Table 1 values)")
    p.set_defaults(func=run)


def _invalid(args: argparse.Namespace, message: str, index: int | None = None, field: str | None = None) -> int:
    print(f"stewart-console check: {message}", file=sys.stderr)
    if args.json:
        print(json.dumps({"error": message, "index": index, "field": field}))
    return EXIT_INVALID


def run(args: argparse.Namespace) -> int:
    """Load the files, run control_core.safety.offline.check_trajectory, print, return the exit status."""
    from control_core.config import load_config
    from control_core.errors import ConfigError, PayloadError, TrajectoryError
    from control_core.model.kinematics import Geometry
    from control_core.safety.offline import check_trajectory
    from control_core.model.statics import Payload
    from control_core.planning.trajectory import load_file

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        return _invalid(args, str(exc))
    except OSError as exc:
        return _invalid(args, f"{args.config}: cannot read: {exc.strerror or exc}")
    try:
        traj = load_file(args.file)
    except TrajectoryError as exc:
        return _invalid(args, f"{args.file}: {exc}", exc.index, exc.field)
    except OSError as exc:
        return _invalid(args, f"{args.file}: cannot read: {exc.strerror or exc}")
    payload = Payload()
    if args.payload is not None:
        try:
            with open(args.payload, "rb") as fh:
                doc = json.loads(fh.read(1024 * 1024 + 1).decode("utf-8"))
            payload = Payload.from_document(doc)
        except OSError as exc:
            return _invalid(args, f"{args.payload}: cannot read: {exc.strerror or exc}")
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            return _invalid(args, f"{args.payload}: not a JSON payload document: {exc}")
        except PayloadError as exc:
            return _invalid(args, f"{args.payload}: {exc}")
    link_model = None
    if args.calibration is not None:
        from control_core.calibration.use import CalibrationFileError, read_document
        try:
            link_model = read_document(args.calibration, cfg.actuator).model(cfg.actuator)
        except CalibrationFileError as exc:
            return _invalid(args, str(exc))
    dt = args.dt if args.dt is not None else 1.0 / cfg.control.rate_hz
    geom = Geometry.from_config(cfg)
    try:
        report = check_trajectory(cfg, geom, traj, payload, dt=dt, cond_halt=args.cond_halt, link_model=link_model)
    except ValueError as exc:
        return _invalid(args, f"{args.file}: {exc}")
    if args.json:
        print(json.dumps(report.to_dict(), allow_nan=False))
    else:
        print(summary_text(report, cfg, payload))
    return EXIT_PASS if report.ok else EXIT_FAIL


def _fmt(value: float | None, digits: int = 4) -> str:
    if value is None or not math.isfinite(value):
        return "inf"
    return f"{value:.{digits}g}"


def summary_text(report: Any, cfg: Any, payload: Any) -> str:
    """A readable summary of a SafetyReport: extremes, then PASS or FAIL with each violation."""
    s = report.summary
    n_mass = len(payload.masses)
    lines = [
        f"{report.trajectory}: {report.duration:g} s, {report.checked_periods} control periods "
        f"(dt = {report.dt:g} s), payload {payload.weight:g} kgf in {n_mass} mass{'es' if n_mass != 1 else ''}",
        f"  cond(D)       max {_fmt(report.cond_max)} at t = {report.t_cond_max:.3f} s "
        f"(halt threshold {report.cond_halt:g})",
        f"  link lengths  {s['length_min_cm']:.4f} cm (link {s['length_min_link']}, t = {s['length_min_t']:.3f} s)"
        f" .. {s['length_max_cm']:.4f} cm (link {s['length_max_link']}, t = {s['length_max_t']:.3f} s);"
        f" range [{cfg.links.min_length_cm:g}, {cfg.links.max_length_cm:g}] ± {cfg.links.length_tolerance_cm:g} cm",
    ]
    if "push_margin_min_kgf" in s:
        lines.append(
            f"  load margins  push >= {s['push_margin_min_kgf']:.2f} kgf (link {s['push_margin_min_link']}, "
            f"t = {s['push_margin_min_t']:.3f} s), pull >= {s['pull_margin_min_kgf']:.2f} kgf "
            f"(link {s['pull_margin_min_link']}, t = {s['pull_margin_min_t']:.3f} s)")
    if "speed_max_cm_s" in s:
        use = s["speed_use_max"]
        use_text = f"{100 * use:.1f} %" if math.isfinite(use) else "more than"
        lines.append(
            f"  link speeds   max {s['speed_max_cm_s']:.3f} cm/s (link {s['speed_max_link']}, "
            f"t = {s['speed_max_t']:.3f} s); at most {use_text} of what the valves deliver at "
            f"±{cfg.actuator.u_max_v:g} V (link {s['speed_use_max_link']}, t = {s['speed_use_max_t']:.3f} s)")
    if report.ok:
        lines.append("PASS: no violation")
        return "\n".join(lines)
    lines.append(f"FAIL: {report.violation_count} violation{'s' if report.violation_count != 1 else ''} "
                 "(consecutive control periods of one kind and link count once, shown at their worst)")
    for v in report.violations:
        unit = _UNITS.get(v["kind"], "")
        link = f"link {v['link']}" if v["link"] is not None else "      "
        lines.append(
            f"  t = {v['t']:8.3f} s  {v['kind']:<11} {link}  value {_fmt(v['value'], 6)} {unit}  "
            f"limit {_fmt(v['limit'], 6)} {unit}  ({v['t_start']:.3f} .. {v['t_end']:.3f} s)  {v['detail']}")
    if report.violations_truncated:
        lines.append(f"  ... and {report.violations_truncated} more not listed")
    return "\n".join(lines)
