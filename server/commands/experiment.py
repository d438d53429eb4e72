"""`stewart-console experiment 1|2`: the paper's experiment in the simulator, both controllers."""
from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("experiment", help="run the paper's Experiment 1 or 2 in the simulator, both controllers")
    p.add_argument("number", type=int, choices=(1, 2), help="experiment number (paper eq. (48) or (51))")
    p.add_argument("--plant", choices=("ideal", "realistic", "calibrated"), default="realistic",
                   help="simulated plant fidelity (calibrated: the realistic plant with the model of --calibration)")
    p.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                   help="a calibration document: in force for the controllers (the calibrated computed-force "
                        "gain) and, with --plant calibrated, the simulated plant's model")
    p.add_argument("--nominal-gain", action="store_true",
                   help="with --calibration: the controllers stay nominal (only the plant is calibrated)")
    p.add_argument("--out", type=Path, default=Path("out"), help="output directory (report.json, logs, PNG figures)")
    p.add_argument("--config", type=Path, default=None, help="platform configuration TOML")
    p.add_argument("--seed", type=int, default=None, help="seed of the realistic plant (default: config)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=run)


def run(args) -> int:
    from control_core.config import load_config
    from control_core.errors import ControlCoreError
    from control_core.paper_experiments import run_experiment

    from ..operation.experiments import REPORT_NAME, write_experiment

    try:
        cfg = load_config(args.config)
    except ControlCoreError as exc:
        print(f"error: {exc}")
        return 2
    if args.plant == "calibrated" and args.calibration is None:
        print("error: --plant calibrated needs --calibration FILE (the model it simulates)")
        return 2
    try:
        result = run_experiment(cfg, args.number, plant=args.plant, seed=args.seed,
                                calibration=None if args.calibration is None else str(args.calibration),
                                calibrated_gain=not args.nominal_gain)
    except ControlCoreError as exc:
        print(f"error: {exc}")
        return 2
    out: Path = args.out
    files = write_experiment(result, cfg, out, figures=not args.no_figures)
    report = result.report
    in_force = f", calibration {report['calibration']} in force" if report.get("calibration") else ""
    print(f"Experiment {args.number} on the {args.plant} plant{in_force}, τ = {result.tau:.4f} s")
    for ctrl, m in report["controllers"].items():
        if m.get("spread_max_cm") is None:
            print(f"  {ctrl:15s} {m['status']}: {m.get('halt_reason')}")
            continue
        err = m["max_abs_error"]
        print(f"  {ctrl:15s} spread max {m['spread_max_cm']:.4f} cm, |x| {err['x']:.3f} cm, "
              f"|β| {err['beta']:.3f} deg, static/dynamic force diff {m['static_dynamic_force_diff_max_pct']:.3g} %")
    others = [name for name in files if name != REPORT_NAME]
    print(f"  wrote {out / REPORT_NAME} and {', '.join(others)}")
    ok = all(m.get("status") == "done" for m in report["controllers"].values())
    return 0 if ok else 1
